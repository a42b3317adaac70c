"""Slow, obviously correct reference implementations the fast kernels are tested against."""

from __future__ import annotations

import numpy as np
from scipy import ndimage, optimize

from dic.bspline import PAD


def spline_value(coef: np.ndarray, x: np.ndarray, y: np.ndarray, order: int) -> np.ndarray:
    """Evaluate padded B-spline coefficients with scipy (no prefilter: ``coef`` already are coefficients)."""
    return ndimage.map_coordinates(
        coef, [np.asarray(y) + PAD, np.asarray(x) + PAD], order=order, prefilter=False
    )


def zncc_map(ref: np.ndarray, deformed: np.ndarray, center, half: int, radius: int) -> np.ndarray:
    """ZNCC of the subset at ``center`` for every integer shift in ``[-radius, radius]^2`` (direct loops)."""
    cx, cy = center
    t = ref[cy - half : cy + half + 1, cx - half : cx + half + 1].astype(np.float64)
    t = t - t.mean()
    out = np.empty((2 * radius + 1, 2 * radius + 1))
    for iy, dy in enumerate(range(-radius, radius + 1)):
        for ix, dx in enumerate(range(-radius, radius + 1)):
            w = deformed[cy + dy - half : cy + dy + half + 1, cx + dx - half : cx + dx + half + 1].astype(
                np.float64
            )
            w = w - w.mean()
            out[iy, ix] = (t * w).sum() / np.sqrt((t * t).sum() * (w * w).sum())
    return out


def znssd_fit(ref: np.ndarray, deformed: np.ndarray, center, half: int, p0, order: int = 3) -> np.ndarray:
    """Affine warp ``[u, ux, uy, v, vx, vy]`` (px) minimising the ZNSSD directly (scipy least squares).

    A forward-additive formulation with scipy's own B-spline interpolation: independent of the IC-GN
    kernel but aiming at the same optimum.
    """
    cx, cy = center
    dy, dx = np.mgrid[-half : half + 1, -half : half + 1].astype(np.float64)
    f = ref[cy - half : cy + half + 1, cx - half : cx + half + 1].astype(np.float64).ravel()
    f = (f - f.mean()) / np.linalg.norm(f - f.mean())
    coef = ndimage.spline_filter(
        np.pad(deformed.astype(np.float64), PAD, mode="reflect"), order, mode="mirror"
    )

    def residual(p):
        x = cx + dx + p[0] + p[1] * dx + p[2] * dy
        y = cy + dy + p[3] + p[4] * dx + p[5] * dy
        g = spline_value(coef, x.ravel(), y.ravel(), order)
        g = (g - g.mean()) / np.linalg.norm(g - g.mean())
        return f - g

    return optimize.least_squares(residual, np.asarray(p0, dtype=np.float64), xtol=1e-12, ftol=1e-12).x
