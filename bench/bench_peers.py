"""dic.correlate beside al-dic on the realistic grid: POI/s and RMS error against the known field.

    python bench/bench_peers.py [--size 2048] [--step 8] [--repeat 2] [--aldic /work/venv-peers/bin/python]

The pair: a 2048 x 2048 speckle pair (``synthetic.speckle``, affine field, 1.5 grey levels of noise), 31 px
subsets every 8 px (~60 000 points), affine shape, bicubic interpolation, 2 threads. al-dic (Augmented
Lagrangian DIC, the Python port of Jin Yang's MATLAB code; ``pip install al-dic``) runs in its own
environment through a subprocess (bench/_aldic_runner.py) on the same images, written to a temporary
folder, with the same nodes, subset and step: its FFT integer search on its grid, then its local 6-DOF
IC-GN (its Sections 3 and 4; the ADMM global steps that follow are left out: they smooth the field, they
do not find it). Both are timed warm (their compile and start-up apart), best of ``--repeat``; al-dic gets
``NUMBA_NUM_THREADS=2``. al-dic's IC-GN stops at ``tol`` = 1e-2 (its default) on ``|dp|``; the second al-dic
row uses 1e-3, about our ``Settings.tolerance``.

al-dic's points are all reported (it fills the ones it calls bad by inverse-distance interpolation); ours are
the converged ones (NaN elsewhere): the converged fraction is in the table.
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
from bench.bench_speed import _rate, realistic_pair  # noqa: E402

ALDIC = Path("/work/venv-peers/bin/python")


def ours(ref, de, pts, true, s: dic.Settings, repeat: int) -> dict:
    dt, r = _rate(ref, de, pts, s, repeat)
    ok = r.converged
    e = np.hypot(r.u - true[:, 0], r.v - true[:, 1])[ok]
    return {
        "method": f"dic.correlate ({s.subset} px, {s.shape}, {s.interpolation}, tolerance {s.tolerance:g})",
        "POI/s": len(pts) / dt,
        "s": dt,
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
        "converged": float(np.mean(out["conv_iter"] <= out["max_iter"])),
        "RMS px": float(np.sqrt(np.mean(e[good] ** 2))),
        "max px": float(e[good].max()),
        "detail": {k[2:]: float(v) for k, v in out.items() if k.startswith("t_")} | {"process wall s": wall,
                                                                                     "bad": int(out["bad"])},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=2048)
    ap.add_argument("--step", type=int, default=8)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--aldic", type=Path, default=ALDIC, help="the Python of an environment with al-dic installed")
    args = ap.parse_args()
    print(f"machine: {machine()}")
    ref, de, pts, true = realistic_pair(args.size, args.step)
    print(f"{args.size} x {args.size} pair, {len(pts):,} points every {args.step} px")
    s = dic.Settings(threads=2)
    rows = [ours(ref, de, pts, true, s, args.repeat)]
    if args.aldic.exists():
        for tol in (1e-2, 1e-3):
            row = aldic(args.aldic, ref, de, pts, true, subset=s.subset, step=args.step, search=s.search_radius,
                        tol=tol, repeat=args.repeat)
            print(f"  al-dic tol {tol:g}: stages (s) {row.pop('detail')}", flush=True)
            rows.append(row)
    else:
        print(f"al-dic not found at {args.aldic}: only our row")
    for row in rows:
        row["ours / it"] = rows[0]["POI/s"] / row["POI/s"]
    print(table(rows, [("method", "s"), ("POI/s", ",.0f"), ("s", ".2f"), ("converged", ".4f"), ("RMS px", ".4f"),
                       ("max px", ".4f"), ("ours / it", ".2f")]))


if __name__ == "__main__":
    main()
