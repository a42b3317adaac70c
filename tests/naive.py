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


def _warp(p: np.ndarray, dx: np.ndarray, dy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Displacement of local offsets ``(dx, dy)`` under a pixel-unit warp: affine ``[u, ux, uy, v, vx, vy]``
    or quadratic ``[u, ux, uy, uxx, uxy, uyy, v, vx, vy, vxx, vxy, vyy]`` (the kernel's parameter order)."""
    n = len(p) // 2
    basis = [np.ones_like(dx), dx, dy] + ([0.5 * dx * dx, dx * dy, 0.5 * dy * dy] if n == 6 else [])
    return sum(c * b for c, b in zip(p[:n], basis, strict=True)), sum(c * b for c, b in zip(p[n:], basis, strict=True))


def znssd_fit(ref: np.ndarray, deformed: np.ndarray, center, half: int, p0, order: int = 3) -> np.ndarray:
    """The warp (pixel units, about ``center``) minimising the ZNSSD directly (scipy least squares).

    ``p0`` has 6 entries (affine, ``[u, ux, uy, v, vx, vy]``) or 12 (quadratic,
    ``[u, ux, uy, uxx, uxy, uyy, v, vx, vy, vxx, vxy, vyy]``, the kernel's order and units). A
    forward-additive formulation with scipy's own B-spline interpolation and scipy's optimiser: independent
    of the IC-GN kernel (no inverse composition, no Hessian of its own, no normalised coordinates) but
    aiming at the same optimum.
    """
    cx, cy = center
    dy, dx = (a.ravel() for a in np.mgrid[-half : half + 1, -half : half + 1].astype(np.float64))
    f = ref[cy - half : cy + half + 1, cx - half : cx + half + 1].astype(np.float64).ravel()
    f = (f - f.mean()) / np.linalg.norm(f - f.mean())
    coef = ndimage.spline_filter(
        np.pad(deformed.astype(np.float64), PAD, mode="reflect"), order, mode="mirror"
    )

    def residual(p):
        u, v = _warp(p, dx, dy)
        g = spline_value(coef, cx + dx + u, cy + dy + v, order)
        g = (g - g.mean()) / np.linalg.norm(g - g.mean())
        return f - g

    return optimize.least_squares(residual, np.asarray(p0, dtype=np.float64), xtol=1e-12, ftol=1e-12).x


def subset_texture(f, gx, gy, valid, resid, center, half: int) -> dict:
    """The sums of :func:`dic.kernels.texture.subset_texture` for one subset, with numpy on a masked window."""
    cx, cy = center
    rows, cols = f.shape
    dy, dx = np.mgrid[-half : half + 1, -half : half + 1]
    yy, xx = cy + dy, cx + dx
    inside = (yy >= 0) & (yy < rows) & (xx >= 0) & (xx < cols)
    yi, xi = yy[inside], xx[inside]
    m = valid[yi, xi].astype(bool)
    yi, xi = yi[m], xi[m]
    xi_n, eta_n = (dx[inside][m] / half), (dy[inside][m] / half)
    v = f[yi, xi]
    g2 = gx[yi, xi] ** 2 + gy[yi, xi] ** 2
    w = g2
    return {
        "valid": float(len(v)),
        "ssf": float(((v - v.mean()) ** 2).sum()),
        "sssig": float(g2.sum()),
        "resid": float(resid[yi, xi].astype(np.float64).sum()),
        "w": float(w.sum()),
        "wx": float((w * xi_n).sum()),
        "wy": float((w * eta_n).sum()),
        "wxx": float((w * xi_n * xi_n).sum()),
        "wxy": float((w * xi_n * eta_n).sum()),
        "wyy": float((w * eta_n * eta_n).sum()),
        "x": float(xi_n.sum()),
        "y": float(eta_n.sum()),
        "xx": float((xi_n * xi_n).sum()),
        "xy": float((xi_n * eta_n).sum()),
        "yy": float((eta_n * eta_n).sum()),
    }


def match_residual(f, deformed_coef, order: int, center, half: int, p_px) -> float:
    """Sum of squared ZNSSD residuals (grey levels, scaled to the reference's contrast) of an affine warp
    ``[u, ux, uy, v, vx, vy]`` (px) about ``center``, every pixel of the subset kept (scipy interpolation)."""
    cx, cy = center
    dy, dx = np.mgrid[-half : half + 1, -half : half + 1].astype(np.float64)
    p = np.asarray(p_px, dtype=np.float64)
    x = cx + dx + p[0] + p[1] * dx + p[2] * dy
    y = cy + dy + p[3] + p[4] * dx + p[5] * dy
    g = spline_value(deformed_coef, x.ravel(), y.ravel(), order)
    v = f[cy - half : cy + half + 1, cx - half : cx + half + 1].astype(np.float64).ravel()
    ft, gt = v - v.mean(), g - g.mean()
    return float(((ft - np.linalg.norm(ft) / np.linalg.norm(gt) * gt) ** 2).sum())


def plane_fit_gradient(points: np.ndarray, displacement: np.ndarray, *, window: float, valid=None, labels=None,
                       min_points: int = 6) -> np.ndarray:
    """Pointwise least-squares displacement gradient, one ``numpy.linalg.lstsq`` per point.

    For every valid point, the valid points of its region within ``window`` (itself included) are fitted
    with ``u = a + b (x - x_i) + c (y - y_i)`` (and likewise ``v``); ``(b, c)`` is its gradient row. NaN
    where fewer than ``min_points`` neighbours or a rank-deficient fit. All pairs are compared: O(N^2).
    """
    X = np.asarray(points, dtype=np.float64)
    U = np.asarray(displacement, dtype=np.float64)
    ok = np.isfinite(U).all(1) & (np.ones(len(X), bool) if valid is None else np.asarray(valid, bool))
    lab = np.zeros(len(X), int) if labels is None else np.asarray(labels)
    out = np.full((len(X), 2, 2), np.nan)
    for i in np.flatnonzero(ok):
        near = ok & (lab == lab[i]) & (np.hypot(*(X - X[i]).T) <= window)
        if near.sum() < min_points:
            continue
        A = np.column_stack([np.ones(near.sum()), X[near] - X[i]])
        coef, _, rank, _ = np.linalg.lstsq(A, U[near], rcond=None)
        if rank == 3:
            out[i] = coef[1:].T
    return out
