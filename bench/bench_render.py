"""Rendering speed of the mechanical compaction experiment at the letter's 94.5 px/mm (issue 10).

    python bench/bench_render.py                 # rows 3072-3584 of the --letter-scale experiment's last frame
    python bench/bench_render.py --rows 0 8316   # the whole 91 Mpx frame

The experiment is ``bench_compaction_pipeline.py --letter-scale``'s (12 grains of 20 and 30 mm, κ = 0.5, in a
110 x 80 mm box; simulated once and cached), its last step rendered at 94.5 px/mm (10 938 x 8 316 px) with
2 x 2 samples a pixel, no noise. Printed: wall and CPU time of ``synthetic.compaction.render.frame_bands`` over
the rows asked for, with 1 and all numba threads (Mpx/s and Mpx per CPU second: on a shared machine the wall
time says little), and a check that both give the pixels of the numpy renderer the kernel replaced
(``tests.naive.compaction_band``) on the first 64 rows of the range, bit for bit.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numba
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench._common import machine, table  # noqa: E402
from pipeline.demo import SceneConfig  # noqa: E402
from pipeline.mechanical import cache_dir, spec_of  # noqa: E402
from synthetic.compaction import simulate  # noqa: E402
from synthetic.compaction.render import RenderStyle, frame_bands  # noqa: E402
from tests.naive import compaction_band  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, nargs=2, default=[3072, 3584], help="first and last+1 row rendered")
    ap.add_argument("--px-per-mm", type=float, default=94.5)
    args = ap.parse_args(argv)
    scene = SceneConfig(kappa=(0.5,), n_particles=12, n_steps=10, box_mm=(110.0, 80.0), seed=0)
    exp = simulate(spec_of(0.5, scene), cache_dir=cache_dir(), progress=False)
    layout = exp.layout(px_per_mm=args.px_per_mm)
    style = RenderStyle(noise=0.0)
    k = exp.n_steps
    r0, r1 = max(args.rows[0], 0) // 64 * 64, min(args.rows[1], layout.shape[0])

    def render(rows):
        return np.vstack([b for _, b in frame_bands(exp, k, layout, style=style, band_rows=64, noise=False,
                                                    rows=rows)])

    render((0, 64))  # compiled (or loaded from numba's cache) before the clock starts
    print(f"machine: {machine()}")
    rows, images = [], {}
    threads = sorted({1, numba.config.NUMBA_NUM_THREADS})
    for n in threads:
        numba.set_num_threads(n)
        t, c = time.perf_counter(), time.process_time()
        images[n] = render((r0, r1))
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        mpx = images[n].size / 1e6
        rows.append({"threads": str(n), "Mpx": mpx, "wall": wall, "cpu": cpu, "rate": mpx / wall, "cpu_rate": mpx / cpu})
    ref = compaction_band(exp, k, layout, style, r0, r0 + 64, 2)
    same = all(np.array_equal(im[:64], ref) for im in images.values()) and all(
        np.array_equal(images[threads[0]], im) for im in images.values())
    print(f"frame {layout.shape[1]} x {layout.shape[0]} px at {args.px_per_mm:g} px/mm, rows {r0}-{r1}, "
          f"{exp.n_particles} grains, 2 x 2 samples a pixel")
    print(table(rows, [("threads", ""), ("Mpx", ".1f"), ("wall", ".2f"), ("cpu", ".2f"), ("rate", ".2f"),
                       ("cpu_rate", ".2f")]).replace("| wall |", "| wall (s) |").replace("| cpu |", "| CPU (s) |")
          .replace("| rate |", "| Mpx/s |").replace("| cpu_rate |", "| Mpx per CPU s |"))
    print(f"the pixels of the numpy renderer (first 64 rows) and the same with every thread count: "
          f"{'yes' if same else 'NO'}")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
