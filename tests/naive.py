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


def deformed_sums(ref_f, gx, gy, valid, coef, center, half: int, p_px, order: int = 3):
    """What the IC-GN kernel accumulates over the deformed subset at one warp (``p_px``, pixel units), pixel by
    pixel with scipy's B-spline: ``(status, sum g', sum g'^2, sum (f - fm) g', sum J g')`` with ``g' = g - fm``,
    ``fm`` the mean of the valid reference pixels and ``J`` the kernel's steepest-descent row in its normalised
    units (``half`` times the gradient times ``1, xi, eta`` and, quadratic, ``xi^2 / 2, xi eta, eta^2 / 2``).
    Status 3 (OUT_OF_BOUNDS) when a valid pixel's warped position leaves the deformed image, sums then None."""
    cx, cy = center
    rows, cols = ref_f.shape
    dy, dx = (a.ravel() for a in np.mgrid[-half : half + 1, -half : half + 1])
    keep = (cx + dx >= 0) & (cx + dx < cols) & (cy + dy >= 0) & (cy + dy < rows)
    keep[keep] &= valid[(cy + dy)[keep], (cx + dx)[keep]] != 0
    dx, dy = dx[keep], dy[keep]
    yy, xx = cy + dy, cx + dx
    fm = ref_f[yy, xx].mean()
    u, v = _warp(np.asarray(p_px, dtype=np.float64), dx.astype(np.float64), dy.astype(np.float64))
    x, y = xx + u, yy + v
    drows, dcols = coef.shape[0] - 2 * PAD, coef.shape[1] - 2 * PAD
    if not np.all((x >= 0) & (x <= dcols - 1) & (y >= 0) & (y <= drows - 1)):
        return 3, None
    g = spline_value(coef, x, y, order) - fm
    xi, eta = dx / half, dy / half
    basis = [np.ones_like(xi), xi, eta] + ([0.5 * xi * xi, xi * eta, 0.5 * eta * eta] if len(p_px) == 12 else [])
    J = np.array([half * gx[yy, xx] * b for b in basis] + [half * gy[yy, xx] * b for b in basis])
    return 0, (g.sum(), (g * g).sum(), ((ref_f[yy, xx] - fm) * g).sum(), J @ g)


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


def raster_grain(xdef, xref, tri, r0, r1, c0, c1, qoff, out):
    """Reference points of the samples of rows ``[r0, r1)`` x columns ``[c0, c1)`` covered by a mesh, one
    triangle after the other (the last one wins on a shared edge); ``out`` ``((r1 - r0) * (c1 - c0) * q * q,
    2)`` is left untouched (NaN) where no triangle covers a sample (the compaction renderer before numba)."""
    q = len(qoff)
    nc = c1 - c0
    for a, b, c in tri:
        A = xdef[a]
        e1, e2 = xdef[b] - A, xdef[c] - A
        det = e1[0] * e2[1] - e1[1] * e2[0]
        if det == 0.0:
            continue
        xs, ys = (A[0], A[0] + e1[0], A[0] + e2[0]), (A[1], A[1] + e1[1], A[1] + e2[1])
        i0, i1 = max(r0, int(np.floor(min(ys) - 0.5))), min(r1 - 1, int(np.ceil(max(ys) + 0.5)))
        j0, j1 = max(c0, int(np.floor(min(xs) - 0.5))), min(c1 - 1, int(np.ceil(max(xs) + 0.5)))
        if i1 < i0 or j1 < j0:
            continue
        ii, bq, jj, aq = np.meshgrid(np.arange(i0, i1 + 1), np.arange(q), np.arange(j0, j1 + 1), np.arange(q),
                                     indexing="ij")
        y, x = ii + qoff[bq], jj + qoff[aq]
        ok = (y >= min(ys)) & (y <= max(ys)) & (x >= min(xs)) & (x <= max(xs))
        dx, dy = x - A[0], y - A[1]
        l1 = (dx * e2[1] - dy * e2[0]) / det
        l2 = (e1[0] * dy - e1[1] * dx) / det
        ok &= (l1 >= 0.0) & (l2 >= 0.0) & (l1 + l2 <= 1.0)
        k = (((ii - r0) * nc + (jj - c0)) * q * q + bq * q + aq)[ok]
        R = xref[a]
        f1, f2 = xref[b] - R, xref[c] - R
        out[k, 0] = R[0] + l1[ok] * f1[0] + l2[ok] * f2[0]
        out[k, 1] = R[1] + l1[ok] * f1[1] + l2[ok] * f2[1]


def compaction_band(exp, step: int, layout, style, r0: int, r1: int, quadrature: int) -> np.ndarray:
    """Rows ``[r0, r1)`` of a compaction frame without noise, the way the renderer did it before numba: the
    reference point of every sample by `raster_grain`, the speckle there by `synthetic.speckle.Speckle`,
    coverage-weighted sums in numpy."""
    from synthetic.compaction.render import grain_speckle

    nodes, weights = np.polynomial.legendre.leggauss(int(quadrature))
    qoff, qw = nodes / 2.0, weights / 2.0
    q = len(qoff)
    cols = layout.shape[1]
    val = np.zeros((r1 - r0, cols))
    cov = np.zeros((r1 - r0, cols))
    w2 = np.outer(qw, qw).ravel()
    for g in range(exp.n_particles):
        xdef = layout.to_px(exp.nodes_mm(g, step))
        x0, y0 = xdef.min(axis=0)
        x1, y1 = xdef.max(axis=0)
        i0, i1 = max(r0, int(np.floor(y0 - 1))), min(r1, int(np.ceil(y1 + 1)) + 1)
        j0, j1 = max(0, int(np.floor(x0 - 1))), min(cols, int(np.ceil(x1 + 1)) + 1)
        if i1 <= i0 or j1 <= j0:
            continue
        n = (i1 - i0) * (j1 - j0) * q * q
        X = np.full((n, 2), np.nan)
        raster_grain(xdef, layout.to_px(exp.reference_nodes_mm(g)), exp.elements(g), i0, i1, j0, j1, qoff, X)
        hit = ~np.isnan(X[:, 0])
        intensity = np.zeros(n)
        intensity[hit] = grain_speckle(exp, g, layout, style).intensity(X[hit, 0], X[hit, 1])
        wt = np.tile(w2, n // (q * q)) * hit
        shape = (i1 - i0, j1 - j0, q * q)
        val[i0 - r0 : i1 - r0, j0:j1] += (intensity * wt).reshape(shape).sum(axis=2)
        cov[i0 - r0 : i1 - r0, j0:j1] += wt.reshape(shape).sum(axis=2)
    out = val + np.maximum(1.0 - cov, 0.0) * style.background
    over = cov > 1.0
    out[over] = val[over] / cov[over]
    return out


def subpixel_contour_levels(grey: np.ndarray, mask: np.ndarray, level: float) -> np.ndarray:
    """The grey image the segmentation's sub-pixel contour is traced on, built over the whole window as
    before `tracking.segment._subpixel_contour` converted only the pixels along the mask's edge: the float32
    grey clamped above ``level`` inside the mask and below it outside, padded by one pixel outside."""
    eps = 1e-3
    g = np.asarray(grey, dtype=np.float32)
    g = np.where(mask, np.maximum(g, level + eps), np.minimum(g, level - eps)).astype(np.float64)
    return np.pad(g, 1, constant_values=level - eps)


def touching_length(polygon: np.ndarray, distance: np.ndarray, tolerance: float) -> float:
    """Length of a closed polygon where ``distance`` (linear along each edge) is at most ``tolerance``, edge
    by edge in whole-array numpy (what :func:`dic.kernels.polygons.touching_length` replaced)."""
    p = np.asarray(polygon, dtype=np.float64)
    f = np.asarray(distance, dtype=np.float64) - tolerance
    f0, f1 = f, np.roll(f, -1)
    seg = np.hypot(*(np.roll(p, -1, axis=0) - p).T)
    both = (f0 <= 0) & (f1 <= 0)
    cross = (f0 <= 0) != (f1 <= 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.where(f0 <= 0, f0 / (f0 - f1), f1 / (f1 - f0))
    frac = np.where(cross, np.clip(frac, 0.0, 1.0), 0.0)
    return float(np.sum(seg * both) + np.sum(seg * frac))
