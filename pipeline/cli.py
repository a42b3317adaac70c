"""``dic-run``: the command line (layer 5 of DESIGN.md: owns files, progress and printing).

Commands
--------
``dic-run --particles FRAMES... [--force FORCE.csv] [--config run.toml] [--set section.key=value] --out RUN.h5``
    The whole experiment: segmentation, tracking, per-particle DIC, observables, laws, figures, report.
    ``FRAMES`` is a folder, a glob or the frame files. ``--resume`` continues an interrupted run.
    ``--scheduler ADDRESS`` runs the particles as tasks on a dask.distributed cluster, ``--workers N`` on
    a local one (same results).
``dic-run --demo OUT_DIR [--set scene.kappa=0,0.5,1] [--config demo.toml] [--set section.key=value]``
    Synthetic compaction experiments with known truth (one per κ of ``[scene]``) through the same
    pipeline; prints measured against true values; with several κ, then the κ report.
``dic-run --report RUN1.h5 RUN2.h5 ... --out DIR [--frame K] [--allow-mixed] [--set report.kappa=...]``
    Several runs, one per softness ratio κ, in the letter's figures (one curve per κ), the joint fits and a
    report; ``--frame K`` adds Fig. 1b of frame K of every run.
``dic-run --pair REF DEF [--step N] [--subset N] [--out FILE.csv]``
    Correlate two image files on a regular grid and write the points, displacements, gradients, ZNCC and
    status as CSV.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import sys
import time
from pathlib import Path

import numpy as np

log = logging.getLogger("dic.cli")


def _parser() -> argparse.ArgumentParser:
    from pipeline.compare import describe_report
    from pipeline.config import describe
    from pipeline.demo import describe_scene

    p = argparse.ArgumentParser(
        prog="dic-run",
        description="Digital image correlation for 2-D granular packings.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="\n\n".join([describe(), describe_scene(), describe_report()]),
    )
    mode = p.add_mutually_exclusive_group(required=True)
    mode.add_argument(
        "--demo",
        nargs="?",
        const="dic_demo",
        metavar="OUT_DIR",
        help="run the particle pipeline on a built-in synthetic experiment with known truth (default OUT_DIR: dic_demo)",
    )
    mode.add_argument("--particles", nargs="+", metavar="FRAMES", help="frames: a folder, a glob or files")
    mode.add_argument("--report", nargs="+", metavar="RUN", type=Path,
                      help="compare finished runs (RUN.h5 files, one per kappa) in the letter's figures")
    mode.add_argument("--pair-demo", action="store_true", help="correlate one synthetic image pair with known truth")
    mode.add_argument("--pair", nargs=2, metavar=("REF", "DEF"), help="correlate two image files on a grid")
    p.add_argument("--subset", type=int, default=31, help="subset size in px (odd)")
    p.add_argument("--shape", default="affine", choices=["affine", "quadratic"], help="subset shape function")
    p.add_argument(
        "--interpolation", default="bicubic", choices=["bicubic", "quintic"], help="B-spline order"
    )
    p.add_argument("--step", type=int, default=10, help="grid step in px for --pair")
    p.add_argument("--search-radius", type=int, default=16, help="FFT search half-width in px")
    p.add_argument("--out", type=Path, default=None, help="output: RUN.h5 for --particles, CSV for --pair")
    p.add_argument("--force", type=Path, default=None, help="force log CSV (time, one or two sensors)")
    p.add_argument("--config", type=Path, default=None, help="TOML configuration (see the settings below)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="override one setting")
    p.add_argument("--resume", action="store_true", help="continue an interrupted --particles run (its inputs "
                   "must be unchanged: frames and force log are compared by content)")
    p.add_argument("--redo-changed", action="store_true",
                   help="--resume: take a changed force log (its summary, fits and figures are redone); a changed "
                        "frame always needs a run from scratch")
    p.add_argument("--frame", type=int, default=None, metavar="K",
                   help="--report: also draw Fig. 1b of frame K of every run (negative: from the end)")
    p.add_argument("--allow-mixed", action="store_true",
                   help="--report: go on without the runs that cannot be compared (they are named)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run the particles as tasks on this dask.distributed scheduler (e.g. tcp://host:8786)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="run the particles as tasks on a local dask cluster of N worker processes")
    p.add_argument("--no-progress", action="store_true", help="log lines instead of progress bars")
    p.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    return p


def _settings(args):
    import dic

    return dic.Settings(
        subset=args.subset,
        shape=args.shape,
        interpolation=args.interpolation,
        search_radius=args.search_radius,
    )


def _write_csv(path: Path, r) -> None:
    cols = np.column_stack(
        [
            r.points,
            r.u,
            r.v,
            r.grad.reshape(-1, 4),
            r.zncc,
            r.status.astype(float),
            r.iterations.astype(float),
        ]
    )
    header = "x_px,y_px,u_px,v_px,dudx,dudy,dvdx,dvdy,zncc,status,iterations"
    np.savetxt(path, cols, delimiter=",", header=header, comments="", fmt="%.8g")


def _pair_demo(args) -> int:
    import dic
    from synthetic import speckle as sy

    shape = (400, 520)
    center = (260.0, 200.0)

    class Demo(sy.Field):
        """10 % compression along x, 5 degree rotation, plus a 0.3 px sinusoidal ripple along y."""

        base = sy.rotation(5.0, center=center, scale=(0.9, 1.0), t=(2.4, -1.3))
        ripple = sy.Sinusoid(amplitude=0.3, period=150.0, component=1, axis=0)

        def displacement(self, X):
            return self.base.displacement(X) + self.ripple.displacement(X)

        def gradient(self, X, h=None):
            return self.base.gradient(X) + self.ripple.gradient(X)

    field = Demo()
    print("dic-run demo: rendering a synthetic speckle pair (analytic, 8 bit, noise 1.5 grey levels) ...")
    t = time.perf_counter()
    ref, de, _ = sy.image_pair(shape, field, noise=1.5, seed=1)
    print(f"  rendered {shape[1]} x {shape[0]} px in {time.perf_counter() - t:.1f} s")
    pts = sy.grid_points(shape, step=8, margin=48)
    s = _settings(args)
    t = time.perf_counter()
    r = dic.correlate(ref, de, pts[:4], settings=s)  # compiles the kernels on a first run (cached after)
    t_warm = time.perf_counter() - t
    t = time.perf_counter()
    r = dic.correlate(ref, de, pts, settings=s)
    dt = time.perf_counter() - t
    true = field.displacement(pts)
    g_true = field.gradient(pts)
    ok = r.converged
    err = np.hypot(r.u - true[:, 0], r.v - true[:, 1])
    gerr = np.sqrt(np.mean((r.grad - g_true)[ok] ** 2))
    print(f"  settings: {s}")
    print(f"  warm-up (compile or load cached kernels): {t_warm:.2f} s")
    print(
        f"  {len(pts)} points in {dt:.3f} s = {len(pts) / dt:,.0f} POI/s; status: {dic.status_counts(r.status)}"
    )
    print()
    print("  measured against true displacement (px), a sample of points:")
    print(f"  {'x':>6} {'y':>6} {'u true':>9} {'u meas':>9} {'v true':>9} {'v meas':>9} {'|error|':>8}")
    for k in np.linspace(0, len(pts) - 1, 8).astype(int):
        print(
            f"  {pts[k, 0]:6.0f} {pts[k, 1]:6.0f} {true[k, 0]:9.4f} {r.u[k]:9.4f} "
            f"{true[k, 1]:9.4f} {r.v[k]:9.4f} {err[k]:8.4f}"
        )
    print()
    print(f"  converged: {ok.mean() * 100:.1f} %")
    print(f"  displacement error: RMS {np.sqrt(np.mean(err[ok] ** 2)):.4f} px, max {err[ok].max():.4f} px")
    print(f"  gradient error: RMS {gerr:.2e}")
    if args.out is not None:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        _write_csv(out / "demo_result.csv", r)
        _error_map(out / "demo_error.png", pts, err, ok)
        print(f"  wrote {out / 'demo_result.csv'} and {out / 'demo_error.png'}")
    return 0 if ok.mean() > 0.95 else 1


def _frames_from(args_frames: list[str]) -> list[Path]:
    from dic.frames import frame_list

    if len(args_frames) == 1:
        return frame_list(args_frames[0])
    return frame_list(args_frames)


def _particles(args) -> int:
    from pipeline import config
    from pipeline.run import run_particles

    if args.out is None:
        raise ValueError("--particles needs --out RUN.h5")
    cfg = config.load(args.config, args.set)
    frames = _frames_from(args.particles)
    t = time.perf_counter()
    with _executor(args) as executor:
        out = run_particles(frames, args.out, config=cfg, force=args.force, resume=args.resume,
                            redo_changed=args.redo_changed,
                            progress=False if args.no_progress else None, executor=executor)
    print(f"dic-run: {len(frames)} frames done in {time.perf_counter() - t:.1f} s; wrote {out}")
    print(timing_line(out))
    return 0


@contextlib.contextmanager
def _executor(args):
    """None (particles run here), or a dask.distributed Client for --scheduler / --workers."""
    if args.scheduler is None and args.workers is None:
        yield None
        return
    if args.scheduler is not None and args.workers is not None:
        raise ValueError("give --scheduler ADDRESS or --workers N, not both")
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError as e:
        raise ValueError("--scheduler/--workers need dask.distributed: pip install 'dask[distributed]'") from e
    if args.scheduler is not None:
        try:
            client = Client(args.scheduler, timeout="20s")
        except OSError as e:
            raise ValueError(f"--scheduler {args.scheduler}: cannot connect ({e})") from e
        with client:
            log.info("dask: %d workers at %s", len(client.scheduler_info()["workers"]), args.scheduler)
            yield client
        return
    if args.workers < 1:
        raise ValueError(f"--workers {args.workers}: must be >= 1")
    with LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        log.info("dask: local cluster of %d workers", args.workers)
        yield client


def timing_line(out: Path) -> str:
    """Run time per frame and per particle, as stored in the output."""
    from pipeline.store import Store

    with Store(out) as store:
        a, n = store.attrs, store.n_particles
    return (f"dic-run: run time {a['seconds_per_frame']:.2f} s per frame, "
            f"{a['seconds_per_particle_frame'] * 1e3:.0f} ms per particle and frame ({n} particles); "
            f"segmentation {a['seconds_segmentation']:.1f} s, tracking {a['seconds_tracking']:.1f} s, "
            f"reading ROIs {a['seconds_io']:.1f} s, DIC {a['seconds_dic']:.1f} s "
            f"({a['poi_per_second']:,.0f} POI/s), metrics {a['seconds_metrics']:.1f} s")


def _demo(args) -> int:
    from pipeline import config
    from pipeline.demo import run_demo, scene_config

    sections = config.read_sections(args.config, args.set)
    scene = scene_config(sections.pop("scene", {}))
    config.build(sections)  # every other setting checked before any work
    out = Path(args.demo)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--demo {out}: exists and is not a directory")
    res = run_demo(out, scene=scene, sections=sections, progress=False if args.no_progress else None)
    worst = []
    for run in res["runs"].values():
        print(timing_line(run["run"]))
        worst.append(max(r["disp_rms"] for r in run["frames"]))
    return 0 if np.all(np.isfinite(worst)) else 1


def _report(args) -> int:
    from pipeline import config
    from pipeline.compare import report_config, report_runs

    if args.out is None:
        raise ValueError("--report needs --out DIR")
    sections = config.read_sections(args.config, args.set)
    other = sorted(set(sections) - {"report"})
    if other:
        raise ValueError(f"--report takes only [report] settings, not [{other[0]}]")
    report = report_runs(args.report, args.out, config=report_config(sections.get("report", {})),
                         allow_mixed=args.allow_mixed, frame=args.frame)
    print(f"dic-run: wrote {report}")
    return 0


def _error_map(path: Path, pts, err, ok) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4.5))
    sc = ax.scatter(pts[ok, 0], pts[ok, 1], c=err[ok], s=6, cmap="viridis")
    ax.scatter(pts[~ok, 0], pts[~ok, 1], c="red", s=6, label="not converged")
    ax.invert_yaxis()
    ax.set_aspect("equal")
    ax.set_xlabel("x (px)")
    ax.set_ylabel("y (px)")
    ax.set_title("demo: |measured - true| displacement (px)")
    fig.colorbar(sc, ax=ax)
    if (~ok).any():
        ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _read_grey(path: str) -> np.ndarray:
    """A grey image file, read as every frame is (:func:`dic.frames.read_image`); bad files exit clearly."""
    from dic.frames import read_image
    from dic.image import check_image

    try:
        return check_image(f"image ({Path(path).name})", read_image(path, name="image"))
    except FileNotFoundError as e:
        raise SystemExit(f"dic-run: image not found: {path}") from e
    except (ValueError, TypeError) as e:
        raise SystemExit(f"dic-run: {e}") from e


def _pair(args) -> int:
    import dic

    ref = _read_grey(args.pair[0])
    de = _read_grey(args.pair[1])
    if ref.shape != de.shape:
        raise SystemExit(f"dic-run: {args.pair[1]} has shape {de.shape}, {args.pair[0]} has {ref.shape}")
    pts = dic.grid_points(ref.shape, step=args.step, margin=args.subset // 2 + 2)
    t = time.perf_counter()
    r = dic.correlate(ref, de, pts, settings=_settings(args))
    dt = time.perf_counter() - t
    print(f"{len(pts)} points in {dt:.2f} s; status: {dic.status_counts(r.status)}")
    ok = r.converged
    if ok.any():
        print(f"mean u {np.mean(r.u[ok]):+.4f} px, mean v {np.mean(r.v[ok]):+.4f} px")
    if args.out is not None:
        _write_csv(args.out, r)
        print(f"wrote {args.out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(message)s"
    )
    for noisy in ("matplotlib", "PIL", "numba", "distributed", "bokeh", "tornado"):  # their INFO lines (font substitution, ...) are not ours
        logging.getLogger(noisy).setLevel(logging.WARNING)
    try:
        if args.demo is not None:
            return _demo(args)
        if args.pair_demo:
            return _pair_demo(args)
        if args.particles is not None:
            return _particles(args)
        if args.report is not None:
            return _report(args)
        return _pair(args)
    except (ValueError, OSError) as e:  # bad settings or input, a file that cannot be written: one clear line
        for line in str(e).splitlines():  # one line each (--report names every run it refuses on its own line)
            print(f"dic-run: {line}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:
        where = f" ({e})" if str(e) else ""
        print(f"dic-run: interrupted{where}; completed particles and frames are kept, continue with --resume",
              file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
