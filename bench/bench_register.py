"""Tracking's fine registration (``dic.register_window``: one IC-GN subset the size of a particle) at
2400 dpi: time, workspace and accuracy against an exact rigid motion.

    python bench/bench_register.py                    # particles of radius 300, 945 and 1417 px
    python bench/bench_register.py --radii 300        # a quick run

A particle of 20 or 30 mm at 2400 dpi (94.5 px/mm) has a radius of 945 or 1417 px: 2.8 or 6.3 Mpx of mask in
one subset. The kernel reads the subset in place, so its per-point workspace (``vec``, the Hessian and its
inverse, the warp matrices) is the same few hundred bytes whatever the subset size; the time is the
prefilter of both windows (B-spline coefficients and gradients, once per call) plus one pass over the used
pixels per iteration (measured as the difference with a one-iteration call). The start is 0.05 deg and 0.7 px off the truth (what the ECC approach leaves);
``max_pixels`` is tracking's default subsample (``TrackSettings.max_points``) and all of the mask. CPU
seconds of this process (the machine may be shared: wall time is printed too).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench._common import machine, table  # noqa: E402
from dic.image import Prepared  # noqa: E402
from dic.kernels.icgn import VEC_ROWS  # noqa: E402
from dic.register import register_window  # noqa: E402
from dic.rotation import polar_angle, rotation_matrix  # noqa: E402
from synthetic import speckle as sy  # noqa: E402

ANGLE, SHIFT = 0.8, (0.3, -0.2)


def _case(radius: int, seed: int = 1):
    n = 2 * radius + 60
    c = (n / 2.0, n / 2.0)
    field = sy.rotation(ANGLE, center=c, t=SHIFT)
    sp = sy.make_speckle((-20, n + 20, -20, n + 20), seed=seed)
    rng = np.random.default_rng(seed)
    ref = sy.render(sp, (n, n), None, quadrature=2, noise=1.0, seed=rng)
    de = sy.render(sp, (n, n), field, quadrature=2, noise=1.0, seed=rng)
    yy, xx = np.mgrid[:n, :n]
    mask = np.hypot(xx - c[0], yy - c[1]) < radius
    A = rotation_matrix(ANGLE + 0.05)
    W0 = np.column_stack([A, np.asarray(c) + np.asarray(SHIFT) + 0.5 - A @ np.asarray(c)])
    return c, ref, de, mask, W0


def _best(fn, repeat: int = 3):
    """Least CPU time of ``repeat`` calls, its wall time and the result."""
    best = (np.inf, np.inf, None)
    for _ in range(repeat):
        t, w = time.process_time(), time.perf_counter()
        out = fn()
        best = min(best, (time.process_time() - t, time.perf_counter() - w, out), key=lambda b: b[0])
    return best


def _measure(radius: int) -> list[dict]:
    c, ref, de, mask, W0 = _case(radius)
    register_window(ref[:64, :64], de[:64, :64], mask[:64, :64], W0, (32, 32))  # compile / load the kernel
    prep = _best(lambda: (Prepared(ref, 3).gradients, Prepared(de, 3).coef))[0]  # the prefilter alone
    rows = []
    for max_pixels in (200_000, None):
        def run(**kw):
            return register_window(ref, de, mask, W0, c, max_pixels=max_pixels, **kw)  # noqa: B023 - called at once

        one = _best(lambda: run(max_iterations=1))[0]
        cpu, wall, r = _best(lambda: run(tolerance=1e-4))
        q = r.warp @ np.array([c[0], c[1], 1.0])
        rows.append({
            "radius px": radius, "mask Mpx": mask.sum() / 1e6, "pixels used": r.n_pixels,
            "status": r.status.name, "iterations": r.iterations, "CPU s": cpu, "wall s": wall,
            "prefilter CPU s": prep,
            "per iteration ms": 1e3 * max(cpu - one, 0.0) / max(r.iterations - 1, 1),
            "centre error px": float(np.hypot(*(q - (np.asarray(c) + SHIFT)))),
            "rotation error deg": float(polar_angle(r.warp[:, :2]) - ANGLE),
        })
    return rows


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--radii", default="300,945,1417", help="particle radii in px (comma-separated)")
    args = ap.parse_args(argv)
    print(f"machine: {machine()}")
    rows = [row for radius in args.radii.split(",") for row in _measure(int(radius))]
    nbytes = 8 * (VEC_ROWS * 6 + 3 * 36 + 4 * 9 + 18 + 12)
    print(f"\nregister_window on one particle-sized subset; per-point workspace {nbytes} bytes whatever the size")
    print(table(rows, [("radius px", "d"), ("mask Mpx", ".2f"), ("pixels used", ",d"), ("status", "s"),
                       ("iterations", "d"), ("CPU s", ".2f"), ("wall s", ".2f"), ("prefilter CPU s", ".2f"),
                       ("per iteration ms", ".1f"), ("centre error px", ".5f"), ("rotation error deg", "+.5f")]))


if __name__ == "__main__":
    main()
