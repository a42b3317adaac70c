"""Throughput of the per-particle pipeline on a synthetic 500 Mpx BigTIFF sequence, read by tiles.

    python bench/bench_pipeline_500mpx.py                     # 4 frames of 25 704 x 19 467 px (94.5 px/mm)
    python bench/bench_pipeline_500mpx.py --quick             # 4 frames at 20 px/mm (~22 Mpx), a few minutes
    python bench/bench_pipeline_500mpx.py --grid-step 12      # the default DIC grid of dic-run
    python bench/bench_pipeline_500mpx.py --threads 1         # one numba thread (parallel efficiency)
    python bench/bench_pipeline_500mpx.py --workers 2         # the particles on 2 dask worker processes
    python bench/bench_pipeline_500mpx.py --sizes 20,45,94.5  # cost against size: the same scene at 3 scales
    python bench/bench_pipeline_500mpx.py --profile P.prof    # and cProfile's top functions of the steady DIC

The frames are :func:`synthetic.scene.make_scene`'s compaction experiment with the letter's box (73 speckled
particles of 20 and 30 mm, 22 rigid) at piston steps 0, 2, 4, ... (``--frames``, at least 4 so that the
per-frame costs separate from the reference's), uint8 tiled (512 px) BigTIFF, rendered once in a separate
process and cached under ``bench/cache/`` (shared with ``bench_tracking_memory.py``).

The measured process (a fresh child, so its peak resident memory is the pipeline's alone) runs
``pipeline.run_particles`` on the sequence: segmentation, tracking, one task per particle (its ROI windows
only), metrics, report. Reported: time per phase and per frame (tracking from its log, reading ROIs, DIC,
edges and metrics from the run file's per-frame timings, writing: the run file's writes of the frame's
fields and metrics, timed here; a particle's writes of all its frames shared equally), the steady frame
time (the mean over the frames after the first tracked one: from there tracking runs from its predictions) and the projection of a 90-frame
experiment at this grid step and at the other one (12 <-> 24 px: the DIC part scaled by the number of points,
the rest unchanged), the DIC phase broken down over all frames and over the steady ones (the IC-GN kernel
itself, B-spline prefilter, node gradients, FFT searches, the rest) with the kernel's share of it (the DIC
phase's POI/s over the bare kernel's on the same points), and the child's peak RSS (``getrusage``), which
must stay under 4 GB. The DIC displacement error against the scene's exact motion is printed as a check.
Numba compiles on the first use of a kernel (cached on disk): run once to warm the cache, the second run is
the measurement (the warm-up is printed apart).

``--sizes`` measures the same scene at several scales (px/mm) one after the other and ends with one table: the
steady frame time and its phases, the DIC points per frame, the time per point against the largest scale's
(proportional to the points within 20 % is the goal), and the peak memory of each scale.

``--profile FILE`` profiles the particles' steady DIC steps (cProfile, enabled only inside them: its overhead
on the numba kernels is a call each) and prints the 25 functions of most own time: the kernel against each
whole-window pass (prefilter, the high-pass of the noise maps, box sums, dilations) and the Python of the checks.
A numba cache that has lived through many edits and machines can hold slower code than a fresh compile (the
prefilter of a 2900 px window: 130-150 ms from an old cache, 70-80 ms compiled afresh, 2026-12-17): clear the
``__pycache__/*.nbi``/``*.nbc`` files before a measurement that matters.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import logging
import multiprocessing as mp
import pstats
import re
import resource
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench._common import machine, table  # noqa: E402
from bench.bench_tracking_memory import CACHE, _paths, _render, _scene  # noqa: E402

logger = logging.getLogger("bench_pipeline_500mpx")


class _FrameLog(logging.Handler):
    """Collects tracking's per-frame lines: ``frame k/T: ... (x s)``."""

    def __init__(self):
        super().__init__()
        self.seconds: dict[int, float] = {}
        self.searched: dict[int, int] = {}

    def emit(self, record):
        m = re.match(r"frame (\d+)/\d+: .*?(?:(\d+) searched )?\(([\d.]+) s\)", record.getMessage())
        if m:
            self.seconds[int(m.group(1)) - 1] = float(m.group(3))
            if m.group(2) is not None:
                self.searched[int(m.group(1)) - 1] = int(m.group(2))


def _timed(module, name: str, spent: dict, phase: list, key: str | None = None) -> None:
    """Replace ``module.name`` by a wrapper adding its run time to ``spent[key]`` (``key`` default ``name``)
    while ``phase[0]`` is true (the DIC breakdown: the correlation of the particles, not tracking's calls),
    and to ``spent[key + "@steady"]`` while a particle's frame ``phase[1]`` is 2 or later (the steady
    frames)."""
    fn = getattr(module, name)
    key = name if key is None else key

    def wrapper(*args, **kwargs):
        t = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            if phase[0]:
                dt = time.perf_counter() - t
                spent[key] = spent.get(key, 0.0) + dt
                if phase[1] >= 2:
                    spent[key + "@steady"] = spent.get(key + "@steady", 0.0) + dt

    setattr(module, name, wrapper)


def _run(paths: list[str], out: str, sets: dict, result: str, threads: int | None, workers: int | None,
         profile: str | None = None) -> None:
    """Child process: the pipeline, then its peak RSS, tracking's per-frame times and the DIC breakdown (and,
    with ``profile``, cProfile's statistics of the particles' steady DIC steps written there)."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    for noisy in ("matplotlib", "PIL", "numba"):
        logging.getLogger(noisy).setLevel(logging.WARNING)
    if threads:
        import numba

        numba.set_num_threads(threads)
    from importlib import import_module

    import pipeline.run as prun
    from pipeline.config import build
    from pipeline.run import run_particles

    correlate, bspline = import_module("dic.correlate"), import_module("dic.bspline")  # the modules
    spent: dict[str, float] = {}
    phase = [False, 0]  # in the correlation phase; the frame a particle's correlator is stepping to
    from dic.sequence import SequenceCorrelator

    step = SequenceCorrelator.step

    prof = cProfile.Profile() if profile else None

    def stepping(self, *a, **k):
        phase[1] = self.frame + 1
        on = prof is not None and phase[0] and phase[1] >= 2
        if on:
            prof.enable()
        try:
            return step(self, *a, **k)
        finally:
            if on:
                prof.disable()
            phase[1] = 0

    SequenceCorrelator.step = stepping
    for module, name in ((correlate, "icgn"), (correlate, "integer_search"), (bspline, "coefficients"),
                         (bspline, "gradients")):
        _timed(module, name, spent, phase)
    # the kernel in two halves (a reference's subsets set up once, iterated frame after frame): the kernel's
    # time, and the set-up apart to tell what the bare kernel (which sets every point up) would take
    _timed(correlate, "icgn_prepared", spent, phase, key="icgn")
    setup = correlate.icgn_setup

    def timed_setup(images, centers, *a):
        t = time.perf_counter()
        try:
            return setup(images, centers, *a)
        finally:
            if phase[0]:  # the kernel's time, and the set-up's own with its points
                dt = time.perf_counter() - t
                for key, x in (("icgn", dt), ("setup", dt), ("setup_points", len(centers))):
                    spent[key] = spent.get(key, 0.0) + x
                if phase[1] >= 2:
                    spent["icgn@steady"] = spent.get("icgn@steady", 0.0) + dt

    correlate.icgn_setup = timed_setup
    correlate_all = prun._correlate_all

    def in_dic(*a, **k):
        phase[0] = True
        try:
            return correlate_all(*a, **k)
        finally:
            phase[0] = False

    prun._correlate_all = in_dic
    # the store's writes, per frame: a particle's result holds every frame (shared equally between them),
    # a frame's metrics one; not in the phases' own timings (the frame time counts them)
    from pipeline.store import Store

    write_particle, write_frame = Store.write_particle, Store.write_frame
    writes: dict[int, float] = {}

    def timed_particle(self, res, pid):
        t = time.perf_counter()
        try:
            return write_particle(self, res, pid)
        finally:
            dt, n = time.perf_counter() - t, res.u.shape[0]
            for k in range(n):
                writes[k] = writes.get(k, 0.0) + dt / n

    def timed_frame(self, k, *a, **kw):
        t = time.perf_counter()
        try:
            return write_frame(self, k, *a, **kw)
        finally:
            writes[k] = writes.get(k, 0.0) + time.perf_counter() - t

    Store.write_particle, Store.write_frame = timed_particle, timed_frame
    frames = _FrameLog()
    logging.getLogger("tracking.track").addHandler(frames)
    t = time.perf_counter()
    if workers:  # as dic-run --workers N: a local cluster of N single-threaded worker processes
        from dask.distributed import Client, LocalCluster

        with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                          dashboard_address=None) as cluster, Client(cluster) as client:
            run_particles(paths, Path(out), config=build(sets), progress=False, executor=client)
    else:
        run_particles(paths, Path(out), config=build(sets), progress=False)
    wall = time.perf_counter() - t
    if prof is not None:
        prof.dump_stats(profile)
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    rss_workers = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 2**20  # the largest finished child
    Path(result).write_text(json.dumps({"wall": wall, "rss": rss, "rss_workers": rss_workers, "spent": spent, "track": frames.seconds,
                                        "searched": frames.searched, "writes": writes}))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--px-per-mm", type=float, default=94.5, help="scale (94.5 = 2400 dpi: ~500 Mpx frames)")
    ap.add_argument("--frames", type=int, default=4, help="frames in the sequence (reference included, >= 3)")
    ap.add_argument("--step", type=int, default=2, help="piston steps (0.5 mm each) between frames")
    ap.add_argument("--grid-step", type=int, default=24, help="grid.step: px between DIC points in a particle")
    ap.add_argument("--subset", type=int, default=31, help="dic.subset, px")
    ap.add_argument("--threads", type=int, default=None, help="numba threads of the pipeline (default all)")
    ap.add_argument("--workers", type=int, default=None,
                    help="run the particles on a local dask cluster of N worker processes (as dic-run --workers N)")
    ap.add_argument("--compression", default=None, help="tifffile compression of the frames (default raw)")
    ap.add_argument("--quick", action="store_true", help="20 px/mm (~22 Mpx frames): minutes, not half an hour")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--profile", default=None, metavar="FILE",
                    help="write cProfile's statistics of the particles' steady DIC steps to FILE and print their "
                         "top functions (particles in this process only; with --sizes, FILE_<px/mm>ppm per scale)")
    ap.add_argument("--sizes", default=None,
                    help="cost against size: the same scene at these px/mm, comma-separated (e.g. 20,45,94.5), "
                         "each measured as above, then one table of time per frame against DIC points")
    args = ap.parse_args(argv)
    if args.quick:
        args.px_per_mm = 20.0
    if args.frames < 3:
        ap.error("--frames must be at least 3 (the reference, the first tracked frame, a steady one)")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    if args.sizes is None:
        return 0 if _measure(args)["peak"] < 4.0 else 1
    try:
        sizes = sorted(float(v) for v in args.sizes.split(","))
    except ValueError:
        ap.error(f"--sizes {args.sizes!r}: px/mm values separated by commas")
    def at(v: float) -> argparse.Namespace:  # each scale's profile in a file of its own (FILE_<v>ppm.prof)
        prof = None if args.profile is None else str(Path(args.profile).with_name(
            f"{Path(args.profile).stem}_{v:g}ppm{Path(args.profile).suffix}"))
        return argparse.Namespace(**{**vars(args), "px_per_mm": v, "profile": prof})

    results = [_measure(at(v)) for v in sizes]
    _size_table(results, args)
    return 0 if all(r["peak"] < 4.0 for r in results) else 1


def _size_table(results: list[dict], args) -> None:
    """Cost against size: each scale's steady frame and its phases per DIC point, against the largest scale's."""
    big = results[-1]
    rows = []
    for r in results:
        m, n = r["mean"], r["n_points"]
        rows.append({"px/mm": f"{r['px_per_mm']:g}", "Mpx": r["mpx"], "points": n, "track": m["track"],
                     "io": m["io"], "dic": m["dic"], "edge": m.get("edge", 0.0), "metrics": m["metrics"],
                     "write": m.get("write", 0.0), "total": m["total"],
                     "us": 1e6 * m["total"] / n, "dic_us": 1e6 * m["dic"] / n,
                     "ratio": (m["total"] / n) / (big["mean"]["total"] / big["n_points"]),
                     "dic_ratio": (m["dic"] / n) / (big["mean"]["dic"] / big["n_points"]), "peak": r["peak"]})
    print(f"\ncost against size: the same scene (seed {args.seed}), grid step {args.grid_step} px, subset "
          f"{args.subset} px, steady frames (after the first tracked one), {args.frames} frames per scale")
    print(table(rows, [("px/mm", ""), ("Mpx", ".0f"), ("points", "d"), ("track", ".1f"), ("io", ".1f"),
                       ("dic", ".1f"), ("edge", ".1f"), ("metrics", ".1f"), ("write", ".1f"), ("total", ".1f"),
                       ("us", ".0f"),
                       ("ratio", ".2f"),
                       ("dic_us", ".0f"), ("dic_ratio", ".2f"), ("peak", ".2f")])
          .replace("| points |", "| DIC points per frame |").replace("| track |", "| tracking (s) |")
          .replace("| io |", "| reading ROIs (s) |").replace("| dic |", "| DIC (s) |")
          .replace("| edge |", "| edges (s) |").replace("| metrics |", "| metrics (s) |")
          .replace("| write |", "| writing (s) |").replace("| total |", "| frame (s) |")
          .replace("| us |", "| frame per point (us) |").replace("| ratio |", f"| per point / {big['px_per_mm']:g} px/mm's |")
          .replace("| dic_us |", "| DIC per point (us) |")
          .replace("| dic_ratio |", f"| DIC per point / {big['px_per_mm']:g} px/mm's |")
          .replace("| peak |", "| peak RSS (GB) |"))
    within = all(abs(r["ratio"] - 1.0) <= 0.2 for r in rows)
    print(f"frame time proportional to the DIC points within 20 %: {'yes' if within else 'no'}; "
          f"peak memory from {min(r['peak'] for r in rows):.2f} to {max(r['peak'] for r in rows):.2f} GB")


def _measure(args) -> dict:
    """Render (once) and run the pipeline at ``args.px_per_mm``; print its report; return its figures."""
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
    child = ctx.Process(target=_run, args=([str(p) for p in paths], str(out), sets, str(result), args.threads,
                                               args.workers, args.profile))
    child.start()
    child.join()
    if child.exitcode != 0:
        raise SystemExit(f"pipeline failed (exit code {child.exitcode})")
    res = json.loads(result.read_text())

    from pipeline.demo import compare_with_truth
    from pipeline.store import Store

    T = args.frames
    with Store(out) as store:
        a = store.attrs
        fa = [store.frame_attrs(k) for k in range(T)]
        n_particles = store.n_particles
    n_points = int(fa[1]["n_points"])
    truth = compare_with_truth(out, scene, steps=[k * args.step for k in range(T)])["frames"]
    track_s = {int(k): v for k, v in res["track"].items()}
    searched = {int(k): v for k, v in res["searched"].items()}
    writes = {int(k): v for k, v in res.get("writes", {}).items()}
    rows = []
    for k in range(T):
        tr = track_s.get(k, 0.0)
        row = {"frame": str(k), "track": tr, "io": fa[k]["seconds_io"], "dic": fa[k]["seconds_dic"],
               "edge": fa[k].get("seconds_edge", 0.0), "metrics": fa[k]["seconds_metrics"],
               "write": writes.get(k, 0.0), "searched": str(searched.get(k, "-"))}
        row["total"] = row["track"] + row["io"] + row["dic"] + row["edge"] + row["metrics"] + row["write"]
        rows.append(row)
    steady = rows[2:]
    mean = {c: sum(r[c] for r in steady) / len(steady)
            for c in ("track", "io", "dic", "edge", "metrics", "write", "total")}
    rows.append({"frame": f"mean of {len(steady)} steady", "searched": "", **mean})
    cols = [("frame", ""), ("track", ".1f"), ("searched", ""), ("io", ".1f"), ("dic", ".1f"), ("edge", ".1f"),
            ("metrics", ".1f"), ("write", ".1f"), ("total", ".1f")]
    seg = float(a["seconds_segmentation"])
    first = rows[0]["total"] + rows[1]["total"]
    other = 12 if args.grid_step == 24 else 24
    scale = (args.grid_step / other) ** 2
    proj = seg + first + 88 * mean["total"]
    proj_other = seg + first + (rows[0]["dic"] + rows[1]["dic"]) * (scale - 1) + 88 * (
        mean["total"] + mean["dic"] * (scale - 1))
    sp = res["spent"]
    dic_total = float(a["seconds_dic"])
    kernel = sp.get("icgn", 0.0)
    poi_steady = sum(int(f["n_points"]) for f in fa[2:]) / max(sum(r["dic"] for r in steady), 1e-9)
    print(f"\nmachine: {machine()}; load average before the run {_load()}")
    print(f"frames: {T} x {scene.shape[1]} x {scene.shape[0]} px = {n_mpx:.0f} Mpx uint8, tiled BigTIFF "
          f"({args.compression or 'raw'}), piston steps 0..{(T - 1) * args.step} by {args.step}; {n_particles} "
          f"particles found of {scene.n_particles}; subset {args.subset} px, grid step {args.grid_step} px, "
          f"numba threads {args.threads or 'all'}, " + (f"{args.workers} dask workers (the DIC breakdown below "
                                                         "sees only this process: zeros)" if args.workers
                                                         else "particles in this process"))
    print(f"segmentation (frame 0): {seg:.1f} s; whole run (wall): {res['wall']:.1f} s")
    print(table(rows, cols).replace("| track |", "| tracking (s) |").replace("| io |", "| reading ROIs (s) |")
          .replace("| dic |", "| DIC (s) |").replace("| edge |", "| edges (s) |").replace("| metrics |", "| metrics (s) |").replace("| write |", "| writing (s) |")
          .replace("| total |", "| frame (s) |"))
    print(f"steady frame time {mean['total']:.1f} s at grid step {args.grid_step} "
          f"(floor: <= 40 s at step 24 on 2 cores, 500 Mpx)")
    if args.workers:  # the table sums the workers' task seconds: the wall time of the correlation phase instead
        wall_corr = float(a.get("seconds_correlation_wall", float("nan")))
        tasks = sum(r["io"] + r["dic"] + r["edge"] for r in rows[:T])
        share = wall_corr / tasks if tasks > 0 else float("nan")
        steady_wall = mean["track"] + (mean["io"] + mean["dic"] + mean["edge"]) * share + mean["metrics"] + mean["write"]
        print(f"{args.workers} workers: the ROI, DIC and edge columns are the sum of the workers' task seconds; the "
              f"correlation phase took {wall_corr:.1f} s of wall time for {tasks:.1f} s of tasks (x{share:.2f}), "
              f"so the steady frame's wall time is about {steady_wall:.1f} s")
    print(f"90-frame experiment: {proj / 3600:.2f} h at grid step {args.grid_step} (measured), "
          f"{proj_other / 3600:.2f} h at grid step {other} (DIC scaled by the points, x{scale:.2f})")
    dic_steady = sum(r["dic"] for r in steady)

    def breakdown(total, suffix=""):
        parts = [sp.get(name + suffix, 0.0) for name in ("icgn", "coefficients", "gradients", "integer_search")]
        return parts + [total, total - sum(parts)]

    names = ["IC-GN kernel (DIC points)", "B-spline prefilter", "node gradients",
             "FFT searches (starts, repeat test)", "DIC phase (sum of the tasks)", "rest (checks, maps, bookkeeping)"]
    brk = [{"part": n, "all": x, "steady": y}
           for n, x, y in zip(names, breakdown(dic_total), breakdown(dic_steady, "@steady"), strict=True)]
    print(table(brk, [("part", ""), ("all", ".1f"), ("steady", ".1f")]).replace(
        "| all |", "| all frames (s) |").replace("| steady |", f"| the {len(steady)} steady frames (s) |"))
    kernel_steady = sp.get("icgn@steady", 0.0)
    # the bare kernel (bench_speed's icgn) sets every point up; the pipeline sets a reference's points up once
    # (icgn_setup, timed at the reference) and iterates them frame after frame (icgn_prepared)
    per_setup = sp.get("setup", 0.0) / max(sp.get("setup_points", 0.0), 1.0)
    n_steady = sum(int(f["n_points"]) for f in fa[2:])
    bare_steady = kernel_steady + per_setup * n_steady
    print(f"points of interest: {n_points} per frame; DIC phase {poi_steady:,.0f} POI/s in the steady frames; "
          f"the kernel is {kernel_steady / max(dic_steady, 1e-9):.0%} of the DIC phase in the steady frames, "
          f"{kernel / max(dic_total, 1e-9):.0%} over all frames (the reference's one-off work included)")
    if args.workers:
        print("the kernel's share and the bare kernel's time: not measured with --workers (the workers' calls are "
              "not timed)")
    else:
        print(f"the bare kernel (each point set up, as bench_speed times it) would take {bare_steady:.1f} s on the "
              f"steady frames' points (their iterations {kernel_steady:.1f} s + {per_setup * 1e6:.2f} us of set-up a "
              f"point, measured where the references were set up): the DIC phase runs at "
              f"{bare_steady / max(dic_steady, 1e-9):.0%} of the bare kernel's POI/s on the same points (floor 80 %)")
    for k in range(1, T):
        tk = truth[k]
        print(f"frame {k}: {tk['converged']:.1%} converged; displacement error against the exact motion RMS "
              f"{tk['disp_rms']:.4f} px, max {tk['disp_max']:.3f} px; von Mises RMS {tk['vm_rms']:.1e}")
    if args.profile and not args.workers:
        buf = io.StringIO()
        pstats.Stats(args.profile, stream=buf).sort_stats("tottime").print_stats(25)
        print(f"the steady DIC steps' 25 costliest functions by own time (cProfile, {args.profile}):")
        print("\n".join(line for line in buf.getvalue().splitlines() if line.strip())[-3000:])
    peak = res["rss"]
    if args.workers:
        peak = peak + args.workers * res["rss_workers"]
        print(f"peak RSS: pipeline process {res['rss']:.2f} GB, largest worker {res['rss_workers']:.2f} GB (their sum "
              "is an upper bound: the pipeline process peaks while it segments and tracks, before the workers "
              "correlate)")
    print(f"peak RSS of the pipeline{' and its workers' if args.workers else ' process'} {peak:.2f} GB -> "
          f"{'PASS' if peak < 4.0 else 'FAIL'} (< 4 GB)")
    return {"px_per_mm": args.px_per_mm, "mpx": n_mpx, "n_points": n_points, "mean": mean, "peak": peak}


def _load() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "?"


if __name__ == "__main__":
    raise SystemExit(main())
