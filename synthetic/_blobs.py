"""Analytic speckle evaluation: a sum of Gaussian blobs at arbitrary material coordinates.

The blobs are binned on a square grid of cell side >= their cut-off radius, so a query looks at the
3 x 3 neighbouring cells only.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange


@njit(parallel=True, cache=True)
def gaussian_blobs(X, Y, cx, cy, sigma, amp, cell_start, cell_count, cell, x0, y0, ncx, ncy, cutoff):
    """Intensity ``sum_k amp_k exp(-|P - c_k|^2 / (2 sigma_k^2))`` at points ``P = (X[i], Y[i])``.

    Blobs are sorted by cell; cell ``(cy_i, cx_i)`` holds blobs
    ``cell_start[c] : cell_start[c] + cell_count[c]``
    with ``c = cy_i * ncx + cx_i`` and cell origin ``(x0, y0)``. Contributions beyond ``cutoff`` sigmas are
    dropped (exp(-cutoff^2 / 2) relative). Returns float64 of X's length.
    """
    n = X.shape[0]
    out = np.zeros(n, dtype=np.float64)
    lim = 0.5 * cutoff * cutoff
    for i in prange(n):
        px = X[i]
        py = Y[i]
        ix = int(math.floor((px - x0) / cell))
        iy = int(math.floor((py - y0) / cell))
        acc = 0.0
        for jy in range(iy - 1, iy + 2):
            if jy < 0 or jy >= ncy:
                continue
            for jx in range(ix - 1, ix + 2):
                if jx < 0 or jx >= ncx:
                    continue
                c = jy * ncx + jx
                s = cell_start[c]
                for k in range(s, s + cell_count[c]):
                    dx = px - cx[k]
                    dy = py - cy[k]
                    q = (dx * dx + dy * dy) / (2.0 * sigma[k] * sigma[k])
                    if q < lim:
                        acc += amp[k] * math.exp(-q)
        out[i] = acc
    return out
