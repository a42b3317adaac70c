"""Per-subset texture measures for the uniqueness checks of :mod:`dic.uniqueness`.

Two kernels, pure functions of arrays and scalars, float64 sums, ROI-local (subset-centred) coordinates:

* :func:`subset_texture`: what the reference subset holds, from the reference alone: its valid pixels,
  the sum of squared deviations ``sum (f - mean f)^2``, the sum of squared gradients (Pan's SSSIG,
  ``sum |grad f|^2``), the expected residual of a correct match (the sum of a per-pixel variance map), and
  the first and second moments of the pixel positions, plain and weighted by the gradient energy;
* :func:`match_residual`: the residual a match leaves at its warp and the residual a correct match
  would leave there, over the pixels no clipping touches.

Positions are in units of the subset half-width ``h``: ``xi = (x - xc) / h``, ``eta = (y - yc) / h``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from dic.kernels.bspline import PAD, spline_value
from dic.kernels.icgn import warp_point

#: columns of :func:`subset_texture`'s output
T_VALID, T_SSF, T_SSSIG, T_RESID, T_W, T_WX, T_WY, T_WXX, T_WXY, T_WYY, T_CLIPPED = range(11)
T_X, T_Y, T_XX, T_XY, T_YY = range(11, 16)
#: points handled by one workspace allocation (parallel chunks)
CHUNK = 16
#: output rows of one block of :func:`highpass` (its row pass kept in cache for the column pass)
HP_ROWS = 32
#: columns of :func:`match_residual`'s output
R_USED, R_SSR, R_EXPECTED = range(3)


#: columns of :func:`grow_texture_sums`' raw accumulators, sums in px about the subset centre and grey values
#: about the centre pixel's: valid pixels, sum d, sum d^2, SSSIG, residual variance, w dx, w dy, w dx^2, w dx dy,
#: w dy^2 (w = |grad f|^2), clipped pixels, dx, dy, dx^2, dx dy, dy^2
N_ACC = 16


def subset_texture(ref_f, ref_gx, ref_gy, ref_valid, resid_var, clipped, centers, half, stride):
    """Texture sums of every reference subset.

    Parameters
    ----------
    ref_f, ref_gx, ref_gy : ndarray of shape (rows, cols), float64
        Reference image and its x and y derivatives at the pixel nodes (px units).
    ref_valid : ndarray of shape (rows, cols), uint8
        1 where a pixel may enter a subset.
    resid_var : ndarray of shape (rows, cols), float32
        Variance of the residual a correct match leaves at each pixel (noise and unresolvable texture).
    clipped : ndarray of shape (rows, cols) or (1, 1), uint8
        1 at clipped (saturated) pixels; (1, 1): none is.
    centers : ndarray of shape (N, 2), int64
        Subset centres ``(x, y)``.
    half : int
        Subset half-width ``h``.
    stride : int
        Visit every ``stride``-th pixel along x and y (offsets ``-h, -h + stride, ...``) and scale the sums
        to the whole subset (1: every pixel; 2 on large subsets costs a quarter, the measures being
        statistics of many pixels).

    Returns
    -------
    ndarray of shape (N, 16), float64
        Columns ``T_VALID`` (valid pixels), ``T_SSF`` (``sum (f - mean f)^2``), ``T_SSSIG`` (``sum |grad f|^2``),
        ``T_RESID`` (``sum resid_var``), the moments weighted by ``w = |grad f|^2``: ``T_W`` (``sum w``),
        ``T_WX``, ``T_WY`` (``sum w xi``, ``sum w eta``), ``T_WXX``, ``T_WXY``, ``T_WYY``; ``T_CLIPPED``
        (clipped valid pixels), and the plain moments of the valid pixels ``T_X``, ``T_Y``, ``T_XX``,
        ``T_XY``, ``T_YY`` (with which the noise's share of the weighted ones is taken out, unbiased).
    """
    acc = grow_texture_sums(ref_f, ref_gx, ref_gy, ref_valid, resid_var, clipped, centers,
                            np.zeros((centers.shape[0], N_ACC)), -1, half, stride)
    return texture_from_sums(acc, half, stride)


@njit(parallel=True, cache=True)
def grow_texture_sums(ref_f, ref_gx, ref_gy, ref_valid, resid_var, clipped, centers, acc, inner, half, stride):
    """Raw texture sums of the subsets of half-width ``half`` from those of half-width ``inner``: ``acc``
    (N, ``N_ACC``) holds the sums over the ``inner`` squares (zeros and ``inner = -1``: none), and the
    pixels of the ``half`` square outside the ``inner`` one are added (a copy is returned). On a
    ``stride`` lattice both half-widths must have the same parity (offsets ``-half, -half + stride, ...``).
    Growing a subset step by step so costs its final area once, not the sum of every step's area.
    Parameters as :func:`subset_texture`; :func:`texture_from_sums` turns the sums into its columns."""
    n = centers.shape[0]
    rows, cols = ref_valid.shape
    has_clipped = clipped.shape[0] == rows and clipped.shape[1] == cols
    out = acc.copy()
    for i in prange(n):
        cx = centers[i, 0]
        cy = centers[i, 1]
        # values are taken about the centre pixel's so that the sum of squares keeps its digits
        f0 = ref_f[min(max(cy, 0), rows - 1), min(max(cx, 0), cols - 1)]
        nv = 0.0
        sf = 0.0
        sff = 0.0
        sss = 0.0
        res = 0.0
        wx = 0.0
        wy = 0.0
        wxx = 0.0
        wxy = 0.0
        wyy = 0.0
        nc = 0.0
        px = 0.0
        py = 0.0
        pxx = 0.0
        pxy = 0.0
        pyy = 0.0
        for dy in range(-half, half + 1, stride):
            yy = cy + dy
            if yy < 0 or yy >= rows:
                continue
            ring_row = inner < 0 or dy < -inner or dy > inner
            dx = -half
            while dx <= half:
                if not ring_row and dx == -inner:
                    dx = inner + stride  # the inner square is already summed
                    continue
                xx = cx + dx
                if xx >= 0 and xx < cols and ref_valid[yy, xx] != 0:
                    d = ref_f[yy, xx] - f0
                    g2 = ref_gx[yy, xx] * ref_gx[yy, xx] + ref_gy[yy, xx] * ref_gy[yy, xx]
                    nv += 1.0
                    sf += d
                    sff += d * d
                    sss += g2
                    res += resid_var[yy, xx]
                    wx += g2 * dx
                    wy += g2 * dy
                    wxx += g2 * dx * dx
                    wxy += g2 * dx * dy
                    wyy += g2 * dy * dy
                    if has_clipped and clipped[yy, xx] != 0:
                        nc += 1.0
                    px += dx
                    py += dy
                    pxx += dx * dx
                    pxy += dx * dy
                    pyy += dy * dy
                dx += stride
        a = out[i]
        a[0] += nv
        a[1] += sf
        a[2] += sff
        a[3] += sss
        a[4] += res
        a[5] += wx
        a[6] += wy
        a[7] += wxx
        a[8] += wxy
        a[9] += wyy
        a[10] += nc
        a[11] += px
        a[12] += py
        a[13] += pxx
        a[14] += pxy
        a[15] += pyy
    return out


@njit(cache=True)
def texture_from_sums(acc, half, stride):
    """:func:`subset_texture`'s columns from :func:`grow_texture_sums`' raw sums over ``half`` squares:
    positions in units of ``half``, the sums of a ``stride`` lattice scaled to the whole subset."""
    n = acc.shape[0]
    out = np.zeros((n, 16))
    per_axis = (2 * half) // stride + 1
    scale = ((2 * half + 1) / per_axis) ** 2
    inv_h = 1.0 / half
    inv_h2 = inv_h * inv_h
    for i in range(n):
        nv = acc[i, 0]
        if nv == 0:
            continue
        sf = acc[i, 1]
        out[i, 0] = nv * scale
        out[i, 1] = max(acc[i, 2] - sf * sf / nv, 0.0) * scale
        out[i, 2] = acc[i, 3] * scale
        out[i, 3] = acc[i, 4] * scale
        out[i, 4] = acc[i, 3] * scale  # the weight is the gradient energy: its sum is the SSSIG
        out[i, 5] = acc[i, 5] * inv_h * scale
        out[i, 6] = acc[i, 6] * inv_h * scale
        out[i, 7] = acc[i, 7] * inv_h2 * scale
        out[i, 8] = acc[i, 8] * inv_h2 * scale
        out[i, 9] = acc[i, 9] * inv_h2 * scale
        out[i, 10] = acc[i, 10] * scale
        out[i, 11] = acc[i, 11] * inv_h * scale
        out[i, 12] = acc[i, 12] * inv_h * scale
        out[i, 13] = acc[i, 13] * inv_h2 * scale
        out[i, 14] = acc[i, 14] * inv_h2 * scale
        out[i, 15] = acc[i, 15] * inv_h2 * scale
    return out


@njit(parallel=True, cache=True)
def match_residual(ref_f, ref_valid, ref_resid, ref_clipped, def_coef, def_resid, def_clipped, centers, p, half,
                   order):
    """The residual of every match at its warp, over the pixels that no clipping touches.

    The ZNSSD residual of pixel ``k`` is ``(f_k - mean f) - (|f~| / |g~|) (g_k - mean g)`` with ``g_k`` the
    deformed image's B-spline at the warped pixel. Pixels where either image is clipped (saturated: at its
    extreme value) leave a residual no noise model explains: they are left out, of the means and norms
    too (the offset and contrast are refitted without them).

    Parameters
    ----------
    ref_f : ndarray of shape (rows, cols), float64
    ref_valid : ndarray of shape (rows, cols), uint8
    ref_resid, def_resid : ndarray, float32
        Residual-variance maps of the reference and the deformed image.
    ref_clipped, def_clipped : ndarray, uint8
        1 where a reference pixel is clipped / where interpolating the deformed image touches a clipped
        pixel; a (1, 1) array means none is.
    def_coef : ndarray of shape (drows + 2 PAD, dcols + 2 PAD), float64
        B-spline coefficients of the deformed image.
    centers : ndarray of shape (N, 2), int64
    p : ndarray of shape (N, 6 or 12), float64
        Warps in the IC-GN kernel's normalised units; rows with NaN are skipped.
    half, order : int

    Returns
    -------
    ndarray of shape (N, 3), float64
        ``R_USED`` (pixels in the sums), ``R_SSR`` (sum of squared residuals over them), ``R_EXPECTED``
        (``sum ref_resid + (|f~| / |g~|)^2 sum def_resid`` over them, the deformed map at the nearest pixel).
    """
    n = centers.shape[0]
    nparam = p.shape[1]
    rows, cols = ref_valid.shape
    drows = def_coef.shape[0] - 2 * PAD
    dcols = def_coef.shape[1] - 2 * PAD
    side = 2 * half + 1
    npix = side * side
    inv_h = 1.0 / half
    clip_f = ref_clipped.shape[0] == rows and ref_clipped.shape[1] == cols
    clip_g = def_clipped.shape[0] == drows and def_clipped.shape[1] == dcols
    out = np.zeros((n, 3))
    n_chunks = (n + CHUNK - 1) // CHUNK
    for chunk in prange(n_chunks):
        fv = np.empty(npix)
        gv = np.empty(npix)
        ev = np.empty(npix)
        gr = np.empty(npix)
        used = np.empty(npix, np.uint8)
        wx = np.empty(6)
        wy = np.empty(6)
        for i in range(chunk * CHUNK, min(n, (chunk + 1) * CHUNK)):
            if not np.isfinite(p[i, 0]):
                continue
            cx = centers[i, 0]
            cy = centers[i, 1]
            pi = p[i]
            m = 0
            inside = True
            for dy in range(-half, half + 1):
                yy = cy + dy
                if yy < 0 or yy >= rows:
                    continue
                for dx in range(-half, half + 1):
                    xx = cx + dx
                    if xx < 0 or xx >= cols or ref_valid[yy, xx] == 0:
                        continue
                    xw, yw = warp_point(pi, nparam, dx * inv_h, dy * inv_h)
                    x = cx + xw * half
                    y = cy + yw * half
                    if not (x >= 0.0 and x <= dcols - 1.0 and y >= 0.0 and y <= drows - 1.0):
                        inside = False
                        break
                    g = spline_value(def_coef, x, y, order, wx, wy)
                    r = int(y + 0.5)
                    c = int(x + 0.5)
                    fv[m] = ref_f[yy, xx]
                    gv[m] = g
                    ev[m] = ref_resid[yy, xx]
                    gr[m] = def_resid[r, c]
                    u = 1
                    if clip_f and ref_clipped[yy, xx] != 0:
                        u = 0
                    if clip_g and def_clipped[r, c] != 0:
                        u = 0
                    used[m] = u
                    m += 1
                if not inside:
                    break
            if not inside or m == 0:
                continue
            # offset and contrast refitted over the pixels kept (clipped ones would bias both)
            nu = 0
            fm = 0.0
            gm = 0.0
            for k in range(m):
                if used[k] != 0:
                    fm += fv[k]
                    gm += gv[k]
                    nu += 1
            if nu < 3:
                continue
            fm /= nu
            gm /= nu
            ssf = 0.0
            ssg = 0.0
            for k in range(m):
                if used[k] != 0:
                    ssf += (fv[k] - fm) * (fv[k] - fm)
                    ssg += (gv[k] - gm) * (gv[k] - gm)
            if not (ssg > 0.0):
                continue
            ratio = math.sqrt(ssf / ssg)
            ssr = 0.0
            exp = 0.0
            for k in range(m):
                if used[k] == 0:
                    continue
                res = (fv[k] - fm) - ratio * (gv[k] - gm)
                ssr += res * res
                exp += ev[k] + ratio * ratio * gr[k]
            out[i, 0] = nu
            out[i, 1] = ssr
            out[i, 2] = exp
    return out


@njit(cache=True)
def _mirror(i, n):
    """Index ``i`` reflected into ``0 ... n - 1`` about the half-sample borders (one reflection)."""
    if i < 0:
        return -i - 1
    if i >= n:
        return 2 * n - i - 1
    return i


def highpass(data, taps, square=False, zero=None):
    """Separable high-pass of ``data``: ``taps`` (odd length) along x, then along y, mirrored at the borders
    (half-sample symmetric, as ``scipy.ndimage``'s ``"reflect"``); float64 sums, float32 output (it feeds
    variance maps, for which 7 digits are plenty and half the memory traffic is worth having).

    ``square``: the output's square (in float32, as ``out * out`` would be); ``zero``: a uint8 map of pixels
    whose output is 0 (or None). Each output is the same sum, taken in the same order, as a plain loop over
    the taps."""
    zero = np.zeros((1, 1), np.uint8) if zero is None else zero
    return _highpass(data, taps, square, zero)


@njit(parallel=True, cache=True)
def _highpass(data, taps, square, zero):
    """:func:`highpass`: the loops are ordered so that the innermost one runs along a row (vectorised), and
    only the border columns mirror."""
    rows, cols = data.shape
    r = taps.shape[0] // 2
    n = taps.shape[0]
    out = np.empty((rows, cols), np.float32)
    has_zero = zero.shape[0] == rows and zero.shape[1] == cols and rows * cols > 1
    lo = r if cols > 2 * r else cols  # columns lo ... hi - 1 need no mirroring
    hi = cols - r if cols > 2 * r else cols
    m = hi - lo
    nb = (rows + HP_ROWS - 1) // HP_ROWS
    for blk in prange(nb):  # a block of output rows from the row pass of its rows and r more on each side
        i0 = blk * HP_ROWS
        i1 = min(rows, i0 + HP_ROWS)
        tmp = np.empty((i1 - i0 + 2 * r, cols))
        for t_i in range(i1 - i0 + 2 * r):
            src = data[_mirror(i0 - r + t_i, rows)]
            dst = tmp[t_i, lo:hi]
            if n == 7:  # the noise filter's taps: one pass, the sum in the same order as the loop below
                t0, t1, t2, t3, t4, t5, t6 = taps[0], taps[1], taps[2], taps[3], taps[4], taps[5], taps[6]
                s0, s1, s2, s3 = src[0:m], src[1 : 1 + m], src[2 : 2 + m], src[3 : 3 + m]
                s4, s5, s6 = src[4 : 4 + m], src[5 : 5 + m], src[6 : 6 + m]
                for j in range(m):
                    dst[j] = (((((0.0 + t0 * s0[j]) + t1 * s1[j]) + t2 * s2[j]) + t3 * s3[j]) + t4 * s4[j]
                              + t5 * s5[j]) + t6 * s6[j]
            else:
                dst[:] = 0.0
                for k in range(n):
                    t = taps[k]
                    seg = src[k : k + m]  # zero-based loops over slices: no index wrap-around, so they vectorise
                    for j in range(m):
                        dst[j] += t * seg[j]
            for j in range(cols):
                if j >= lo and j < hi:
                    continue
                acc = 0.0
                for k in range(-r, r + 1):
                    acc += taps[k + r] * src[_mirror(j + k, cols)]
                tmp[t_i, j] = acc
        acc = np.empty(cols)
        for i in range(i0, i1):
            if n == 7:
                b = i - i0  # rows b .. b + 6 of tmp: the row passes of rows _mirror(i - 3 .. i + 3)
                q0, q1, q2, q3 = tmp[b], tmp[b + 1], tmp[b + 2], tmp[b + 3]
                q4, q5, q6 = tmp[b + 4], tmp[b + 5], tmp[b + 6]
                t0, t1, t2, t3, t4, t5, t6 = taps[0], taps[1], taps[2], taps[3], taps[4], taps[5], taps[6]
                for j in range(cols):
                    acc[j] = (((((0.0 + t0 * q0[j]) + t1 * q1[j]) + t2 * q2[j]) + t3 * q3[j]) + t4 * q4[j]
                              + t5 * q5[j]) + t6 * q6[j]
            else:
                acc[:] = 0.0
                for k in range(-r, r + 1):
                    t = taps[k + r]
                    src = tmp[i + k - i0 + r]  # the row pass of row _mirror(i + k)
                    for j in range(cols):
                        acc[j] += t * src[j]
            o = out[i]
            for j in range(cols):
                o[j] = acc[j]
            if square:
                for j in range(cols):
                    o[j] = o[j] * o[j]
            if has_zero:
                z = zero[i]
                for j in range(cols):
                    if z[j] != 0:
                        o[j] = 0.0
    return out


@njit(parallel=True, cache=True)
def support_sample(values, finite, all_finite, exclude, step, radius):
    """``values`` at the pixels ``(a step, b step)`` whose ``(2 radius + 1)``-pixel square lies inside the
    image and holds only pixels that are finite (``finite`` nonzero, unless ``all_finite``) and not excluded
    (``exclude`` nonzero): ``(sample, ok)``, both of shape ``(ceil(rows / step), ceil(cols / step))``, ``ok``
    1 where the value was taken (else the sample is 0). The square test runs along rows: a strided binary
    erosion, from the runs of usable pixels."""
    rows, cols = values.shape
    side = 2 * radius + 1
    nr = (rows + step - 1) // step
    nc = (cols + step - 1) // step
    sample = np.zeros((nr, nc), values.dtype)
    ok = np.zeros((nr, nc), np.uint8)
    for a in prange(nr):
        i = a * step
        if i < radius or i >= rows - radius:
            continue
        bad = np.zeros(cols, np.uint8)  # some pixel of the column in rows i - radius ... i + radius is unusable
        for ii in range(i - radius, i + radius + 1):  # along rows: vectorised
            e = exclude[ii]
            if all_finite:
                for j in range(cols):
                    bad[j] |= e[j]
            else:
                f = finite[ii]
                for j in range(cols):
                    bad[j] |= e[j] | (f[j] == 0)
        run = np.empty(cols, np.int32)  # usable columns ending at j
        k = 0
        for j in range(cols):
            k = k + 1 if bad[j] == 0 else 0
            run[j] = k
        for b in range(nc):
            j = b * step
            if j < radius or j >= cols - radius or run[j + radius] < side:
                continue
            sample[a, b] = values[i, j]
            ok[a, b] = 1
    return sample, ok


@njit(parallel=True, cache=True)
def value_stats(data, finite, all_finite):
    """``(lo, hi, n, std, extremes, n_extremes)`` of the pixels of ``data`` that are finite (``finite``
    nonzero, unless ``all_finite``): smallest and largest value, their count, standard deviation (mean and
    squared deviations summed row by row in float64), and the uint8 map of the finite pixels at ``lo`` or
    ``hi`` with its count (zeros and 0 when no pixel is finite)."""
    rows, cols = data.shape
    row_lo = np.full(rows, np.inf)
    row_hi = np.full(rows, -np.inf)
    row_n = np.zeros(rows, np.int64)
    row_s = np.zeros(rows)
    for i in prange(rows):
        lo_i, hi_i, n_i, s_i = np.inf, -np.inf, 0, 0.0
        for j in range(cols):
            if all_finite or finite[i, j] != 0:
                x = data[i, j]
                lo_i = min(lo_i, x)
                hi_i = max(hi_i, x)
                n_i += 1
                s_i += x
        row_lo[i], row_hi[i], row_n[i], row_s[i] = lo_i, hi_i, n_i, s_i
    n = 0
    total = 0.0
    lo, hi = np.inf, -np.inf
    for i in range(rows):
        n += row_n[i]
        total += row_s[i]
        lo = min(lo, row_lo[i])
        hi = max(hi, row_hi[i])
    ext = np.zeros((rows, cols), np.uint8)
    if n == 0:
        return 0.0, 0.0, 0, 0.0, ext, 0
    mean = total / n
    row_n_ext = np.zeros(rows, np.int64)
    for i in prange(rows):
        s_i = 0.0
        c = 0
        for j in range(cols):
            if all_finite or finite[i, j] != 0:
                x = data[i, j]
                d = x - mean
                s_i += d * d
                if x == lo or x == hi:
                    ext[i, j] = 1
                    c += 1
        row_s[i] = s_i
        row_n_ext[i] = c
    var = 0.0
    n_ext = 0
    for i in range(rows):
        var += row_s[i]
        n_ext += row_n_ext[i]
    return lo, hi, n, math.sqrt(var / n), ext, n_ext


@njit(parallel=True, cache=True)
def square_filter(mask, radius, grow):
    """Binary dilation (``grow``) or erosion of a uint8 ``mask`` by the ``(2 radius + 1)``-pixel square
    (separable; pixels beyond the border count as 0): counts of nonzero pixels in each row's window (from
    running counts), then in each column's window of those."""
    rows, cols = mask.shape
    side = 2 * radius + 1
    across = np.empty((rows, cols), np.uint8)
    for i in prange(rows):
        run = np.zeros(cols + 1, np.int32)
        for j in range(cols):
            run[j + 1] = run[j] + (mask[i, j] != 0)
        for j in range(cols):
            c = run[min(j + radius + 1, cols)] - run[max(j - radius, 0)]
            across[i, j] = (c > 0) if grow else (c == side)
    out = np.empty((rows, cols), np.uint8)
    for i in prange(rows):
        count = np.zeros(cols, np.int32)
        for ii in range(max(i - radius, 0), min(i + radius + 1, rows)):
            row = across[ii]
            for j in range(cols):
                count[j] += row[j]
        o = out[i]
        for j in range(cols):
            o[j] = (count[j] > 0) if grow else (count[j] == side)
    return out


@njit(cache=True)
def dilate_sparse(mask, radius):
    """:func:`square_filter`'s dilation of a uint8 ``mask`` (the same bits) by marking the square about each
    nonzero pixel: time in proportion to the pixels (one read each) plus their squares, for a mask with few
    nonzero pixels (an image's clipped pixels: the two-pass filter cost 30 ms a 2400-dpi window and frame
    for ~1 % of its pixels). Rows are scanned eight bytes at a time."""
    rows, cols = mask.shape
    out = np.zeros((rows, cols), np.uint8)
    words = cols // 8
    for i in range(rows):
        row = mask[i]
        packed = row[: 8 * words].view(np.uint64)
        j = 0
        while j < cols:
            w = j // 8
            if j % 8 == 0 and w < words and packed[w] == 0:
                j += 8
                continue
            if row[j] == 0:
                j += 1
                continue
            e = j + 1  # a run of nonzero pixels j .. e - 1: one square-wide band marked for all of it
            while e < cols and row[e] != 0:
                e += 1
            j0, j1 = max(j - radius, 0), min(e + radius, cols)
            for ii in range(max(i - radius, 0), min(i + radius + 1, rows)):
                out[ii, j0:j1] = 1
            j = e
    return out


@njit(cache=True)
def summed_area(a, reach):
    """Zero-padded summed-area table of ``a`` (any real dtype) away from the pixels where ``reach`` (uint8, of
    ``a``'s shape, or (1, 1): none) is nonzero: ``S[i, j] = sum(a[:i, :j])`` over those pixels, float64
    (running sums along each row, then down each column, in blocks of columns so that the second pass reads
    along rows); read in place, whatever ``a``'s dtype (no float64 copy of the image). The table is allocated
    here, by numba (numpy's own large allocations may stall on huge-page compaction: see
    :func:`pipeline.tasks.small_pages`)."""
    s = np.empty((a.shape[0] + 1, a.shape[1] + 1))
    _summed_into(a, reach, s)
    return s


@njit(cache=True)
def count_table(mask):
    """Zero-padded summed-area table of a 0/1 uint8 ``mask``: the count of its ones, int32."""
    s = np.empty((mask.shape[0] + 1, mask.shape[1] + 1), np.int32)
    _summed_into(mask, np.zeros((1, 1), np.uint8), s)
    return s


@njit(parallel=True, cache=True)
def _summed_into(a, reach, s):
    """:func:`summed_area` into ``s`` (float64, or int32 for counts), of shape ``a.shape + 1``."""
    rows, cols = a.shape
    has_reach = reach.shape[0] == rows and reach.shape[1] == cols
    s[0, :] = 0
    for i in prange(rows):
        acc = s[0, 0]  # 0 in the table's type
        s[i + 1, 0] = 0
        for j in range(cols):
            if not has_reach or reach[i, j] == 0:
                acc += a[i, j]
            s[i + 1, j + 1] = acc
    _sum_down(s)


@njit(parallel=True, cache=True)
def _sum_down(s):
    """Running sums down each column of ``s`` in place (blocks of 64 columns per task)."""
    rows, cols = s.shape
    block = 64
    for b in prange((cols + block - 1) // block):
        j0 = b * block
        j1 = min(cols, j0 + block)
        for i in range(1, rows):
            for j in range(j0, j1):
                s[i, j] += s[i - 1, j]


@njit(parallel=True, cache=True)
def box_sums(a, reach, r0, r1, c0, c1):
    """Sum of ``a`` over each box ``[r0, r1) x [c0, c1)`` away from the pixels where ``reach`` is nonzero,
    and whether the box holds such a pixel (``reach`` of shape (1, 1): none is): what
    :func:`summed_area` tables give, summed directly, for calls whose boxes cover less than the image.

    Without a reach, each row is summed into four float64 accumulators (independent additions, 1.6x
    faster on a 2400-dpi window's grid of boxes). For float32 ``a`` the order seldom matters: a float64 sum
    of float32 values is exact until they span more than 2^29 in magnitude."""
    n = r0.shape[0]
    total = np.zeros(n)
    near = np.zeros(n, np.uint8)
    has_reach = reach.shape[0] == a.shape[0] and reach.shape[1] == a.shape[1]
    for k in prange(n):
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        s3 = 0.0
        hit = 0
        j0 = c0[k]
        j1 = c1[k]
        for i in range(r0[k], r1[k]):
            row = a[i]
            if has_reach:
                rr = reach[i]
                for j in range(j0, j1):
                    if rr[j] != 0:
                        hit = 1
                    else:
                        s0 += row[j]
            else:
                j = j0
                while j + 4 <= j1:
                    s0 += row[j]
                    s1 += row[j + 1]
                    s2 += row[j + 2]
                    s3 += row[j + 3]
                    j += 4
                while j < j1:
                    s0 += row[j]
                    j += 1
        total[k] = (s0 + s1) + (s2 + s3)
        near[k] = hit
    return total, near


@njit(cache=True)
def kth_smallest(bits, ks):
    """The ``ks[m]``-th smallest (0-based) of the non-negative float32 values whose bit patterns are
    ``bits`` (uint32: their order is the values' order), exactly: a two-pass radix select, each pass a
    histogram of 16 bits."""
    n = bits.shape[0]
    out = np.empty(ks.shape[0], np.uint32)
    hist = np.zeros(65536, np.int64)
    for i in range(n):
        hist[bits[i] >> 16] += 1
    for m in range(ks.shape[0]):
        k = ks[m]
        top = 0
        below = 0
        while below + hist[top] <= k:
            below += hist[top]
            top += 1
        low = np.zeros(65536, np.int64)
        for i in range(n):
            if bits[i] >> 16 == top:
                low[bits[i] & 0xFFFF] += 1
        k -= below
        j = 0
        while low[j] <= k:
            k -= low[j]
            j += 1
        out[m] = (np.uint32(top) << 16) | np.uint32(j)
    return out


@njit(cache=True)
def without_clipped(ref_valid, def_clipped, centers, p, half):
    """A copy of ``ref_valid`` without the pixels of the given subsets whose warped position (nearest pixel)
    falls where interpolating the deformed image touches a clipped pixel (``def_clipped``), so that a
    refinement can ignore saturation (warps ``p`` in the IC-GN kernel's normalised units)."""
    out = ref_valid.copy()
    rows, cols = ref_valid.shape
    drows, dcols = def_clipped.shape
    nparam = p.shape[1]
    inv_h = 1.0 / half
    for i in range(centers.shape[0]):
        if not np.isfinite(p[i, 0]):
            continue
        cx = centers[i, 0]
        cy = centers[i, 1]
        pi = p[i]
        for dy in range(-half, half + 1):
            yy = cy + dy
            if yy < 0 or yy >= rows:
                continue
            for dx in range(-half, half + 1):
                xx = cx + dx
                if xx < 0 or xx >= cols or ref_valid[yy, xx] == 0:
                    continue
                xw, yw = warp_point(pi, nparam, dx * inv_h, dy * inv_h)
                x = cx + xw * half
                y = cy + yw * half
                if x >= -0.5 and x < dcols - 0.5 and y >= -0.5 and y < drows - 0.5:
                    if def_clipped[int(y + 0.5), int(x + 0.5)] != 0:
                        out[yy, xx] = 0
    return out
