"""Fig. 1b of a 500 Mpx frame: time, peak memory and legibility of the field map drawn from a run file.

    python bench/bench_field_map.py                    # 25 704 x 19 467 px (94.5 px/mm, 2400 dpi)
    python bench/bench_field_map.py --px-per-mm 20     # ~22 Mpx, a quick run

A tiled uint8 BigTIFF frame of the letter's box (264 x 198 mm) holding ~90 disks of 20 and 30 mm (every
fourth one rigid) is written tile by tile and cached under ``bench/cache/``, with a run file whose last
frame gives every grain a deformed boundary (one vertex per px of its perimeter, as the segmentation's
contours have: ~9 000 for a 30 mm grain at 2400 dpi; ``--vertices N`` for N each), DIC points every ``--grid-step`` px and a smooth
von Mises field. A fresh child process then draws Fig. 1b (`pipeline.fieldmap.draw_field_map`: the frame
read downsampled by bands, the contacts found again, the field rasterised up to each boundary) and reports
its time per step and its peak resident memory (``getrusage``): the frame is never held whole.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import resource
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench._common import machine, table  # noqa: E402

CACHE = ROOT / "bench" / "cache"
BOX_MM = (264.0, 198.0)
MARGIN_MM = 4.0


def _grains(ppm: float) -> list[tuple[float, float, float, str]]:
    """Rows of alternating 30 and 20 mm disks filling the box, touching along each row: (x, y, r px, kind)."""
    out, y, n = [], MARGIN_MM + 15.0, 0
    while y + 15.0 <= MARGIN_MM + BOX_MM[1]:
        x = MARGIN_MM
        while True:
            d = 30.0 if n % 2 == 0 else 20.0
            if x + d > MARGIN_MM + BOX_MM[0]:
                break
            out.append(
                ((x + d / 2) * ppm, y * ppm, d / 2 * ppm * (1 - 4e-4), "rigid" if n % 4 == 3 else "soft")
            )
            x += d
            n += 1
        y += 30.0
    return out


def _write_frame(path: Path, shape: tuple[int, int], grains, tile: int = 512) -> None:
    from dic.frames import write_tiled_tiff

    g = np.array([(x, y, r) for x, y, r, _ in grains])
    grey = np.array([170 if k == "soft" else 110 for *_, k in grains], np.uint8)

    def tiles():
        for r0 in range(0, shape[0], tile):
            for c0 in range(0, shape[1], tile):
                t = np.full((min(tile, shape[0] - r0), min(tile, shape[1] - c0)), 10, np.uint8)
                yy, xx = np.mgrid[r0 : r0 + t.shape[0], c0 : c0 + t.shape[1]]
                near = np.nonzero(
                    (g[:, 0] + g[:, 2] > c0)
                    & (g[:, 0] - g[:, 2] < c0 + tile)
                    & (g[:, 1] + g[:, 2] > r0)
                    & (g[:, 1] - g[:, 2] < r0 + tile)
                )[0]
                for i in near:
                    t[(xx - g[i, 0]) ** 2 + (yy - g[i, 1]) ** 2 <= g[i, 2] ** 2] = grey[i]
                yield t

    write_tiled_tiff(path, shape, tiles(), tile=tile)


def _write_run(path: Path, frame: Path, grains, ppm: float, grid_step: float, vertices: int | None = None) -> int:
    from pipeline.store import Store
    from tests.kappa_runs import _frame_group, put  # hand-made run files, as the figure tests write them

    st = Store.create(
        path, config={"metrics": {"pixel_size_mm": 1.0 / ppm, "contact_tolerance": 2.0}}, frames=[str(frame)]
    )
    n_pts = 0
    try:
        f = st.f
        g = f.create_group("particles")
        put(g, "id", np.arange(len(grains)), "1", "particle id")
        put(g, "kind", np.array([k for *_, k in grains]), "1", "soft or rigid")
        put(g, "radius", np.array([r for _, _, r, _ in grains]), "px", "radius")
        pg = g.create_group("points")
        fg = _frame_group(st, 0).require_group("particles")
        for i, (x, y, r, _) in enumerate(grains):
            t = np.linspace(0, 2 * np.pi, vertices or int(np.ceil(2 * np.pi * r)), endpoint=False)
            a = np.arange(-r, r + 1, grid_step)
            X = np.array([(x + u, y + v) for u in a for v in a if u * u + v * v <= (r - grid_step) ** 2])
            n_pts += len(X)
            put(pg, f"{i:04d}", X, "px", "reference DIC points").attrs["done"] = True
            q = fg.require_group(f"{i:04d}")
            put(q, "u", np.zeros(len(X)), "px", "u")
            put(q, "v", np.zeros(len(X)), "px", "v")
            put(
                q,
                "von_mises",
                0.99 - 0.01 * ((X[:, 0] - x) ** 2 + (X[:, 1] - y) ** 2) / r**2,
                "1",
                "von Mises",
            )
            put(q, "boundary", np.column_stack([x + r * np.cos(t), y + r * np.sin(t)]), "px", "boundary")
        box = np.array([MARGIN_MM, MARGIN_MM + BOX_MM[0], MARGIN_MM, MARGIN_MM + BOX_MM[1]]) * ppm
        _frame_group(st, 0).create_group("observables").attrs["box"] = box
        _frame_group(st, 0).attrs["complete"] = True
    finally:
        st.close()
    return n_pts


def _draw(run: str, out: str, result: str) -> None:
    """Child process: Fig. 1b of the run's frame, timed, then its peak RSS."""
    from pipeline import fieldmap

    t0 = time.perf_counter()
    ff = fieldmap.read_frame_fields(Path(run), 0)
    t1 = time.perf_counter()
    image, factor = fieldmap.downsampled_frame(ff.frame_path)
    t2 = time.perf_counter()
    drawn = fieldmap.draw_field_map(Path(run), 0, Path(out), formats=("png",))
    t3 = time.perf_counter()
    from matplotlib.image import imread

    png = imread(drawn[0]).shape
    arcs = [c for c in drawn.figure.axes[0].collections if c.get_gid() == "contacts"]
    Path(result).write_text(
        json.dumps(
            {
                "read_run": t1 - t0,
                "read_frame": t2 - t1,
                "draw_total": t3 - t2,
                "factor": factor,
                "image": list(image.shape),
                "png": list(png[:2]),
                "notes": drawn.notes,
                "arcs": len(arcs[0].get_segments()) if arcs else 0,
                "rss": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
            }
        )
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--px-per-mm", type=float, default=94.5, help="scale (94.5 = 2400 dpi: ~500 Mpx frames)")
    ap.add_argument("--grid-step", type=float, default=24.0, help="px between DIC points")
    ap.add_argument("--vertices", type=int, default=None,
                    help="vertices of each boundary (default: one per px of its perimeter)")
    args = ap.parse_args(argv)
    ppm = args.px_per_mm
    shape = (int(np.ceil((BOX_MM[1] + 2 * MARGIN_MM) * ppm)), int(np.ceil((BOX_MM[0] + 2 * MARGIN_MM) * ppm)))
    grains = _grains(ppm)
    CACHE.mkdir(parents=True, exist_ok=True)
    frame = CACHE / f"fieldmap_{ppm:g}ppm.tif"
    if not frame.exists():
        t = time.perf_counter()
        _write_frame(frame, shape, grains)
        print(f"wrote {frame} in {time.perf_counter() - t:.0f} s")
    run = CACHE / f"fieldmap_{ppm:g}ppm.h5"
    run.unlink(missing_ok=True)
    n_pts = _write_run(run, frame, grains, ppm, args.grid_step, args.vertices)
    result = CACHE / "fieldmap_result.json"
    child = mp.get_context("spawn").Process(
        target=_draw, args=(str(run), str(CACHE / "fieldmap_fig1b"), str(result))
    )
    child.start()
    child.join()
    if child.exitcode != 0:
        raise SystemExit(f"drawing failed (exit code {child.exitcode})")
    r = json.loads(result.read_text())
    print(f"\nmachine: {machine()}")
    print(
        f"frame {shape[1]} x {shape[0]} px = {shape[0] * shape[1] / 1e6:.0f} Mpx uint8 tiled BigTIFF, {len(grains)} "
        f"grains, {n_pts} DIC points"
    )
    rows = [
        {"step": "read the run's frame fields", "s": r["read_run"]},
        {
            "step": f"read the frame downsampled x{r['factor']} ({r['image'][1]} x {r['image'][0]} px)",
            "s": r["read_frame"],
        },
        {"step": "Fig. 1b in all (fields, frame again, contacts, raster, PNG)", "s": r["draw_total"]},
    ]
    print(table(rows, [("step", ""), ("s", ".1f")]).replace("| s |", "| time (s) |"))
    d_small = 20.0 * ppm / r["factor"]
    print(
        f"PNG {r['png'][1]} x {r['png'][0]} px; a 20 mm grain is {d_small:.0f} frame-image px across; "
        f"{r['arcs']} contact arcs drawn; notes: {r['notes'] or 'none'}"
    )
    print(
        f"peak RSS of the drawing process {r['rss']:.2f} GB (the frame as uint8: {shape[0] * shape[1] / 2**30:.2f} GB)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
