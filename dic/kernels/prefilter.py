"""B-spline prefilter (interpolation coefficients), parallel: scipy's ``spline_filter`` in numba.

The coefficients of the interpolating B-spline of order 3 or 5 are the image passed, along each axis, through
the recursive filter of M. Unser (a causal and an anticausal first-order pass per pole, whole-sample mirror
boundaries), exactly as ``scipy.ndimage.spline_filter(..., mode="mirror")`` computes them (scipy's
``ni_splines.c``: the gain ``prod (1 - z)(1 - 1/z)``, then per pole the mirror causal initial value summed over
the line, the causal pass, the mirror anticausal initial value, the anticausal pass). scipy's filter runs on one
thread; here rows are filtered in parallel blocks of :data:`ROW_BLOCK` rows (independent recursions side by
side), then columns in parallel blocks of :data:`BLOCK` columns (each block goes down the rows once per pass,
so the memory is read in cache-sized strips). The image is mirror-padded
(about the edge pixels' centres, ``numpy.pad(mode="reflect")``) by ``pad`` pixels in the same pass.

The causal initial value stops where the pole's powers fall below ``1e-20`` (z^n c for the longer lines):
the terms dropped are below the float64 resolution of the sum. The results agree with scipy's to ~1e-13
(relative), not bitwise (the two axes are filtered in the other order).

References
----------
M. Unser, "Splines: a perfect fit for signal and image processing", IEEE Signal Process. Mag. 16 (1999) 22,
doi:10.1109/79.799930.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

#: columns filtered together by one thread in the column pass
BLOCK = 64
#: rows filtered together by one thread in the row pass
ROW_BLOCK = 8
#: powers of the pole below this end the causal initial sum
_HORIZON = 1e-20


@njit(inline="always", cache=True)
def _reflect(i, n):
    """Whole-sample mirror index of ``i`` into ``0 .. n - 1`` (numpy's ``reflect``)."""
    if n == 1:
        return 0
    period = 2 * n - 2
    i = abs(i) % period
    return i if i < n else period - i


@njit(cache=True)
def _filter_rows(c, i0, i1, z):
    """One pole of the filter along the rows ``i0 .. i1 - 1`` of ``c`` (in place, gain already applied).

    The rows are filtered together, each with the arithmetic of a lone line (the same bits): a recursion's
    steps depend on each other, and several rows at once keep the processor busy between them."""
    n = c.shape[1]
    if n < 2:
        return
    m = i1 - i0
    zn1 = z ** (n - 1)
    acc = np.empty(m)
    for r in range(m):
        acc[r] = c[i0 + r, 0] + zn1 * c[i0 + r, n - 1]
    zi = z
    for i in range(1, n - 1):
        if abs(zi) < _HORIZON:
            break
        for r in range(m):
            acc[r] += zi * (c[i0 + r, i] + zn1 * c[i0 + r, n - 1 - i])
        zi *= z
    for r in range(m):
        c[i0 + r, 0] = acc[r] / (1.0 - zn1 * zn1)
    for i in range(1, n):
        for r in range(m):
            c[i0 + r, i] += z * c[i0 + r, i - 1]
    for r in range(m):
        c[i0 + r, n - 1] = (z * c[i0 + r, n - 2] + c[i0 + r, n - 1]) * z / (z * z - 1.0)
    for i in range(n - 2, -1, -1):
        for r in range(m):
            c[i0 + r, i] = z * (c[i0 + r, i + 1] - c[i0 + r, i])


@njit(cache=True)
def _filter_block(c, j0, j1, z, gain, acc):
    """One pole of the filter down the columns ``j0 .. j1 - 1`` of ``c`` (in place), the values multiplied by
    ``gain`` as they are first read (the same bits as multiplying them first: 1.0 for a later pole)."""
    n = c.shape[0]
    if n < 2:
        return
    zn1 = z ** (n - 1)
    for j in range(j0, j1):
        acc[j - j0] = c[0, j] * gain + zn1 * (c[n - 1, j] * gain)
    zi = z
    for i in range(1, n - 1):
        if abs(zi) < _HORIZON:
            break
        for j in range(j0, j1):
            acc[j - j0] += zi * (c[i, j] * gain + zn1 * (c[n - 1 - i, j] * gain))
        zi *= z
    norm = 1.0 / (1.0 - zn1 * zn1)
    for j in range(j0, j1):
        c[0, j] = acc[j - j0] * norm
    for i in range(1, n):
        for j in range(j0, j1):
            c[i, j] = c[i, j] * gain + z * c[i - 1, j]
    f = z / (z * z - 1.0)
    for j in range(j0, j1):
        c[n - 1, j] = (z * c[n - 2, j] + c[n - 1, j]) * f
    for i in range(n - 2, -1, -1):
        for j in range(j0, j1):
            c[i, j] = z * (c[i + 1, j] - c[i, j])


def _spline_coefficients(image, poles, pad):
    """Coefficients of ``image`` (any real dtype) for the B-spline with ``poles``, mirror-padded by ``pad``.

    Returns
    -------
    ndarray of shape (rows + 2 pad, cols + 2 pad), float64, C-contiguous
    """
    rows, cols = image.shape
    R, C = rows + 2 * pad, cols + 2 * pad
    gain = 1.0
    for z in poles:
        gain *= (1.0 - z) * (1.0 - 1.0 / z)
    c = np.empty((R, C))
    # rows: copy with the mirror padding, gain, filter (blocks of ROW_BLOCK rows, each by one thread)
    nrb = (R + ROW_BLOCK - 1) // ROW_BLOCK
    for b in prange(nrb):
        i0 = b * ROW_BLOCK
        i1 = min(R, i0 + ROW_BLOCK)
        for i in range(i0, i1):
            si = _reflect(i - pad, rows)
            row = c[i]
            for j in range(cols):
                row[pad + j] = np.float64(image[si, j]) * gain
            for j in range(pad):
                row[j] = np.float64(image[si, _reflect(j - pad, cols)]) * gain
                row[pad + cols + j] = np.float64(image[si, _reflect(cols + j, cols)]) * gain
        if C > 1:
            for z in poles:
                _filter_rows(c, i0, i1, z)
    # columns: blocks of BLOCK columns, each by one thread; the gain taken as the first pole reads them
    nb = (C + BLOCK - 1) // BLOCK
    for b in prange(nb):
        j0 = b * BLOCK
        j1 = min(C, j0 + BLOCK)
        acc = np.empty(BLOCK)
        if R > 1:
            g = gain
            for z in poles:
                _filter_block(c, j0, j1, z, g, acc)
                g = 1.0
    return c


#: the filter on the numba thread pool, and on the calling thread (small images: starting the pool costs
#: more than the filter)
spline_coefficients = njit(parallel=True, cache=True, nogil=True)(_spline_coefficients)
spline_coefficients_serial = njit(cache=True, nogil=True)(_spline_coefficients)
