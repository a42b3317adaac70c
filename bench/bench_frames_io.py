"""Reading a frame's windows as the pipeline does, from scanner-style TIFF layouts: I/O per frame.

    python bench/bench_frames_io.py            # a 500 Mpx frame (94.5 px/mm, 2400 dpi)
    python bench/bench_frames_io.py --quick    # 20 px/mm (~22 Mpx)

Flatbed scanner software writes striped TIFF (uncompressed, sometimes LZW or Deflate), not tiled BigTIFF. The
frame of ``bench_pipeline_500mpx.py`` (cached under ``bench/cache``, rendered if missing) is written once in
each layout (the write time is printed: it is what transcoding a frame to a chunked store would cost), then
read the way one frame of a run reads it (:mod:`dic.frames`, a fresh reader per task):

- tracking: one reader, one window of ``TrackSettings.max_window`` px around each particle;
- DIC: one task per particle, each opening the frame and reading its ROI (bounding box + ``grid.roi_margin``).

For the striped compressed layouts the bench also makes the tiled copy that ``dic-run`` makes of such frames
(:func:`dic.frames.chunked_copy`, once per frame, in ``<output>_frames/``) and reads the frame from it. Reported
per layout: file size, write time (for the copy: the transcoding of one frame), the two reads and their sum (I/O per frame), and that sum as a
share of ``--frame-seconds`` (the steady frame time of ``bench_pipeline_500mpx.py``; 10 % is the limit above
which the issue asks for a chunked cache). Striped-compressed files are the costly case: every window decodes
the full-width strips it touches, once per task.
"""

from __future__ import annotations

import argparse
import logging
import multiprocessing as mp
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench._common import machine, table  # noqa: E402
from bench.bench_tracking_memory import CACHE, _paths, _render, _scene  # noqa: E402

logger = logging.getLogger("bench_frames_io")

#: (name, tifffile.imwrite options)
LAYOUTS = [
    ("tiled 512 raw (the bench's frames)", None),
    ("striped raw (64 rows per strip)", {"rowsperstrip": 64}),
    ("striped LZW (16 rows per strip)", {"rowsperstrip": 16, "compression": "lzw"}),
    ("striped Deflate (16 rows per strip)", {"rowsperstrip": 16, "compression": "zlib"}),
    ("tiled 512 Deflate", {"tile": (512, 512), "compression": "zlib"}),
]


def _windows(scene, shape, max_window: int, margin: int):
    """(tracking windows, ROI windows) as (r0, r1, c0, c1), clipped to the frame."""
    pose = scene.pose(0)
    H, W = shape
    track, roi = [], []
    for (cx, cy), r in zip(pose.centroid, scene.radii, strict=True):
        h = max_window // 2
        track.append((max(int(cy) - h, 0), min(int(cy) + h, H), max(int(cx) - h, 0), min(int(cx) + h, W)))
        e = int(np.ceil(r)) + margin
        roi.append((max(int(cy) - e, 0), min(int(cy) + e + 1, H), max(int(cx) - e, 0), min(int(cx) + e + 1, W)))
    return track, roi


def _read_frame(path: Path, track, roi) -> tuple[float, float]:
    from dic.frames import open_frame

    t = time.perf_counter()
    with open_frame(path) as reader:
        for w in track:
            reader.read(*w)
    t_track = time.perf_counter() - t
    t = time.perf_counter()
    for w in roi:
        with open_frame(path) as reader:
            reader.read(*w)
    return t_track, time.perf_counter() - t


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--px-per-mm", type=float, default=94.5)
    ap.add_argument("--quick", action="store_true", help="20 px/mm (~22 Mpx)")
    ap.add_argument("--frame-seconds", type=float, default=30.0, help="steady frame time to compare with, s")
    ap.add_argument("--repeat", type=int, default=2, help="reads per layout (the best is kept)")
    ap.add_argument("--keep", action="store_true", help="keep the transcoded files in bench/cache")
    args = ap.parse_args(argv)
    if args.quick:
        args.px_per_mm = 20.0
    args.frames, args.step, args.seed, args.compression = 1, 2, 0, None
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    import tifffile

    from dic.frames import chunked_copy, open_frame, striped_compressed
    from pipeline.config import RunConfig
    from tracking import TrackSettings

    CACHE.mkdir(parents=True, exist_ok=True)
    child = mp.get_context("spawn").Process(target=_render, args=(args, CACHE / "render_times_io.json"))
    child.start()
    child.join()
    if child.exitcode != 0:
        raise SystemExit(f"rendering failed (exit code {child.exitcode})")
    scene = _scene(args)
    src = _paths(args)[0]
    track, roi = _windows(scene, scene.shape, TrackSettings().max_window, RunConfig().grid.roi_margin)
    rows = []
    image = None
    for name, opts in LAYOUTS:
        if opts is None:
            path, t_write = src, float("nan")
        else:
            if image is None:
                image = tifffile.imread(src)
            path = CACHE / f"io_{src.stem}_{len(rows)}.tif"
            t = time.perf_counter()
            tifffile.imwrite(path, image, bigtiff=True, **opts)
            t_write = time.perf_counter() - t
        best = None
        for _ in range(args.repeat):
            got = _read_frame(path, track, roi)
            best = got if best is None or sum(got) < sum(best) else best
        t_track, t_roi = best
        io = t_track + t_roi
        rows.append({"layout": name, "mib": path.stat().st_size / 2**20, "write": t_write, "track": t_track,
                     "roi": t_roi, "io": io, "share": 100.0 * io / args.frame_seconds,
                     "cache": "yes" if io > 0.1 * args.frame_seconds else "no"})
        logger.info("%s: %.1f s per frame", name, io)
        with open_frame(path) as reader:
            striped = striped_compressed(reader)
        if striped:  # what dic-run does with such frames: one tiled copy per frame, then windows of it
            t = time.perf_counter()
            copy = chunked_copy(path, CACHE / "io_chunked")
            t_copy = time.perf_counter() - t
            t_track, t_roi = min((_read_frame(copy, track, roi) for _ in range(args.repeat)), key=sum)
            io = t_track + t_roi
            rows.append({"layout": "  -> its tiled copy (dic-run's cache)", "mib": copy.stat().st_size / 2**20,
                         "write": t_copy, "track": t_track, "roi": t_roi, "io": io,
                         "share": 100.0 * io / args.frame_seconds, "cache": "-"})
            copy.unlink()
        if opts is not None and not args.keep:
            path.unlink()
    print(f"\nmachine: {machine()}; load average {' '.join(Path('/proc/loadavg').read_text().split()[:3])}")
    print(f"frame: {scene.shape[1]} x {scene.shape[0]} px uint8 ({scene.shape[0] * scene.shape[1] / 1e6:.0f} Mpx), "
          f"{len(roi)} particles: {len(track)} tracking windows and {len(roi)} ROIs per frame, best of "
          f"{args.repeat} reads (the page cache is warm: the file was just written)")
    print(table(rows, [("layout", ""), ("mib", ".0f"), ("write", ".1f"), ("track", ".2f"), ("roi", ".2f"),
                       ("io", ".2f"), ("share", ".1f"), ("cache", "")])
          .replace("| mib |", "| file (MiB) |").replace("| write |", "| write (s) |")
          .replace("| track |", "| tracking reads (s) |").replace("| roi |", "| ROI reads (s) |")
          .replace("| io |", "| I/O per frame (s) |")
          .replace("| share |", f"| % of a {args.frame_seconds:g} s frame |")
          .replace("| cache |", "| > 10 %: chunked cache needed |"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
