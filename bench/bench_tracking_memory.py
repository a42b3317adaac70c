"""Peak memory and time of segmenting and tracking a sequence of huge synthetic BigTIFF frames.

    python bench/bench_tracking_memory.py                      # ~500 Mpx frames (94.5 px/mm, 2400 dpi)
    python bench/bench_tracking_memory.py --px-per-mm 20       # ~22 Mpx, a quick run

The scene is :func:`synthetic.scene.make_scene` with the letter's box (264 x 198 mm inside a 4 mm dark margin,
~100 particles of 20 and 30 mm): at 94.5 px/mm a frame is 19 467 x 25 704 px = 500 Mpx, uint8, tiled
(512 px) BigTIFF. Frames are rendered tile row by tile row in a separate process (its memory is not
counted) and cached under ``bench/cache/`` (git-ignored); a second run reuses them.

The measured process then segments frame 0 and tracks every particle through all frames, reading windows
only. Reported per phase: wall time, the peak of Python/numpy allocations (``tracemalloc``) and the
process's peak resident memory (``resource.getrusage``, which includes the ~0.2 GB of imported
libraries). Accuracy against the scene's exact motion is printed as a check. The requirement is a peak
below 3 GB.
"""

from __future__ import annotations

import argparse
import json
import logging
import multiprocessing as mp
import resource
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench._common import machine, table  # noqa: E402
from synthetic.scene import make_scene  # noqa: E402
from tracking import TrackSettings, open_frame, segment, track  # noqa: E402

BOX_MM = (264.0, 198.0)
CACHE = ROOT / "bench" / "cache"
logger = logging.getLogger("bench_tracking_memory")


def _scene(args):
    return make_scene(
        px_per_mm=args.px_per_mm, box_mm=BOX_MM, n_steps=(args.frames - 1) * args.step, seed=args.seed
    )


def _paths(args) -> list[Path]:
    tag = f"scene_{args.px_per_mm:g}ppm_seed{args.seed}_{args.compression or 'raw'}"
    return [CACHE / f"{tag}_step{k * args.step:03d}.tif" for k in range(args.frames)]


def _render(args, out: Path) -> None:
    """Child process: render the missing frames; write their timings to ``out`` (JSON)."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    scene = _scene(args)
    times = {}
    for k, path in enumerate(_paths(args)):
        if path.exists():
            with open_frame(path) as r:
                if r.shape == scene.shape:
                    times[path.name] = None
                    continue
        t0 = time.perf_counter()
        scene.write(k * args.step, path, tile=512, compression=args.compression)
        times[path.name] = time.perf_counter() - t0
        logger.info("rendered %s in %.1f s", path.name, times[path.name])
    out.write_text(json.dumps(times))


def _rss_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # kB on Linux


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--px-per-mm", type=float, default=94.5, help="scale (94.5 = 2400 dpi: ~500 Mpx frames)")
    ap.add_argument("--frames", type=int, default=3, help="frames in the sequence (reference included)")
    ap.add_argument("--step", type=int, default=2, help="piston steps (0.5 mm each) between frames")
    ap.add_argument("--compression", default=None, help="tifffile compression of the frames (default raw)")
    ap.add_argument("--max-window", type=int, default=1024, help="TrackSettings.max_window")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-tracemalloc", action="store_true", help="RSS only (tracemalloc slows allocations)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")

    CACHE.mkdir(parents=True, exist_ok=True)
    scene = _scene(args)
    paths = _paths(args)
    n_mpx = scene.shape[0] * scene.shape[1] / 1e6
    logger.info("scene: %d particles, frames %d x %d px (%.0f Mpx)", scene.n_particles, *scene.shape, n_mpx)
    timing_file = CACHE / "render_times.json"
    child = mp.get_context("spawn").Process(target=_render, args=(args, timing_file))
    child.start()
    child.join()
    if child.exitcode != 0:
        raise SystemExit(f"rendering failed (exit code {child.exitcode})")
    render_times = json.loads(timing_file.read_text())
    rss0 = _rss_gb()

    rows = []
    if not args.no_tracemalloc:
        tracemalloc.start()
    t0 = time.perf_counter()
    particles = segment(paths[0])
    t_seg = time.perf_counter() - t0
    peak_seg = tracemalloc.get_traced_memory()[1] / 2**30 if tracemalloc.is_tracing() else float("nan")
    rows.append(dict(phase="segment frame 0", time=t_seg, per=t_seg, tm=peak_seg, rss=_rss_gb()))
    if tracemalloc.is_tracing():
        tracemalloc.reset_peak()
    t0 = time.perf_counter()
    tracks = track(paths, particles, settings=TrackSettings(max_window=args.max_window))
    t_track = time.perf_counter() - t0
    peak_track = tracemalloc.get_traced_memory()[1] / 2**30 if tracemalloc.is_tracing() else float("nan")
    rows.append(
        dict(
            phase=f"track {len(paths) - 1} frames",
            time=t_track,
            per=t_track / max(len(paths) - 1, 1),
            tm=peak_track,
            rss=_rss_gb(),
        )
    )

    # accuracy against the exact motion (a check that the run did what it should)
    d = np.hypot(*(particles.centroids[:, None] - scene.centers[None]).transpose(2, 0, 1))
    j = d.argmin(axis=1)
    kinds_ok = all(particles.kinds[i] == scene.kinds[j[i]] for i in range(len(particles)))
    c_err = max(
        np.nanmax(np.hypot(*(tracks.centroid[k] - scene.pose(k * args.step).centroid[j]).T))
        for k in range(len(paths))
    )
    a_err = max(
        np.nanmax(np.abs(tracks.angle[k] - scene.pose(k * args.step).angle[j])) for k in range(len(paths))
    )

    print(f"\nmachine: {machine()}")
    print(
        f"frames: {len(paths)} x {scene.shape[0]} x {scene.shape[1]} px = {n_mpx:.0f} Mpx uint8, "
        "tiled BigTIFF "
        f"({args.compression or 'raw'}), {paths[0].stat().st_size / 2**20:.0f} MiB each; "
        f"{scene.n_particles} particles ({int(scene.rigid.sum())} rigid), px/mm {args.px_per_mm:g}"
    )
    rendered = [v for v in render_times.values() if v is not None]
    print(
        "render (separate process): "
        + (f"{np.mean(rendered):.0f} s per frame ({len(rendered)} rendered)" if rendered else "all cached")
    )
    print(f"RSS after imports and before the measured phases: {rss0:.2f} GB")
    print(
        table(rows, [("phase", ""), ("time", ".1f"), ("per", ".1f"), ("tm", ".3f"), ("rss", ".2f")])
        .replace("| time |", "| time (s) |")
        .replace("| per |", "| s/frame |")
        .replace("| tm |", "| tracemalloc peak (GB) |")
        .replace("| rss |", "| peak RSS so far (GB) |")
    )
    print(
        f"found {len(particles)} / {scene.n_particles} particles, kinds right: {kinds_ok}; "
        f"tracked OK: {int(tracks.ok.sum())} / {tracks.ok.size}; max centroid error {c_err:.3f} px, "
        f"max rotation error {a_err:.4f} deg"
    )
    peak = max(r["rss"] for r in rows)
    print(f"peak RSS {peak:.2f} GB -> {'PASS' if peak < 3.0 else 'FAIL'} (< 3 GB)")
    return 0 if peak < 3.0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
