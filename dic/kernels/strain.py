"""Pointwise least-squares displacement gradients over a strain window (numba).

For every point ``i`` the displacements of the valid points ``j`` of the same region within ``radius`` are
fitted with a plane ``u_j = a + b (x_j - x_i) + c (y_j - y_i)`` (and likewise ``v``); ``(b, c)`` is the
gradient. Neighbours are found on a grid of cells of side ``radius``.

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
