"""Large strain: error against the number of increments and the reference-update threshold, and the cost.

A soft disk (radius 120 px) is squeezed to 60 % of its width while turning 20 degrees, in N frames; the
frames are rendered analytically (noise 1.5 grey levels). For each N and reference strategy: cumulative
displacement RMS error at the last frame, von Mises error of C (least-squares strain window of 20 px),
number of reference frames used, and time per frame.

    python bench/bench_sequence.py
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import dic  # noqa: E402
from bench._common import machine, table  # noqa: E402
from dic.strain import least_squares_gradient, right_cauchy_green, von_mises  # noqa: E402
from synthetic import speckle as sy  # noqa: E402

SHAPE = (280, 300)
C = (150.0, 140.0)
R = 120.0


def main() -> None:
    print(f"machine: {machine()}")
    speckle = sy.make_speckle((0, SHAPE[1], 0, SHAPE[0]), seed=5)
    yy, xx = np.mgrid[: SHAPE[0], : SHAPE[1]]
    mask = np.hypot(xx - C[0], yy - C[1]) < R - 2
    pts = sy.grid_points(SHAPE, step=6, margin=10)
    pts = pts[np.hypot(pts[:, 0] - C[0], pts[:, 1] - C[1]) < R - 14]
    rows = []
    for n in (5, 10, 20, 40):

        def field(k, n=n):
            return sy.rotation(
                20.0 * k / n, center=C, scale=(1 - 0.4 * k / n, 1.0), t=(6.0 * k / n, -4.0 * k / n)
            )

        rng = np.random.default_rng(1)
        frames = [
            sy.render(
                speckle,
                SHAPE,
                None if k == 0 else field(k),
                noise=1.5,
                seed=rng,
                region=sy.disk(C, R),
                quadrature=3,
            )
            for k in range(n + 1)
        ]
        truth = field(n)
        vm_true = von_mises(right_cauchy_green(truth.gradient(pts)))
        cases = [("fixed", {}), ("incremental", {})] + [
            ("auto", {"update_strain": t}) for t in (0.02, 0.05, 0.1)
        ]
        for mode, kw in cases:
            list(dic.correlate_sequence(frames[:2], pts, mask=mask, reference=mode, **kw))  # warm-up
            t = time.perf_counter()
            res = list(dic.correlate_sequence(frames, pts, mask=mask, reference=mode, **kw))
            dt = time.perf_counter() - t
            last = res[-1]
            ok = last.converged
            true = truth.displacement(pts)
            e = np.hypot(last.u - true[:, 0], last.v - true[:, 1])[ok]
            g = least_squares_gradient(pts, last.displacement, window=20.0, valid=ok)
            dvm = von_mises(right_cauchy_green(g)) - vm_true
            refs = len({int(r.reference.max()) for r in res})
            rows.append(
                {
                    "frames": n,
                    "reference": mode + (f" {kw['update_strain']:g}" if kw else ""),
                    "refs used": refs,
                    "conv %": 100 * ok.mean(),
                    "RMS px": float(np.sqrt(np.mean(e**2))) if e.size else float("nan"),
                    "vm RMS": float(np.sqrt(np.nanmean(dvm**2))),
                    "vm max": float(np.nanmax(np.abs(dvm))),
                    "s/frame": dt / n,
                }
            )
            print(rows[-1], flush=True)
    print(f"\n{len(pts)} points, 31 px affine subsets; 'auto x': update_strain = x (update_zncc 0.95)")
    print(
        table(
            rows,
            [
                ("frames", "d"),
                ("reference", "s"),
                ("refs used", "d"),
                ("conv %", ".1f"),
                ("RMS px", ".4f"),
                ("vm RMS", ".1e"),
                ("vm max", ".1e"),
                ("s/frame", ".3f"),
            ],
        )
    )


if __name__ == "__main__":
    main()
