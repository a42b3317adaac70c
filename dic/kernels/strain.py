"""Pointwise least-squares displacement gradients over a strain window (numba).

For every point ``i`` the displacements of the valid points ``j`` of the same region within ``radius`` are
fitted with a plane ``u_j = a + b (x_j - x_i) + c (y_j - y_i)`` (and likewise ``v``); ``(b, c)`` is the
gradient. Neighbours are found on a grid of cells of side ``radius``.

:func:`boundary_affine_fits` is the same kind of fit at a particle's contour points, from their nearest DIC
points (given): the value of the plane there, which moves the reference contour to the deformed boundary.
:func:`quadratic_fit_curvatures` fits a quadratic instead, to any fields at the points, for their second
derivatives (``dic.strain.subset_smoothing_correction``).

References
----------
B. Pan, A. Asundi, H. Xie, J. Gao, "Digital image correlation using iterative least squares and pointwise
least squares for displacement field and strain field measurements", Opt. Lasers Eng. 47 (2009) 865,
doi:10.1016/j.optlaseng.2008.10.014.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange


@njit(parallel=True, cache=True)
def plane_fit_gradients(
    X, U, valid, labels, cell_start, cell_count, order, x0, y0, ncx, ncy, radius, min_points
):
    """Least-squares gradients; returns ``grad`` (N, 2, 2) (NaN where fewer than ``min_points`` valid
    neighbours or a degenerate neighbourhood) and the neighbour count (N,).

    Points are binned: ``order`` lists point indices sorted by cell, cell ``c = cy * ncx + cx`` holds
    ``order[cell_start[c] : cell_start[c] + cell_count[c]]``.
    """
    n = X.shape[0]
    grad = np.full((n, 2, 2), np.nan)
    count = np.zeros(n, dtype=np.int32)
    r2 = radius * radius
    for i in prange(n):
        if not valid[i]:
            continue
        xi = X[i, 0]
        yi = X[i, 1]
        cx = int(math.floor((xi - x0) / radius))
        cy = int(math.floor((yi - y0) / radius))
        s1 = 0.0
        sx = 0.0
        sy = 0.0
        sxx = 0.0
        sxy = 0.0
        syy = 0.0
        su = 0.0
        sux = 0.0
        suy = 0.0
        sv = 0.0
        svx = 0.0
        svy = 0.0
        m = 0
        for jy in range(cy - 1, cy + 2):
            if jy < 0 or jy >= ncy:
                continue
            for jx in range(cx - 1, cx + 2):
                if jx < 0 or jx >= ncx:
                    continue
                c = jy * ncx + jx
                for q in range(cell_start[c], cell_start[c] + cell_count[c]):
                    j = order[q]
                    if not valid[j] or labels[j] != labels[i]:
                        continue
                    dx = X[j, 0] - xi
                    dy = X[j, 1] - yi
                    if dx * dx + dy * dy > r2:
                        continue
                    u = U[j, 0]
                    v = U[j, 1]
                    s1 += 1.0
                    sx += dx
                    sy += dy
                    sxx += dx * dx
                    sxy += dx * dy
                    syy += dy * dy
                    su += u
                    sux += u * dx
                    suy += u * dy
                    sv += v
                    svx += v * dx
                    svy += v * dy
                    m += 1
        count[i] = m
        if m < min_points:
            continue
        # centred normal equations for the slopes: [[Sxx, Sxy], [Sxy, Syy]] [b, c] = [Sux, Suy]
        mx = sx / s1
        my = sy / s1
        axx = sxx - s1 * mx * mx
        axy = sxy - s1 * mx * my
        ayy = syy - s1 * my * my
        det = axx * ayy - axy * axy
        if not (det > 1e-9 * (axx + ayy) * (axx + ayy)):
            continue
        bu = sux - mx * su
        cu = suy - my * su
        bv = svx - mx * sv
        cv = svy - my * sv
        grad[i, 0, 0] = (ayy * bu - axy * cu) / det
        grad[i, 0, 1] = (axx * cu - axy * bu) / det
        grad[i, 1, 0] = (ayy * bv - axy * cv) / det
        grad[i, 1, 1] = (axx * cv - axy * bv) / det
    return grad, count


@njit(inline="always", cache=True)
def _continuous_weight(d, d_next):
    """The continuous weighting of :func:`boundary_affine_fits`: ``(1 - (d / d_next)^2)^2``, clipped to [0, 1]."""
    t = d / d_next
    w = min(max(1.0 - t * t, 0.0), 1.0)
    return w * w


@njit(cache=True)
def continuous_weights(dist, k):
    """``(M, k)`` weights of the ``k`` nearest neighbours of each row of ``dist`` (``(M, k + 1)`` distances,
    the ``k + 1``-th neighbour's last) in :func:`boundary_affine_fits`' continuous weighting, the kernel's own
    numbers (for the rows a caller solves otherwise)."""
    out = np.empty((dist.shape[0], k))
    for m in range(dist.shape[0]):
        dk = max(dist[m, k], 1e-12)
        for q in range(k):
            out[m, q] = _continuous_weight(dist[m, q], dk)
    return out


@njit(parallel=True, cache=True)
def boundary_affine_fits(Xb, Xv, dv, idx, dist, k, weighted, rcond):
    """The value at each contour point ``Xb[m]`` of the least-squares affine fit to the displacements ``dv`` of
    its ``k`` nearest valid points ``Xv[idx[m, :k]]`` (``metrics.fields.deformed_boundary``), in coordinates
    relative to the contour point and scaled by the neighbours' RMS distance, once per weighting ``weighted[w]``
    (0: equal weights; 1: each neighbour weighted by ``(1 - (d / d_{k+1})^2)^2`` (``dist[m]``, with the
    ``k + 1``-th neighbour's distance), which falls to 0 at the next point so that the fit changes continuously
    along the contour). The neighbours and their scale are found once for all the weightings.

    The 3 x 3 normal equations are summed in float64 and solved by cofactors; ``good[w, m]`` is False where
    ``|det N| <= rcond |N|_F^3`` (nearly collinear neighbours), and the caller solves those rows otherwise
    (their value here is undefined). Returns ``(values (W, M, 2), good (W, M))``: what the batched numpy solve
    computed, to rounding, without its (M, k, 3) temporaries (28 of the 40 ms a 2400-dpi grain's outline
    took)."""
    m_pts = Xb.shape[0]
    n_w = weighted.shape[0]
    out = np.full((n_w, m_pts, 2), np.nan)
    good = np.zeros((n_w, m_pts), np.bool_)
    for m in prange(m_pts):
        x0 = Xb[m, 0]
        y0 = Xb[m, 1]
        ss = 0.0
        for q in range(k):
            j = idx[m, q]
            ex = Xv[j, 0] - x0
            ey = Xv[j, 1] - y0
            ss += ex * ex + ey * ey
        scale = max(math.sqrt(ss / k), 1e-12)
        for wi in range(n_w):
            wt = weighted[wi] != 0
            dk = max(dist[m, k], 1e-12) if wt else 1.0
            n00 = n01 = n02 = n11 = n12 = n22 = 0.0
            r0u = r1u = r2u = r0v = r1v = r2v = 0.0
            for q in range(k):
                j = idx[m, q]
                a1 = (Xv[j, 0] - x0) / scale
                a2 = (Xv[j, 1] - y0) / scale
                w = _continuous_weight(dist[m, q], dk) if wt else 1.0
                n00 += w
                n01 += w * a1
                n02 += w * a2
                n11 += w * a1 * a1
                n12 += w * a1 * a2
                n22 += w * a2 * a2
                bu = dv[j, 0]
                bv = dv[j, 1]
                r0u += w * bu
                r1u += w * a1 * bu
                r2u += w * a2 * bu
                r0v += w * bv
                r1v += w * a1 * bv
                r2v += w * a2 * bv
            c00 = n11 * n22 - n12 * n12
            c01 = n02 * n12 - n01 * n22
            c02 = n01 * n12 - n02 * n11
            det = n00 * c00 + n01 * c01 + n02 * c02
            norm = math.sqrt(n00 * n00 + n11 * n11 + n22 * n22 + 2.0 * (n01 * n01 + n02 * n02 + n12 * n12))
            if abs(det) > rcond * norm * norm * norm:
                good[wi, m] = True
                out[wi, m, 0] = (c00 * r0u + c01 * r1u + c02 * r2u) / det
                out[wi, m, 1] = (c00 * r0v + c01 * r1v + c02 * r2v) / det
    return out, good


@njit(cache=True, parallel=True)
def quadratic_fit_curvatures(X, F, valid, cell_start, cell_count, order, x0, y0, ncx, ncy, radius, min_points):
    """Second derivatives of K fields by a local quadratic least-squares fit.

    For every valid point i, each column of ``F`` (N, K) is fitted over the valid points within ``radius``
    (binned as in `plane_fit_gradients`) by ``c0 + c1 dx + c2 dy + c3 dx^2 + c4 dx dy + c5 dy^2`` (dx, dy
    from point i, scaled by ``radius``). Returns ``d2`` (N, K, 3): ``f_xx, f_xy, f_yy`` at point i, NaN where
    fewer than ``min_points`` neighbours or the 6 x 6 normal matrix is ill-conditioned (a pivot of its
    Cholesky factor below 1e-8 of its diagonal)."""
    n = X.shape[0]
    K = F.shape[1]
    d2 = np.full((n, K, 3), np.nan)
    r2 = radius * radius
    for i in prange(n):
        if not valid[i]:
            continue
        xi = X[i, 0]
        yi = X[i, 1]
        cx = int(math.floor((xi - x0) / radius))
        cy = int(math.floor((yi - y0) / radius))
        A = np.zeros((6, 6))
        b = np.zeros((6, K))
        phi = np.empty(6)
        m = 0
        # the cell walk of `plane_fit_gradients`, inlined (a shared helper returning the neighbours' indices
        # would allocate an array per point)
        for jy in range(cy - 1, cy + 2):
            if jy < 0 or jy >= ncy:
                continue
            for jx in range(cx - 1, cx + 2):
                if jx < 0 or jx >= ncx:
                    continue
                c = jy * ncx + jx
                for q in range(cell_start[c], cell_start[c] + cell_count[c]):
                    j = order[q]
                    if not valid[j]:
                        continue
                    dx = X[j, 0] - xi
                    dy = X[j, 1] - yi
                    if dx * dx + dy * dy > r2:
                        continue
                    dx /= radius
                    dy /= radius
                    phi[0] = 1.0
                    phi[1] = dx
                    phi[2] = dy
                    phi[3] = dx * dx
                    phi[4] = dx * dy
                    phi[5] = dy * dy
                    for r in range(6):
                        for s in range(r + 1):
                            A[r, s] += phi[r] * phi[s]
                        for k in range(K):
                            b[r, k] += phi[r] * F[j, k]
                    m += 1
        if m < min_points:
            continue
        # Cholesky of the lower triangle in place
        ok = True
        for r in range(6):
            s = A[r, r]
            for t in range(r):
                s -= A[r, t] * A[r, t]
            if not s > 1e-8 * A[r, r] or not s > 0.0:
                ok = False
                break
            A[r, r] = math.sqrt(s)
            for w in range(r + 1, 6):
                s2 = A[w, r]
                for t in range(r):
                    s2 -= A[w, t] * A[r, t]
                A[w, r] = s2 / A[r, r]
        if not ok:
            continue
        inv_r2 = 1.0 / r2
        for k in range(K):
            y = np.empty(6)
            for r in range(6):
                s = b[r, k]
                for t in range(r):
                    s -= A[r, t] * y[t]
                y[r] = s / A[r, r]
            cc = np.empty(6)
            for r in range(5, -1, -1):
                s = y[r]
                for t in range(r + 1, 6):
                    s -= A[t, r] * cc[t]
                cc[r] = s / A[r, r]
            d2[i, k, 0] = 2.0 * cc[3] * inv_r2
            d2[i, k, 1] = cc[4] * inv_r2
            d2[i, k, 2] = 2.0 * cc[5] * inv_r2
    return d2
