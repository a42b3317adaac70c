"""Speed of dic.correlate: POI/s, where the time goes, compile and cached start-up time, and
scikit-image's phase_cross_correlation on the same subsets for comparison.

    python bench/bench_speed.py

The headline row is the realistic grid (issue 11): a 2048 x 2048 speckle pair, 31 px subsets every 8 px
(~60 000 points), affine field, 1.5 grey levels of noise, 2 threads; the dense 3 px grid on a 1000 x 800
pair (where neighbours' starts are nearly exact) follows. Affine shape, bicubic B-spline, 31 px subsets
unless said; warm-up excluded from every timing and reported on its own. bench/bench_peers.py puts the
realistic row beside al-dic.
"""

from __future__ import annotations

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
from dic.correlate import _Problem, kernel_options  # noqa: E402
from dic.image import Prepared  # noqa: E402
from dic.kernels.icgn import icgn, icgn_prepared, icgn_setup  # noqa: E402
from synthetic import speckle as sy  # noqa: E402

SHAPE = (800, 1000)
STARTUP = """
import time
t0 = time.perf_counter()
import numpy as np, dic
t1 = time.perf_counter()
img = (np.random.default_rng(0).random((64, 80)) * 200).astype(np.uint8)
dic.correlate(img, img, [[40.0, 32.0]])
t2 = time.perf_counter()
print(f"{t1 - t0:.3f} {t2 - t1:.3f}")
"""


def _startup(cache: str) -> tuple[float, float]:
    env = dict(os.environ, NUMBA_CACHE_DIR=cache)
    out = subprocess.run([sys.executable, "-c", STARTUP], env=env, capture_output=True, text=True, check=True)
    a, b = out.stdout.split()
    return float(a), float(b)


def realistic_pair(size: int = 2048, step: int = 8):
    """The realistic grid of issue 11: reference, deformed, points (31 px subsets fit, 40 px margin) and
    their true displacements."""
    c = size / 2.0
    field = sy.Affine(A=((0.01, 0.004), (-0.003, -0.008)), t=(3.3, -2.6), center=(c, c))
    ref, de, _ = sy.image_pair((size, size), field, noise=1.5, seed=7)
    pts = sy.grid_points((size, size), step=step, margin=40)
    return ref, de, pts, field.displacement(pts)


def _rate(ref, de, pts, s, repeat=3):
    dic.correlate(ref, de, pts[:64], settings=s)
    best = None
    for _ in range(repeat):
        t = time.perf_counter()
        r = dic.correlate(ref, de, pts, settings=s)
        dt = time.perf_counter() - t
        if best is None or dt < best[0]:
            best = (dt, r)
    return best


def main() -> None:
    print(f"machine: {machine()}")
    # ---- compile and cached start-up (fresh processes, fresh cache directory)
    with tempfile.TemporaryDirectory() as cache:
        imp1, first = _startup(cache)
        imp2, cached = _startup(cache)
    print()
    print("start-up (fresh process): import dic, then the first correlate() of one point")
    print(
        table(
            [
                {"case": "empty numba cache (compiles)", "import s": imp1, "first call s": first},
                {"case": "cached kernels", "import s": imp2, "first call s": cached},
            ],
            [("case", "s"), ("import s", ".2f"), ("first call s", ".2f")],
        )
    )

    def row(label, ref, de, pts, true, s):
        dt, r = _rate(ref, de, pts, s)
        ok = r.converged
        e = np.hypot(r.u - true[:, 0], r.v - true[:, 1])[ok]
        tm = r.timings
        checks = sum(tm.get(k, 0.0) for k in ("maps", "texture", "repeats", "residual", "verify"))
        return {
            "case": label,
            "POI/s": len(pts) / dt,
            "iter": float(r.iterations[ok].mean()),
            "RMS px": float(np.sqrt(np.mean(e**2))),
            "prefilter s": tm["prefilter"],
            "fft s": tm["fft"],
            "icgn s": tm["icgn"],
            "checks s": checks,
            "total s": dt,
        }

    t = time.perf_counter()
    big = realistic_pair()
    print(f"\nrendered the 2048 x 2048 pair in {time.perf_counter() - t:.1f} s")
    rows = [row(f"realistic: 2048^2, 31 px every 8 px ({len(big[2]):,} points), 2 threads", *big,
                dic.Settings(threads=2))]
    del big
    field = sy.Affine(A=((0.01, 0.004), (-0.003, -0.008)), t=(3.3, -2.6), center=(500.0, 400.0))
    t = time.perf_counter()
    ref, de, _ = sy.image_pair(SHAPE, field, noise=1.5, seed=7)
    print(f"rendered {SHAPE[1]}x{SHAPE[0]} pair in {time.perf_counter() - t:.1f} s")
    pts = sy.grid_points(SHAPE, step=3, margin=40)
    true = field.displacement(pts)

    # ---- throughput and breakdown
    for label, s in [
        ("dense: 31 px every 3 px, 2 threads", dic.Settings(threads=2)),
        ("31 px, 1 thread", dic.Settings(threads=1)),
        ("31 px, FFT start at every point", dic.Settings(threads=2, seed_spacing=0)),
        ("31 px, tolerance 1e-4", dic.Settings(threads=2, tolerance=1e-4)),
        ("21 px, 2 threads", dic.Settings(threads=2, subset=21)),
        ("31 px quadratic", dic.Settings(threads=2, shape="quadratic")),
        ("31 px quintic", dic.Settings(threads=2, interpolation="quintic")),
    ]:
        rows.append(row(label, ref, de, pts, true, s))
    print(f"\nthroughput: the realistic grid, then {len(pts):,} points (grid step 3 px) on {SHAPE[1]}x{SHAPE[0]}; "
          "affine field, noise 1.5 grey levels; checks = the uniqueness tests' stages")
    print(
        table(
            rows,
            [
                ("case", "s"),
                ("POI/s", ",.0f"),
                ("iter", ".2f"),
                ("RMS px", ".4f"),
                ("prefilter s", ".3f"),
                ("fft s", ".3f"),
                ("icgn s", ".3f"),
                ("checks s", ".3f"),
                ("total s", ".3f"),
            ],
        )
    )

    # ---- inside the kernel: set-up (gradients, Hessian, inverse) against one iteration
    s = dic.Settings(threads=2)
    prob = _Problem(Prepared(ref, s.order), Prepared(de, s.order), None, s)
    c = np.rint(pts).astype(np.int64)
    p0 = np.zeros((len(c), 6))
    p0[:, 0], p0[:, 3] = true[:, 0] / s.half, true[:, 1] / s.half
    times = {}
    for mi in (1, 2, 3):
        opts = kernel_options(s)._replace(max_iterations=mi, tolerance=1e-12, min_valid=400, max_shift=2.0)
        icgn(prob.images, c, p0, opts)
        times[mi] = np.inf
        for _ in range(3):  # best of 3: one timing of a noisy machine made the set-up's share negative
            t = time.perf_counter()
            icgn(prob.images, c, p0, opts)
            times[mi] = min(times[mi], time.perf_counter() - t)
    per_it = (times[3] - times[1]) / 2
    setup = times[1] - per_it
    # the kernel as run to convergence, and with each point's set-up made once and reused (icgn_setup, then
    # icgn_prepared: what a sequence's frames after the reference's pay; the same bits)
    opts = kernel_options(s)
    best = {"icgn": np.inf, "icgn_setup": np.inf, "icgn_prepared": np.inf}
    for _ in range(5):  # interleaved, best of 5: the shared machine's speed drifts by tens of % within minutes
        t = time.perf_counter()
        icgn(prob.images, c, p0, opts)
        best["icgn"] = min(best["icgn"], time.perf_counter() - t)
        t = time.perf_counter()
        st, rows_su = icgn_setup(prob.images, c, opts, 6)
        best["icgn_setup"] = min(best["icgn_setup"], time.perf_counter() - t)
        t = time.perf_counter()
        icgn_prepared(prob.images, c, p0, opts, st, rows_su)
        best["icgn_prepared"] = min(best["icgn_prepared"], time.perf_counter() - t)
    print("\nIC-GN kernel profile (2 threads), per point:")
    print(
        table(
            [
                {
                    "stage": "subset set-up (mean, Hessian, inverse, checks)",
                    "us/point": 1e6 * setup / len(c),
                    "POI/s": "",
                },
                {
                    "stage": "one iteration (interpolate 961 px, residual, update)",
                    "us/point": 1e6 * per_it / len(c),
                    "POI/s": "",
                },
                {"stage": "icgn to convergence (each point set up)", "us/point": 1e6 * best["icgn"] / len(c),
                 "POI/s": f"{len(c) / best['icgn']:,.0f}"},
                {"stage": "icgn_setup alone (once per reference in a sequence)",
                 "us/point": 1e6 * best["icgn_setup"] / len(c), "POI/s": ""},
                {"stage": "icgn_prepared to convergence (the set-up reused)",
                 "us/point": 1e6 * best["icgn_prepared"] / len(c), "POI/s": f"{len(c) / best['icgn_prepared']:,.0f}"},
            ],
            [("stage", "s"), ("us/point", ".2f"), ("POI/s", "")],
        )
    )

    # ---- scikit-image on the same subsets
    from skimage.registration import phase_cross_correlation

    sub = pts[:: max(1, len(pts) // 400)][:400].astype(int)
    h = 15
    true_sub = field.displacement(sub.astype(float))
    sk_rows = []
    for norm in ("phase", None):
        t = time.perf_counter()
        est = []
        for x, y in sub:
            a = ref[y - h : y + h + 1, x - h : x + h + 1].astype(float)
            b = de[y - h : y + h + 1, x - h : x + h + 1].astype(float)
            # phase_cross_correlation(b, a) returns the (row, col) shift that registers a onto b: the motion
            shift, _, _ = phase_cross_correlation(b, a, upsample_factor=100, normalization=norm)
            est.append(shift[::-1])
        dt_sk = time.perf_counter() - t
        e_sk = np.hypot(*(np.asarray(est) - true_sub).T)
        sk_rows.append(
            {
                "method": f"skimage phase_cross_correlation (normalization={norm})",
                "POI/s": len(sub) / dt_sk,
                "RMS px": float(np.sqrt(np.mean(e_sk**2))),
                "max px": float(e_sk.max()),
            }
        )
    r = dic.correlate(ref, de, sub.astype(float), settings=dic.Settings(threads=2))
    t = time.perf_counter()
    r = dic.correlate(ref, de, sub.astype(float), settings=dic.Settings(threads=2))
    dt_dic = time.perf_counter() - t
    e_dic = np.hypot(r.u - true_sub[:, 0], r.v - true_sub[:, 1])
    print(
        f"\nscikit-image phase_cross_correlation (upsample 100) vs dic.correlate, the same {len(sub)} 31 px subsets"
    )
    print("(displacements up to ~8 px; skimage compares windows cut at the same place, upsample_factor=100)")
    print(
        table(
            [
                *sk_rows,
                {
                    "method": "dic.correlate (FFT seeds + IC-GN)",
                    "POI/s": len(sub) / dt_dic,
                    "RMS px": float(np.sqrt(np.nanmean(e_dic**2))),
                    "max px": float(np.nanmax(e_dic)),
                },
            ],
            [("method", "s"), ("POI/s", ",.0f"), ("RMS px", ".4f"), ("max px", ".4f")],
        )
    )


if __name__ == "__main__":
    main()
