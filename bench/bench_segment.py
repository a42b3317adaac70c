"""Segmentation of the reference frame of the 500 Mpx benchmark, with 1 and 2 threads (issue 11).

    python bench/bench_segment.py                   # frame 0 of bench_pipeline_500mpx (94.5 px/mm, 500 Mpx)
    python bench/bench_segment.py --px-per-mm 20    # ~22 Mpx, seconds
    python bench/bench_segment.py --threads 1 2 4   # the thread counts measured

The frame is the first of ``bench/bench_pipeline_500mpx.py``'s sequence (the letter's box, 73 particles of 20
and 30 mm, uint8 tiled BigTIFF), rendered once and cached under ``bench/cache/`` (shared with that benchmark and
``bench_tracking_memory.py``). For each thread count a fresh child process runs
``tracking.segment(path, threads=N)`` (the coarse pass at 1/13, then every particle refined at full resolution
in its own window, read by tiles through its thread's reader): wall time, CPU time (user + system: on a busy
machine the wall time says little, the CPU time does), peak resident memory (``getrusage``: the child alone)
and the number of particles. The tables of every thread count are checked to be the same, bit for bit
(centroids, areas, masks, contours, grey statistics, kinds). The floor of issue 11 is 20 s on 2 cores.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import multiprocessing as mp
import os
import resource
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench._common import machine, table  # noqa: E402
from bench.bench_tracking_memory import CACHE, _paths, _render  # noqa: E402


def _digest(tab) -> str:
    """One hash of everything a particle table holds."""
    h = hashlib.sha256()
    for p in tab:
        for a in (p.centroid, p.contour, p.mask_bits):
            h.update(a.tobytes())
        h.update(repr((p.id, p.kind, p.area, p.bbox, p.grey_mean, p.grey_std, p.on_border)).encode())
    return h.hexdigest()[:16]


def _child(path: str, threads: int, out: str) -> None:
    import numba

    from tracking import segment

    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    t, c = time.perf_counter(), time.process_time()
    tab = segment(path, threads=threads)
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    Path(out).write_text(json.dumps({"wall": wall, "cpu": cpu, "rss": rss, "n": len(tab),
                                     "rigid": sum(k == "rigid" for k in tab.kinds), "digest": _digest(tab)}))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--px-per-mm", type=float, default=94.5)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    args.frames, args.step, args.compression = 1, 2, None  # the names bench_tracking_memory's helpers read
    CACHE.mkdir(parents=True, exist_ok=True)
    path = _paths(args)[0]
    ctx = mp.get_context("spawn")
    if not path.exists():
        child = ctx.Process(target=_render, args=(args, CACHE / "render_times.json"))
        child.start()
        child.join()
        if child.exitcode != 0:
            raise SystemExit(f"rendering failed (exit code {child.exitcode})")
    print(f"machine: {machine()}; load average %.1f %.1f %.1f before the run" % os.getloadavg())
    rows = []
    for n in args.threads:
        out = CACHE / f"segment_{n}.json"
        child = ctx.Process(target=_child, args=(str(path), n, str(out)))
        child.start()
        child.join()
        if child.exitcode != 0:
            raise SystemExit(f"segmentation with {n} threads failed (exit code {child.exitcode})")
        r = json.loads(out.read_text())
        rows.append({"threads": str(n), **r, "particles": f"{r['n']} ({r['rigid']} rigid)"})
    base = rows[0]["wall"]
    for r in rows:
        r["speed-up"] = base / r["wall"]
    import tifffile

    with tifffile.TiffFile(path) as f:
        shape = f.pages[0].shape
    print(f"frame {path.name}: {shape[1]} x {shape[0]} px = {shape[0] * shape[1] / 1e6:.0f} Mpx uint8, tiled")
    print(table(rows, [("threads", ""), ("wall", ".1f"), ("cpu", ".1f"), ("speed-up", ".2f"), ("rss", ".2f"),
                       ("particles", ""), ("digest", "")])
          .replace("| wall |", "| wall (s) |").replace("| cpu |", "| CPU (s) |").replace("| rss |", "| peak RSS (GB) |")
          .replace("| speed-up |", f"| wall speed-up over {rows[0]['threads']} |"))
    same = len({r["digest"] for r in rows}) == 1
    print(f"the same table with every thread count: {'yes' if same else 'NO'}; floor: 20 s on 2 cores (issue 11)")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
