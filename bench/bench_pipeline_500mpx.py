"""Throughput of the per-particle pipeline on a synthetic 500 Mpx BigTIFF frame pair, read by tiles.

    python bench/bench_pipeline_500mpx.py                     # 25 704 x 19 467 px (94.5 px/mm, 2400 dpi)
    python bench/bench_pipeline_500mpx.py --px-per-mm 20      # ~22 Mpx, a quick run

The frames are :func:`synthetic.scene.make_scene`'s compaction experiment with the letter's box (73 speckled
particles of 20 and 30 mm, 22 rigid) at piston steps 0 and 2, uint8 tiled (512 px) BigTIFF, rendered once in
a separate process and cached under ``bench/cache/`` (shared with ``bench_tracking_memory.py``).

The measured process (a fresh child, so its peak resident memory is the pipeline's alone) runs
``pipeline.run_particles`` on the pair: segmentation, tracking, one task per particle (its ROI windows
only), metrics, report. Reported: time per phase (segmentation, tracking, reading ROIs, DIC, metrics),
points of interest and POI/s, and the child's peak RSS (``getrusage``), which must stay under 4 GB; no step
loads the whole frame as floats (segmentation works on a downsampled level, ROIs are cut by windows).
The DIC displacement error against the scene's exact motion is printed as a check.
"""

from __future__ import annotations

import argparse
import json
import logging
import multiprocessing as mp
import resource
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench._common import machine, table  # noqa: E402
from bench.bench_tracking_memory import CACHE, _paths, _render, _scene  # noqa: E402

logger = logging.getLogger("bench_pipeline_500mpx")


def _run(paths: list[str], out: str, sets: dict, result: str) -> None:
    """Child process: the pipeline, then its peak RSS."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    for noisy in ("matplotlib", "PIL", "numba"):
        logging.getLogger(noisy).setLevel(logging.WARNING)
    from pipeline.config import build
    from pipeline.run import run_particles

    t = time.perf_counter()
    run_particles(paths, Path(out), config=build(sets), progress=False)
    wall = time.perf_counter() - t
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    Path(result).write_text(json.dumps({"wall": wall, "rss": rss}))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--px-per-mm", type=float, default=94.5, help="scale (94.5 = 2400 dpi: ~500 Mpx frames)")
    ap.add_argument("--step", type=int, default=2, help="piston steps (0.5 mm each) between the two frames")
    ap.add_argument("--grid-step", type=int, default=24, help="grid.step: px between DIC points in a particle")
    ap.add_argument("--subset", type=int, default=31, help="dic.subset, px")
    ap.add_argument("--compression", default=None, help="tifffile compression of the frames (default raw)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    args.frames = 2
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")

    CACHE.mkdir(parents=True, exist_ok=True)
    scene = _scene(args)
    paths = _paths(args)
    n_mpx = scene.shape[0] * scene.shape[1] / 1e6
    ctx = mp.get_context("spawn")
    timing_file = CACHE / "render_times.json"
    child = ctx.Process(target=_render, args=(args, timing_file))
    child.start()
    child.join()
    if child.exitcode != 0:
        raise SystemExit(f"rendering failed (exit code {child.exitcode})")

    out = CACHE / f"pipeline_{args.px_per_mm:g}ppm.h5"
    for p in (out, out.with_name(out.stem + "_summary.csv"), out.with_name(out.stem + "_report.md")):
        p.unlink(missing_ok=True)
    result = CACHE / "pipeline_result.json"
    sets = {"dic": {"subset": args.subset}, "grid": {"step": args.grid_step, "strain_window": 3.0 * args.grid_step}}
    logger.info("pipeline on %d x %d px (%.0f Mpx) frames, %d particles", *scene.shape, n_mpx, scene.n_particles)
    child = ctx.Process(target=_run, args=([str(p) for p in paths], str(out), sets, str(result)))
    child.start()
    child.join()
    if child.exitcode != 0:
        raise SystemExit(f"pipeline failed (exit code {child.exitcode})")
    res = json.loads(result.read_text())

    from pipeline.demo import compare_with_truth
    from pipeline.store import Store

    with Store(out) as store:
        a = store.attrs
        n_points = int(store.frame_attrs(1)["n_points"])
        n_particles = store.n_particles
    truth = compare_with_truth(out, scene, steps=[0, args.step])["frames"][1]
    rows = [
        {"phase": "segmentation (frame 0)", "s": a["seconds_segmentation"]},
        {"phase": "tracking (frame 1)", "s": a["seconds_tracking"]},
        {"phase": "reading ROIs (2 frames)", "s": a["seconds_io"]},
        {"phase": "DIC (reference + 1 frame)", "s": a["seconds_dic"]},
        {"phase": "metrics (2 frames)", "s": a["seconds_metrics"]},
        {"phase": "total (wall)", "s": res["wall"]},
    ]
    print(f"\nmachine: {machine()}")
    print(f"frames: 2 x {scene.shape[1]} x {scene.shape[0]} px = {n_mpx:.0f} Mpx uint8, tiled BigTIFF "
          f"({args.compression or 'raw'}); {n_particles} particles found of {scene.n_particles}; subset "
          f"{args.subset} px, grid step {args.grid_step} px")
    print(table(rows, [("phase", ""), ("s", ".1f")]).replace("| s |", "| time (s) |"))
    print(f"points of interest: {n_points} in frame 1 ({truth['converged']:.1%} converged); DIC "
          f"{a['poi_per_second']:,.0f} POI/s (including each ROI's B-spline and FFT start); displacement error "
          f"against the exact motion: RMS {truth['disp_rms']:.4f} px, max {truth['disp_max']:.3f} px; von Mises "
          f"RMS {truth['vm_rms']:.1e}")
    peak = res["rss"]
    print(f"peak RSS of the pipeline process {peak:.2f} GB -> {'PASS' if peak < 4.0 else 'FAIL'} (< 4 GB)")
    return 0 if peak < 4.0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
