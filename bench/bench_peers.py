"""dic.correlate beside al-dic on the realistic grid: POI/s and RMS error against the known field.

    python bench/bench_peers.py [--size 2048] [--step 8] [--repeat 2] [--aldic /work/venv-peers/bin/python]
                                [--pyvale /work/venv-peers/bin/python]
                                [--baseline /work/main]

The pair: a 2048 x 2048 speckle pair (``synthetic.speckle``, affine field, 1.5 grey levels of noise), 31 px
subsets every 8 px (~60 000 points), affine shape, bicubic interpolation, 2 threads. al-dic (Augmented
Lagrangian DIC, the Python port of Jin Yang's MATLAB code; ``pip install al-dic``) runs in its own
environment through a subprocess (bench/_aldic_runner.py) on the same images, written to a temporary
folder, with the same nodes, subset and step: its FFT integer search on its grid, then its local 6-DOF
IC-GN (its Sections 3 and 4; the ADMM global steps that follow are left out: they smooth the field, they
do not find it). Both are timed warm (their compile and start-up apart), best of ``--repeat``; al-dic gets
``NUMBA_NUM_THREADS=2``. al-dic's IC-GN stops at ``tol`` = 1e-2 (its default) on ``|dp|``; the second al-dic
row uses 1e-3, about our ``Settings.tolerance``. Our last row is ours at 1e-2, al-dic's default, reported beside
our default row (1e-3): the comparison at matched tolerance, both errors shown.

al-dic's points are all reported (it fills the ones it calls bad by inverse-distance interpolation); ours are
the converged ones (NaN elsewhere): the converged fraction is in the table.

pyvale (``pyvale.dic.calculate_2d``, the C++ engine of the Computer Aided Validation Team; ``pip install pyvale``)
runs in the same environment through bench/_pyvale_runner.py: its reliability-guided scan (multi-window FFT
start, then forward-additive Levenberg-Marquardt on ZNSSD, affine, cubic B-spline, grown from a seed at the
centre) with ``num_threads=2``. It lays its own grid (subset corners at multiples of the step); the runner
crops both images by 1 px so that grid is ours and gives it the ROI of our subsets, so it correlates exactly
our points. Its timed call includes its prefilters (a 5 px Gaussian of sigma 1 by default, the B-spline
coefficients) and its result file (it only writes files); its import and a warm-up run on a small crop are
reported apart. Rows: its defaults (``precision`` 1e-3 relative on ``|dp| / |p|`` and on the cost change,
FFT windows from ``max_displacement`` 64) and its settings nearest ours (no Gaussian prefilter,
``max_displacement`` = our ``search_radius``, ``precision`` 1.4e-4: its step test is relative, ``|dp| < precision
|p|``, and ``|p|`` is about the displacement, 7 px at this field's median point (2 to 16 px for 90 % of them),
so our 1e-3 px there). Its converged points are those it flags converged with ZNCC >= its ``threshold`` 0.9 (our
``min_zncc``); RMS and max are over those.
Besides the wall time (``s``, and ``POI/s`` from it), ``CPU s`` is the processor time of the timed run, all
threads together (``time.process_time``): on a machine shared with other work the wall time depends on what
else runs, the processor time much less; ``ours / it (CPU)`` compares those.

``--baseline PATH`` adds the row of another checkout of this project (an older ``dic``, e.g. the main branch
before a change), timed the same way in a subprocess on the same images: before and after in one run, with
the same load on the machine.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import dic  # noqa: E402
from bench._common import machine, table  # noqa: E402
from bench.bench_speed import realistic_pair  # noqa: E402

ALDIC = Path("/work/venv-peers/bin/python")
PYVALE = ALDIC
# pyvale rows: (label, calculate_2d keyword arguments); subset, step and threads are ours in both
PYVALE_SETTINGS = (
    ("its defaults: Gaussian prefilter 5 px, precision 1e-3, max_displacement 64", {}),
    ("settings near ours: no prefilter, precision 1.4e-4, max_displacement 16",
     {"image_filter_kernel": 1, "precision": 1.4e-4, "max_displacement": 16}),
)
#: al-dic's default IC-GN tolerance, at which the matched-tolerance row of ours runs too
MATCHED_TOL = 1e-2


def ours(ref, de, pts, true, s: dic.Settings, repeat: int) -> dict:
    dt, dc, r = _timed(ref, de, pts, s, repeat)
    ok = r.converged
    e = np.hypot(r.u - true[:, 0], r.v - true[:, 1])[ok]
    return {
        "method": f"dic.correlate ({s.subset} px, {s.shape}, {s.interpolation}, tolerance {s.tolerance:g})",
        "POI/s": len(pts) / dt,
        "s": dt,
        "CPU s": dc,
        "converged": float(ok.mean()),
        "RMS px": float(np.sqrt(np.mean(e**2))),
        "max px": float(e.max()),
    }


BASELINE = """
import sys, time
import numpy as np, dic
folder = sys.argv[1]
ref, de, pts = (np.load(f"{folder}/{k}.npy") for k in ("ref", "def", "points"))
s = dic.Settings(threads=2)
dic.correlate(ref, de, pts[:64], settings=s)
best = None
for _ in range(int(sys.argv[2])):
    t, c = time.perf_counter(), time.process_time()
    r = dic.correlate(ref, de, pts, settings=s)
    dt, dc = time.perf_counter() - t, time.process_time() - c
    if best is None or dt < best[0]:
        best = (dt, dc, r)
dt, dc, r = best
np.savez(f"{folder}/baseline.npz", dt=dt, cpu=dc, u=r.u, v=r.v, converged=r.converged)
"""


def _timed(ref, de, pts, s: dic.Settings, repeat: int):
    """Warm-up, then the fastest of ``repeat`` runs: (wall s, CPU s, result)."""
    dic.correlate(ref, de, pts[:64], settings=s)
    best = None
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        r = dic.correlate(ref, de, pts, settings=s)
        dt, dc = time.perf_counter() - t, time.process_time() - c
        if best is None or dt < best[0]:
            best = (dt, dc, r)
    return best


def baseline(checkout: Path, ref, de, pts, true, repeat: int) -> dict:
    """Our row computed by the ``dic`` of another checkout (a subprocess with that checkout first on the path)."""
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        np.save(folder / "ref.npy", ref)
        np.save(folder / "def.npy", de)
        np.save(folder / "points.npy", np.asarray(pts, dtype=np.float64))
        env = dict(os.environ, PYTHONPATH=str(checkout))
        subprocess.run([sys.executable, "-c", BASELINE, str(folder), str(repeat)], env=env, cwd=checkout, check=True,
                       capture_output=True, text=True)
        out = dict(np.load(folder / "baseline.npz"))
    ok = out["converged"]
    e = np.hypot(out["u"] - true[:, 0], out["v"] - true[:, 1])[ok]
    return {
        "method": f"dic.correlate of {checkout} (defaults as above)",
        "POI/s": len(pts) / float(out["dt"]),
        "s": float(out["dt"]),
        "CPU s": float(out["cpu"]),
        "converged": float(ok.mean()),
        "RMS px": float(np.sqrt(np.mean(e**2))),
        "max px": float(e.max()),
    }


def aldic(python: Path, ref, de, pts, true, *, subset: int, step: int, search: int, tol: float, repeat: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        np.save(folder / "ref.npy", ref)
        np.save(folder / "def.npy", de)
        np.save(folder / "points.npy", np.asarray(pts, dtype=np.float64))
        params = {"winsize": subset - 1, "step": step, "search": search, "tol": tol, "repeat": repeat}
        (folder / "params.json").write_text(json.dumps(params))
        env = dict(os.environ, NUMBA_NUM_THREADS="2", OMP_NUM_THREADS="2", PYTHONPATH="")
        t = time.perf_counter()
        subprocess.run([str(python), str(ROOT / "bench" / "_aldic_runner.py"), str(folder)], env=env, check=True,
                       capture_output=True, text=True)
        wall = time.perf_counter() - t
        out = dict(np.load(folder / "aldic.npz"))
    e = np.hypot(out["u"] - true[:, 0], out["v"] - true[:, 1])
    good = np.isfinite(e)
    return {
        "method": f"al-dic local IC-GN ({subset} px subset, affine, Catmull-Rom bicubic, tol {tol:g})",
        "POI/s": len(pts) / float(out["t_total"]),
        "s": float(out["t_total"]),
        "CPU s": float(out["t_cpu"]),
        "converged": float(np.mean(out["conv_iter"] <= out["max_iter"])),
        "RMS px": float(np.sqrt(np.mean(e[good] ** 2))),
        "max px": float(e[good].max()),
        "detail": {k[2:]: float(v) for k, v in out.items() if k.startswith("t_")} | {"process wall s": wall,
                                                                                     "bad": int(out["bad"])},
    }


class PeerNotRun(RuntimeError):
    """A peer that could not be run here (not installed, or its run failed): the reason is the message."""


def pyvale(python: Path, ref, de, pts, true, *, subset: int, step: int, kwargs: dict, label: str,
           repeat: int) -> dict:
    if not python.exists():
        raise PeerNotRun(f"no Python at {python}")
    env = dict(os.environ, NUMBA_NUM_THREADS="2", OMP_NUM_THREADS="2", PYTHONPATH="")
    probe = subprocess.run([str(python), "-c", "import pyvale.dic"], env=env, capture_output=True, text=True,
                           cwd=tempfile.gettempdir())  # its import writes plotter_log.log to the working directory
    if probe.returncode:
        raise PeerNotRun(f"import pyvale.dic failed in {python}: {probe.stderr.strip().splitlines()[-1:]}")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        np.save(folder / "ref.npy", ref)
        np.save(folder / "def.npy", de)
        np.save(folder / "points.npy", np.asarray(pts, dtype=np.float64))
        params = {"subset": subset, "step": step, "threads": 2, "repeat": repeat, "kwargs": kwargs}
        (folder / "params.json").write_text(json.dumps(params))
        t = time.perf_counter()
        run = subprocess.run([str(python), str(ROOT / "bench" / "_pyvale_runner.py"), str(folder)], env=env,
                             capture_output=True, text=True, cwd=folder)
        wall = time.perf_counter() - t
        if run.returncode:
            tail = (run.stderr or run.stdout).strip().splitlines()[-3:]
            raise PeerNotRun(f"bench/_pyvale_runner.py exited {run.returncode}: {' / '.join(tail)}")
        out = dict(np.load(folder / "pyvale.npz"))
    ok = out["converged"] & (out["cost"] >= kwargs.get("threshold", 0.9))
    du, dv = out["u"] - true[:, 0], out["v"] - true[:, 1]
    e = np.hypot(du, dv)[ok]
    return {
        "method": f"pyvale RG ({subset} px, affine, cubic B-spline; {label})",
        "POI/s": len(pts) / float(out["t_total"]),
        "s": float(out["t_total"]),
        "CPU s": float(out["t_cpu"]),
        "converged": float(ok.mean()),
        "RMS px": float(np.sqrt(np.mean(e**2))),
        "max px": float(e.max()),
        "detail": {"stages s": {k[2:]: float(v) for k, v in out.items() if k.startswith("s_")}
                   | {"other (checks, Gaussian)": round(float(out["t_total"]) - sum(float(v) for k, v in out.items()
                                                                                  if k.startswith("s_")), 3)},
                   "import s": round(float(out["t_import"]), 2),
                   f"warm-up s ({int(out['n_warmup'])} points)": round(float(out["t_warmup"]), 2),
                   "process wall s": round(wall, 2), "points it returned of ours": int(out["found"]),
                   "others": int(out["extra"]), "mean iterations": round(float(out["niter"][ok].mean()), 2),
                   "mean error u, v px": (float(f"{du[ok].mean():.2e}"), float(f"{dv[ok].mean():.2e}"))},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=2048)
    ap.add_argument("--step", type=int, default=8)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--aldic", type=Path, default=ALDIC, help="the Python of an environment with al-dic installed")
    ap.add_argument("--pyvale", type=Path, default=PYVALE, help="the Python of an environment with pyvale installed")
    ap.add_argument("--baseline", type=Path, help="another checkout of this project, timed in the same run")
    args = ap.parse_args()
    print(f"machine: {machine()}")
    ref, de, pts, true = realistic_pair(args.size, args.step)
    print(f"{args.size} x {args.size} pair, {len(pts):,} points every {args.step} px")
    s = dic.Settings(threads=2)
    rows = [ours(ref, de, pts, true, s, args.repeat)]
    if args.baseline is not None:
        rows.append(baseline(args.baseline.resolve(), ref, de, pts, true, args.repeat))
    # matched convergence tolerance: ours at al-dic's default (1e-2), beside our default row above
    matched = ours(ref, de, pts, true, dic.Settings(threads=2, tolerance=MATCHED_TOL), args.repeat)
    matched["method"] += " [matched to al-dic's default tol]"
    rows.append(matched)
    if args.aldic.exists():
        for tol in (1e-2, 1e-3):
            row = aldic(args.aldic, ref, de, pts, true, subset=s.subset, step=args.step, search=s.search_radius,
                        tol=tol, repeat=args.repeat)
            print(f"  al-dic tol {tol:g}: stages (s) {row.pop('detail')}", flush=True)
            rows.append(row)
    else:
        print(f"al-dic not found at {args.aldic}: no al-dic rows")
    for label, kwargs in PYVALE_SETTINGS:
        try:
            row = pyvale(args.pyvale, ref, de, pts, true, subset=s.subset, step=args.step, kwargs=kwargs,
                         label=label, repeat=args.repeat)
        except PeerNotRun as exc:
            print(f"pyvale: not run: {exc}", flush=True)
            break
        print(f"  pyvale {label}: {row.pop('detail')}", flush=True)
        rows.append(row)
    for row in rows:
        row["ours / it"] = rows[0]["POI/s"] / row["POI/s"]
        row["ours / it (CPU)"] = row["CPU s"] / rows[0]["CPU s"]
    print(table(rows, [("method", "s"), ("POI/s", ",.0f"), ("s", ".2f"), ("CPU s", ".2f"), ("converged", ".4f"),
                       ("RMS px", ".4f"), ("max px", ".4f"), ("ours / it", ".2f"), ("ours / it (CPU)", ".2f")]))
    peer = [r for r in rows if r["method"].startswith("al-dic") and f"tol {MATCHED_TOL:g})" in r["method"]]
    if peer:
        print(f"matched tolerance {MATCHED_TOL:g} (ours and al-dic's default): ours / al-dic "
              f"{matched['POI/s'] / peer[0]['POI/s']:.2f} (wall), {peer[0]['CPU s'] / matched['CPU s']:.2f} (CPU); "
              f"default rows: {rows[0]['POI/s'] / peer[0]['POI/s']:.2f} (wall), "
              f"{peer[0]['CPU s'] / rows[0]['CPU s']:.2f} (CPU)")


if __name__ == "__main__":
    main()
