"""B-spline value and first derivatives at every pixel node, from the padded coefficients.

At node ``(i, j)`` the spline and its derivatives are separable sums over the coefficients around it:
``f = sum_a sum_b v[a] v[b] c[i+a, j+b]``, ``f_x = sum v[a] d[b] c``, ``f_y = sum d[a] v[b] c``, with ``v`` and
``d`` the centred B-spline and its derivative at the integer offsets -2..2 (zero taps skipped). One pass
over the coefficients, parallel over rows: on a 9 Mpx particle ROI this replaces four single-threaded
``scipy.ndimage.correlate1d`` passes and three copies (~1.4 s -> ~0.15 s on 2 cores).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from dic.kernels.bspline import PAD


@njit(parallel=True, cache=True, nogil=True)
def node_gradients(coef, v, d, lo, hi):
    """``(f, fx, fy)`` of shape ``(rows, cols)`` from coefficients padded by ``PAD``.

    ``v``, ``d``: length-5 weights at offsets -2..2; only taps ``lo <= k < hi`` are summed (1, 4 for the
    cubic spline, 0, 5 for the quintic).
    """
    rows = coef.shape[0] - 2 * PAD
    cols = coef.shape[1] - 2 * PAD
    f = np.empty((rows, cols))
    fx = np.empty((rows, cols))
    fy = np.empty((rows, cols))
    for i in prange(rows):
        # each node's sums in the order of a loop over (a, b) at that node, taken along the row (vectorised)
        rv = np.empty(cols)
        rd = np.empty(cols)
        sv = f[i]
        sx = fx[i]
        sy = fy[i]
        sv[:] = 0.0
        sx[:] = 0.0
        sy[:] = 0.0
        for a in range(lo, hi):
            rv[:] = 0.0
            rd[:] = 0.0
            row = coef[i + PAD - 2 + a]
            for b in range(lo, hi):
                vb = v[b]
                db = d[b]
                seg = row[PAD - 2 + b : PAD - 2 + b + cols]
                for j in range(cols):
                    c = seg[j]
                    rv[j] += vb * c
                    rd[j] += db * c
            va = v[a]
            da = d[a]
            for j in range(cols):
                sv[j] += va * rv[j]
                sx[j] += va * rd[j]
                sy[j] += da * rv[j]
    return f, fx, fy
