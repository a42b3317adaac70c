"""Analytic speckle evaluation: a sum of Gaussian blobs at arbitrary material coordinates.

The blobs are binned on a square grid of cell side >= their cut-off radius, so a query looks at the
3 x 3 neighbouring cells only. `blob_sums` is the sum at a few points, written once and used by
`gaussian_blobs` (many points, one at a time) and by the renderer of the compaction experiment
(`synthetic.compaction.render`, a pixel's samples together), so both give the same value to the last bit.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

#: ``d^2 < _WIDE * lim * 2 sigma^2`` holds for every blob with ``d^2 / (2 sigma^2) < lim`` (rounding
#: included): a test without a division before the exact one
_WIDE = 1.0 + 1e-9


@njit(cache=True, inline="always")
def _shared_cell(px, py, n, acc, ix, iy, cx, cy, sigma, amp, cell_start, cell_count, ncx, ncy, lim):
    """`blob_sums` of points that all lie in cell ``(ix, iy)``."""
    mx = 0.0
    my = 0.0
    for s in range(n):
        acc[s] = 0.0
        mx += px[s]
        my += py[s]
    mx /= n
    my /= n
    spread = 0.0  # the points lie within this of (mx, my)
    for s in range(n):
        spread = max(spread, math.sqrt((px[s] - mx) ** 2 + (py[s] - my) ** 2))
    spread = spread * _WIDE + 1e-9
    cutoff = math.sqrt(2.0 * lim) * _WIDE
    for jy in range(iy - 1, iy + 2):
        if jy < 0 or jy >= ncy:
            continue
        for jx in range(ix - 1, ix + 2):
            if jx < 0 or jx >= ncx:
                continue
            c = jy * ncx + jx
            b = cell_start[c]
            for k in range(b, b + cell_count[c]):
                bx, by = cx[k], cy[k]
                far = cutoff * sigma[k] + spread
                if (mx - bx) ** 2 + (my - by) ** 2 >= far * far:  # out of reach of every point
                    continue
                two_s2, a = 2.0 * sigma[k] * sigma[k], amp[k]
                reach = _WIDE * lim * two_s2
                for s in range(n):
                    dx = px[s] - bx
                    dy = py[s] - by
                    d2 = dx * dx + dy * dy
                    if d2 < reach:
                        q = d2 / two_s2
                        if q < lim:
                            acc[s] += a * math.exp(-q)


@njit(cache=True, inline="always")
def blob_sums(px, py, n, acc, cx, cy, sigma, amp, cell_start, cell_count, cell, x0, y0, ncx, ncy, lim):
    """``acc[s] = sum_k amp_k exp(-|P_s - c_k|^2 / (2 sigma_k^2))`` at the ``n`` points ``P_s = (px[s], py[s])``,
    over the 3 x 3 cells around each point's, terms with ``|P - c_k|^2 / (2 sigma_k^2) >= lim`` dropped (see
    `gaussian_blobs` for the binning). Each point's terms are added in the same order whatever ``n``, so the
    sums do not depend on how the points are grouped; points that share a cell (the samples of one pixel, as
    the renderers query them) are done together, each blob loaded once for all of them."""
    ix = int(math.floor((px[0] - x0) / cell))
    iy = int(math.floor((py[0] - y0) / cell))
    same = True
    for s in range(1, n):
        if int(math.floor((px[s] - x0) / cell)) != ix or int(math.floor((py[s] - y0) / cell)) != iy:
            same = False
    if same:
        _shared_cell(px, py, n, acc, ix, iy, cx, cy, sigma, amp, cell_start, cell_count, ncx, ncy, lim)
        return
    for s in range(n):
        _shared_cell(px[s : s + 1], py[s : s + 1], 1, acc[s : s + 1], int(math.floor((px[s] - x0) / cell)),
                     int(math.floor((py[s] - y0) / cell)), cx, cy, sigma, amp, cell_start, cell_count, ncx, ncy, lim)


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
        _shared_cell(X[i : i + 1], Y[i : i + 1], 1, out[i : i + 1], int(math.floor((X[i] - x0) / cell)),
                     int(math.floor((Y[i] - y0) / cell)), cx, cy, sigma, amp, cell_start, cell_count, ncx, ncy, lim)
    return out
