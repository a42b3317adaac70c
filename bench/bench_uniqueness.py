"""The trade-off of the uniqueness checks: false matches on unrelated images against correct matches kept.

    python bench/bench_uniqueness.py [--points 10000] [--subsets 7,9,11,13,15,21,31] [--quick] [--costs]

Table 1: points reported CONVERGED on two *unrelated* speckle images (nothing can be found there), per
subset size, for the FFT start with search radii 16 and 40 and for a caller's start (zeros, random).
Table 2: on *related* images with known fields (translation, affine, 10 % compression with a 5 degree
rotation, 45 % tension with a 10 degree rotation in one step, and the DIC Challenge 1.0 sample 1 frames
when ../shared/data is there), the fraction of points converged, the fraction converged within 0.1 px of
the truth, and the RMS error of the converged ones. Only ``dic.correlate`` and ``dic.Settings(subset,
search_radius)`` are used, so the same file runs on an older tree to give the numbers before the checks.
Table 3 (``--costs``): the seconds of each stage, the checks' among them, on the realistic grid.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import dic  # noqa: E402
from bench._common import machine, table  # noqa: E402
from bench.bench_speed import _rate, realistic_pair  # noqa: E402
from synthetic import speckle as sy  # noqa: E402

DATA = ROOT.parent / "shared" / "data"


def _unrelated(shape, seed=1):
    ext = (-60, shape[1] + 60, -60, shape[0] + 60)
    a = sy.render(sy.make_speckle(ext, seed=seed), shape, None, noise=1.5, seed=seed + 1)
    b = sy.render(sy.make_speckle(ext, seed=seed + 2), shape, None, noise=1.5, seed=seed + 3)
    return a, b


def false_matches(subsets, n_points: int) -> list[dict]:
    side = int(np.ceil(np.sqrt(n_points))) * 4 + 40
    shape = (side, side + 40)
    a, b = _unrelated(shape)
    step = max(2, int(np.sqrt((shape[0] - 40) * (shape[1] - 40) / n_points)))
    pts = sy.grid_points(shape, step=step, margin=20)[:n_points]
    rng = np.random.default_rng(0)
    starts = {
        "FFT, R 16": (16, None),
        "FFT, R 40": (40, None),
        "init 0": (16, np.zeros((len(pts), 2))),
        "init random": (16, np.column_stack([rng.uniform(-12, 12, (len(pts), 2)), rng.uniform(-0.1, 0.1, (len(pts), 4))])),
    }
    rows = []
    for subset in subsets:
        row = {"subset": subset, "points": len(pts)}
        t = time.perf_counter()
        for name, (radius, init) in starts.items():
            r = dic.correlate(a, b, pts, settings=dic.Settings(subset=subset, search_radius=radius), init=init)
            row[name] = int(r.converged.sum())
        row["s"] = time.perf_counter() - t
        rows.append(row)
        print(f"  unrelated, subset {subset}: {row}", flush=True)
    return rows


def _pairs(data: Path):
    shape, c = (300, 380), (190.0, 150.0)
    fields = {
        "translation": sy.translation(0.37, -0.61),
        "affine": sy.Affine(A=((0.02, 0.01), (0.0, 0.0)), t=(0.4, -0.3), center=c),
        "compression+rotation": sy.rotation(5.0, center=c, scale=(0.9, 1.0), t=(1.3, -0.8)),
        "tension 45 %+rotation": sy.rotation(10.0, center=c, scale=(1.45, 1.0)),
    }
    for name, f in fields.items():
        ref, de, _ = sy.image_pair(shape, f, noise=1.5, seed=4)
        pts = sy.grid_points(shape, step=7, margin=50)
        yield name, ref, de, pts, f.displacement(pts)
    sample = data / "dic_challenge1_sample1"
    if sample.is_dir():
        import tifffile

        ref = tifffile.imread(sample / "trxy_s2_00.tif")
        pts = sy.grid_points(ref.shape, step=10, margin=40)
        for k in (5, 10, 20):
            de = tifffile.imread(sample / f"trxy_s2_{k:02d}.tif")
            yield f"DIC Challenge 1 frame {k}", ref, de, pts, np.tile([0.05 * k, -0.05 * k], (len(pts), 1))


def correct_matches(subsets, data: Path) -> list[dict]:
    rows = []
    for name, ref, de, pts, true in _pairs(data):
        for subset in subsets:
            t = time.perf_counter()
            r = dic.correlate(ref, de, pts, settings=dic.Settings(subset=subset))
            e = np.hypot(r.u - true[:, 0], r.v - true[:, 1])
            ok = r.converged
            rows.append(
                {
                    "pair": name,
                    "subset": subset,
                    "points": len(pts),
                    "converged": float(ok.mean()),
                    "within 0.1 px": float((ok & (e <= 0.1)).mean()),
                    "off > 0.1 px": int((ok & (e > 0.1)).sum()),
                    "RMS px": float(np.sqrt(np.mean(e[ok] ** 2))) if ok.any() else float("nan"),
                    "s": time.perf_counter() - t,
                }
            )
        print(f"  related, {name}: done", flush=True)
    return rows


def check_costs(repeat: int = 2) -> list[dict]:
    """Seconds of each stage of ``dic.correlate`` on the realistic grid: 31 px subsets every 8 px on a
    2048 x 2048 pair (affine field, 1.5 grey levels of noise), best of ``repeat``."""
    ref, de, pts, _ = realistic_pair()
    dt, r = _rate(ref, de, pts, dic.Settings(threads=2), repeat=repeat)
    tm = r.timings
    stages = [
        ("prefilter (B-spline coefficients, both images)", "prefilter"),
        ("noise level and residual maps (both images)", "maps"),
        ("texture pass: leverage, speckles, decisiveness", "texture"),
        ("repeated-texture probes (FFT)", "repeats"),
        ("FFT start of the seeds", "fft"),
        ("IC-GN", "icgn"),
        ("residual test (screen, exact where undecided)", "residual"),
        ("verification by larger subsets", "verify"),
    ]
    rows = [{"stage": label, "s": tm.get(key, 0.0), "% of IC-GN": 100 * tm.get(key, 0.0) / tm["icgn"]}
            for label, key in stages]
    rows.append({"stage": f"total ({len(pts)} points, {len(pts) / dt:,.0f} POI/s, converged "
                          f"{r.converged.mean():.4f})", "s": dt, "% of IC-GN": 100 * dt / tm["icgn"]})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=10000, help="points per unrelated pair")
    ap.add_argument("--subsets", default="7,9,11,13,15,17,21,25,31")
    ap.add_argument("--quick", action="store_true", help="1500 points, subsets 7, 11, 15, 31")
    ap.add_argument("--data", type=Path, default=DATA, help="folder of the shared real images")
    ap.add_argument("--related-only", action="store_true", help="table 2 only")
    ap.add_argument("--costs", action="store_true", help="also the cost of each check on the realistic grid")
    args = ap.parse_args()
    subsets = [7, 11, 15, 31] if args.quick else [int(x) for x in args.subsets.split(",")]
    n_points = 1500 if args.quick else args.points
    print(f"machine: {machine()}")
    t0 = time.perf_counter()
    fm = [] if args.related_only else false_matches(subsets, n_points)
    cm = correct_matches(subsets, args.data)
    if fm:
        print(f"\nfalse matches: points reported CONVERGED on two unrelated speckle images (1.5 grey levels of "
              f"noise), {fm[0]['points']} points per run")
        print(table(fm, [("subset", "d"), ("points", "d"), ("FFT, R 16", "d"), ("FFT, R 40", "d"), ("init 0", "d"),
                         ("init random", "d"), ("s", ".1f")]))
    print("\ncorrect matches on related images with a known field (1.5 grey levels of noise; DIC Challenge: real noise)")
    print(table(cm, [("pair", "s"), ("subset", "d"), ("points", "d"), ("converged", ".3f"), ("within 0.1 px", ".3f"),
                     ("off > 0.1 px", "d"), ("RMS px", ".4f"), ("s", ".1f")]))
    if args.costs:
        print("\ncost of each stage on the realistic grid (31 px subsets every 8 px, 2048 x 2048, 2 threads)")
        print(table(check_costs(), [("stage", "s"), ("s", ".3f"), ("% of IC-GN", ".1f")]))
    print(f"\ntotal {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
