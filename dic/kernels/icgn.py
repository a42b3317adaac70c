"""Inverse-compositional Gauss-Newton (IC-GN) subset refinement with the ZNSSD criterion.

For every point the Hessian of the reference subset is computed once (once per reference in a sequence:
:func:`icgn_setup` keeps each point's reference side, :func:`icgn_prepared` iterates from it, the same bits as
:func:`icgn`); each iteration interpolates the deformed image at the warped subset, solves
``dp = -H^-1 sum J^T [(f - fm) - (df / dg)(g - gm)]`` and composes ``W(p) <- W(p) o W(dp)^-1``.
First-order warps compose as 3 x 3 matrices; second-order warps as the 6 x 6 matrices of Gao et al.

Work is in subset-local, normalised coordinates ``xi = (x - xc) / h``, ``eta = (y - yc) / h`` with ``h`` the
subset half-width, so that every Hessian entry has the same scale and its condition number means
something. In these units the parameter vector is

* affine (6):     ``[u, ux, uy, v, vx, vy]`` with ``u`` in units of ``h``;
* quadratic (12): ``[u, ux, uy, uxx, uxy, uyy, v, vx, vy, vxx, vxy, vyy]``, second derivatives times ``h``.

The orchestration (:mod:`dic.correlate`) converts from and to pixels. The kernel's arguments are packed:
:class:`Images` (the arrays), the per-point ``centers`` and starts, and :class:`IcgnOptions` (the scalars),
the same for the CPU kernel :func:`icgn` and its CUDA twin :mod:`dic.kernels.cuda_icgn`. Everything one
point does — the passes over its subset, the Gauss-Newton iterations, the status — is
:func:`refine_point`, a ``@scalar`` function compiled for both targets from this one source
(:mod:`dic.kernels.targets`), like the small maths it calls; the two kernels only spread the points over
threads and give them workspaces.

One pass per iteration: the ZNSSD residual needs the mean of the deformed subset before its sums, so each
iteration accumulates ``sum g``, ``sum g^2``, ``sum f g`` and ``sum J g`` of the deformed values ``g``
shifted by the reference mean (to keep the variance free of cancellation) and forms the right-hand side
``sum J [(f - fm) - (df/dg)(g - gm)] = sum J f_c - (df/dg) (sum J g - gm sum J)`` from ``sum J`` and
``sum J f_c``, computed once per point with the Hessian. Float64 throughout. Nothing is gathered: the
subset's pixels are read in place, so a point's workspace does not grow with its subset (a whole
particle of a 2400-dpi frame, millions of pixels, is one subset to :mod:`dic.register`).

References
----------
B. Pan, K. Li, W. Tong, "Fast, robust and accurate digital image correlation calculation without redundant
computations", Exp. Mech. 53 (2013) 1277, doi:10.1007/s11340-013-9717-6.
Y. Gao, T. Cheng, Y. Su, X. Xu, Y. Zhang, Q. Zhang, "High-efficiency and high-accuracy digital image
correlation for three-dimensional measurement", Opt. Lasers Eng. 65 (2015) 73,
doi:10.1016/j.optlaseng.2014.05.013.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange, uint64

from dic.kernels import status as S
from dic.kernels.bspline import PAD, interpolate_cubic, spline_value
from dic.kernels.targets import scalar

__all__ = ["Images", "IcgnOptions", "icgn", "icgn_setup", "icgn_prepared", "refine_point", "setup_width", "CHUNK",
           "VEC_ROWS"]

#: points handled by one workspace allocation (parallel chunks)
CHUNK = 16
#: relative floor of the deformed subset's variance: below it (a flat subset, to float64 rounding of the
#: one-pass sums) the point has diverged
VARIANCE_FLOOR = 1e-14
#: rows of the per-point vector workspace ``vec`` (each of length nparam): the steepest-descent row ``J``,
#: ``sum J``, ``sum J (f - fm)``, ``sum J (g - fm)``, the right-hand side ``b``, the warp ``p``, its increment
#: ``dp`` and the start ``p0`` the divergence test compares with
V_J, V_JSUM, V_JF, V_JG, V_B, V_P, V_DP, V_P0 = range(8)
VEC_ROWS = 8


class Images(NamedTuple):
    """The image arrays one IC-GN launch reads (CPU arrays, or the same on the GPU: :mod:`dic.gpu`).

    Reference and deformed images share pixel coordinates (the deformed may be a window of another size).
    """

    ref_f: np.ndarray  #: (rows, cols) float64: reference value at the pixel nodes (its B-spline)
    ref_gx: np.ndarray  #: (rows, cols) float64: its x derivative
    ref_gy: np.ndarray  #: (rows, cols) float64: its y derivative
    ref_valid: np.ndarray  #: (rows, cols) uint8: 1 where a reference pixel may enter a subset
    def_coef: np.ndarray  #: (drows + 2 PAD, dcols + 2 PAD) float64: B-spline coefficients of the deformed image
    #: (drows, dcols) uint8: 1 where interpolating the deformed image touches a non-finite pixel; (1, 1): none
    def_bad: np.ndarray


class IcgnOptions(NamedTuple):
    """The scalar options of one IC-GN launch, in the kernel's units (see the module docstring)."""

    half: int  #: subset half-width h: the subset is (2h + 1)^2 pixels
    order: int  #: B-spline order of the deformed image (3 or 5)
    max_iterations: int  #: Gauss-Newton iterations before MAX_ITERATIONS
    tolerance: float  #: convergence threshold on the increment norm, units of h
    min_valid: int  #: fewest valid pixels a subset may have
    max_condition: float  #: largest accepted Frobenius condition number of the Hessian
    #: a translation further than this from the start (units of h), or a gradient entry changed by more than
    #: 1, has diverged
    max_shift: float
    min_zncc: float  #: converged points below this ZNCC are flagged LOW_ZNCC

    @classmethod
    def make(cls, **values) -> IcgnOptions:
        """The options with each value cast to its field's type (the compiled kernels are specialised on
        the types of their arguments: an int where a float is expected would compile a second variant)."""
        return cls(**{name: (int if name in _INT_OPTIONS else float)(values[name]) for name in cls._fields})


_INT_OPTIONS = ("half", "order", "max_iterations", "min_valid")
#: reassociation only: NaN/inf checks must survive (no "nnan"/"ninf"), and no "contract": whether LLVM fuses a
#: multiply-add into an FMA differed between the freshly JIT-compiled kernel and the same kernel loaded from
#: numba's cache (u differed by ~1e-15 px between a cold-cache run and a warm one, so a run resumed or sent to
#: dask workers did not reproduce the local run bit for bit); without it both give identical results
FASTMATH = {"reassoc", "arcp", "nsz"}

#: :func:`refine_point` stops a contracting point once its next increment, predicted as ``norm^2 / previous
#: norm``, is below this fraction of the tolerance (bench_speed's realistic grid: 3.01 -> 2.37 iterations a
#: point, warps within 2.5e-4 px and 3.3e-5 in the gradient of those made to the tolerance)
EARLY_STOP = 0.1


# ----------------------------------------------------------------------------------- small linear algebra
@scalar
def invert(A, out, n, work):
    """Invert the ``n x n`` leading block of ``A`` into ``out`` (Gauss-Jordan, partial pivoting).

    ``work`` is an ``(n, 2n)`` scratch array. Returns False if a pivot vanishes.
    """
    for i in range(n):
        for j in range(n):
            work[i, j] = A[i, j]
            work[i, n + j] = 1.0 if i == j else 0.0
    for col in range(n):
        piv = col
        best = abs(work[col, col])
        for r in range(col + 1, n):
            v = abs(work[r, col])
            if v > best:
                best = v
                piv = r
        if best == 0.0 or not math.isfinite(best):
            return False
        if piv != col:
            for j in range(2 * n):
                t = work[col, j]
                work[col, j] = work[piv, j]
                work[piv, j] = t
        d = 1.0 / work[col, col]
        for j in range(2 * n):
            work[col, j] *= d
        for r in range(n):
            if r != col:
                f = work[r, col]
                if f != 0.0:
                    for j in range(2 * n):
                        work[r, j] -= f * work[col, j]
    for i in range(n):
        for j in range(n):
            out[i, j] = work[i, n + j]
    return True


@scalar
def warp_matrix(p, nparam, W):
    """Fill ``W`` with the homogeneous matrix of warp ``p`` (3 x 3 affine, 6 x 6 quadratic)."""
    if nparam == 6:
        W[0, 0] = 1.0 + p[1]
        W[0, 1] = p[2]
        W[0, 2] = p[0]
        W[1, 0] = p[4]
        W[1, 1] = 1.0 + p[5]
        W[1, 2] = p[3]
        W[2, 0] = 0.0
        W[2, 1] = 0.0
        W[2, 2] = 1.0
        return
    # second order: rows/cols ordered [xi^2, xi eta, eta^2, xi, eta, 1]
    u, ux, uy, uxx, uxy, uyy = p[0], p[1], p[2], p[3], p[4], p[5]
    v, vx, vy, vxx, vxy, vyy = p[6], p[7], p[8], p[9], p[10], p[11]
    a0, a1, a2 = 1.0 + ux, uy, u  # xi' = a0 xi + a1 eta + a2 + q . [xi^2, xi eta, eta^2]
    q0, q1, q2 = 0.5 * uxx, uxy, 0.5 * uyy
    b0, b1, b2 = vx, 1.0 + vy, v
    r0, r1, r2 = 0.5 * vxx, vxy, 0.5 * vyy
    W[0, 0] = a0 * a0 + 2.0 * a2 * q0
    W[0, 1] = 2.0 * a0 * a1 + 2.0 * a2 * q1
    W[0, 2] = a1 * a1 + 2.0 * a2 * q2
    W[0, 3] = 2.0 * a0 * a2
    W[0, 4] = 2.0 * a1 * a2
    W[0, 5] = a2 * a2
    W[1, 0] = a0 * b0 + a2 * r0 + b2 * q0
    W[1, 1] = a0 * b1 + a1 * b0 + a2 * r1 + b2 * q1
    W[1, 2] = a1 * b1 + a2 * r2 + b2 * q2
    W[1, 3] = a0 * b2 + a2 * b0
    W[1, 4] = a1 * b2 + a2 * b1
    W[1, 5] = a2 * b2
    W[2, 0] = b0 * b0 + 2.0 * b2 * r0
    W[2, 1] = 2.0 * b0 * b1 + 2.0 * b2 * r1
    W[2, 2] = b1 * b1 + 2.0 * b2 * r2
    W[2, 3] = 2.0 * b0 * b2
    W[2, 4] = 2.0 * b1 * b2
    W[2, 5] = b2 * b2
    W[3, 0] = q0
    W[3, 1] = q1
    W[3, 2] = q2
    W[3, 3] = a0
    W[3, 4] = a1
    W[3, 5] = a2
    W[4, 0] = r0
    W[4, 1] = r1
    W[4, 2] = r2
    W[4, 3] = b0
    W[4, 4] = b1
    W[4, 5] = b2
    for j in range(5):
        W[5, j] = 0.0
    W[5, 5] = 1.0


@scalar
def params_from_matrix(W, nparam, p):
    """Inverse of :func:`warp_matrix`: read the parameters back from the displacement rows."""
    if nparam == 6:
        p[0] = W[0, 2]
        p[1] = W[0, 0] - 1.0
        p[2] = W[0, 1]
        p[3] = W[1, 2]
        p[4] = W[1, 0]
        p[5] = W[1, 1] - 1.0
        return
    p[0] = W[3, 5]
    p[1] = W[3, 3] - 1.0
    p[2] = W[3, 4]
    p[3] = 2.0 * W[3, 0]
    p[4] = W[3, 1]
    p[5] = 2.0 * W[3, 2]
    p[6] = W[4, 5]
    p[7] = W[4, 3]
    p[8] = W[4, 4] - 1.0
    p[9] = 2.0 * W[4, 0]
    p[10] = W[4, 1]
    p[11] = 2.0 * W[4, 2]


@scalar
def warp_point(p, nparam, xi, eta):
    """Warped position ``(xi', eta')`` of local point ``(xi, eta)``."""
    if nparam == 6:
        return xi + p[0] + p[1] * xi + p[2] * eta, eta + p[3] + p[4] * xi + p[5] * eta
    qq = 0.5 * xi * xi
    qe = xi * eta
    ee = 0.5 * eta * eta
    xw = xi + p[0] + p[1] * xi + p[2] * eta + p[3] * qq + p[4] * qe + p[5] * ee
    yw = eta + p[6] + p[7] * xi + p[8] * eta + p[9] * qq + p[10] * qe + p[11] * ee
    return xw, yw


@scalar
def warp_row(p, nparam, dy, half, row):
    """Coefficients of the warp along one subset row, in pixels: the pixel at offset ``(dx, dy)`` from the
    subset centre goes to offset ``(row[0] + dx (row[1] + dx row[2]), row[3] + dx (row[4] + dx row[5]))``.

    The same map as :func:`warp_point` (times ``half``), written as a polynomial in ``dx`` whose coefficients
    are computed once per row: one or two multiply-adds per pixel and coordinate.
    """
    eta = dy / half
    if nparam == 6:
        row[0] = half * (p[0] + p[2] * eta)
        row[1] = 1.0 + p[1]
        row[2] = 0.0
        row[3] = dy + half * (p[3] + p[5] * eta)
        row[4] = p[4]
        row[5] = 0.0
        return
    row[0] = half * (p[0] + p[2] * eta + 0.5 * p[5] * eta * eta)
    row[1] = 1.0 + p[1] + p[4] * eta
    row[2] = 0.5 * p[3] / half
    row[3] = dy + half * (p[6] + p[8] * eta + 0.5 * p[11] * eta * eta)
    row[4] = p[7] + p[10] * eta
    row[5] = 0.5 * p[9] / half


@scalar
def steepest_descent(gx, gy, xi, eta, nparam, J):
    """Row of the steepest-descent image: ``grad f . dW/dp`` at local point ``(xi, eta)``."""
    if nparam == 6:
        J[0] = gx
        J[1] = gx * xi
        J[2] = gx * eta
        J[3] = gy
        J[4] = gy * xi
        J[5] = gy * eta
        return
    qq = 0.5 * xi * xi
    qe = xi * eta
    ee = 0.5 * eta * eta
    J[0] = gx
    J[1] = gx * xi
    J[2] = gx * eta
    J[3] = gx * qq
    J[4] = gx * qe
    J[5] = gx * ee
    J[6] = gy
    J[7] = gy * xi
    J[8] = gy * eta
    J[9] = gy * qq
    J[10] = gy * qe
    J[11] = gy * ee


@scalar
def increment_norm(dp, nparam):
    """Size of a warp increment in units of ``h``: translation plus the motion it causes at the border."""
    s = 0.0
    for k in range(nparam):
        s += dp[k] * dp[k]
    return math.sqrt(s)


# ------------------------------------------------------------------------------------------------- the kernel
@scalar
def hessian_inverse(H, Hinv, n, work, df, max_condition):
    """Complete the symmetric Hessian from its upper triangle, invert it into ``Hinv`` and check its
    Frobenius condition number ``|H| |H^-1|``; False for a subset without contrast (``df == 0``), a singular
    Hessian or one above ``max_condition``."""
    for r in range(n):
        for c in range(r):
            H[r, c] = H[c, r]
    ok = df > 0.0 and invert(H, Hinv, n, work)
    if ok:
        na = 0.0
        nb = 0.0
        for r in range(n):
            for c in range(n):
                na += H[r, c] * H[r, c]
                nb += Hinv[r, c] * Hinv[r, c]
        ok = math.sqrt(na * nb) <= max_condition
    return ok


@scalar
def gauss_newton_update(Hinv, b, dp, p, nparam, nw, Wp, Wd, Wdi, Wn, wwork):
    """``dp = -H^-1 b``, then the inverse-compositional update ``W(p) <- W(p) o W(dp)^-1`` (``p`` in place);
    False when ``W(dp)`` is singular."""
    for r in range(nparam):
        s = 0.0
        for c in range(nparam):
            s -= Hinv[r, c] * b[c]
        dp[r] = s
    warp_matrix(p, nparam, Wp)
    warp_matrix(dp, nparam, Wd)
    if not invert(Wd, Wdi, nw, wwork):
        return False
    for r in range(nw):
        for c in range(nw):
            s = 0.0
            for m in range(nw):
                s += Wp[r, m] * Wdi[m, c]
            Wn[r, c] = s
    params_from_matrix(Wn, nparam, p)
    return True


@scalar
def diverged(du, dv, dux, duy, dvx, dvy, max_shift):
    """Whether a warp has left its start: translation ``(du, dv)`` beyond ``max_shift`` (or not finite), or a
    displacement-gradient entry changed by more than 1."""
    return (
        not math.isfinite(du + dv)
        or du * du + dv * dv > max_shift * max_shift
        or abs(dux) > 1.0
        or abs(duy) > 1.0
        or abs(dvx) > 1.0
        or abs(dvy) > 1.0
    )


# ------------------------------------------------------------------------------------------ per-pixel passes
@scalar
def subset_bounds(cx, cy, half, rows, cols):
    """Offsets ``(dy0, dy1, dx0, dx1)`` (inclusive) of the subset around ``(cx, cy)`` that lie in the image."""
    return max(-half, -cy), min(half, rows - 1 - cy), max(-half, -cx), min(half, cols - 1 - cx)


@scalar
def subset_mean(images, cx, cy, half):
    """Number of valid reference pixels of the subset and their mean value."""
    rows, cols = images.ref_valid.shape
    dy0, dy1, dx0, dx1 = subset_bounds(cx, cy, half, rows, cols)
    nv = 0
    sf = 0.0
    for dy in range(dy0, dy1 + 1):
        yy = cy + dy
        if not _row_any(images.ref_valid, yy, cx + dx0, cx + dx1):
            continue
        for dx in range(dx0, dx1 + 1):
            xx = uint64(cx + dx)  # >= 0: unsigned, no negative-index correction (the loop vectorises)
            valid = images.ref_valid[yy, xx] != 0
            nv += valid
            sf += images.ref_f[yy, xx] if valid else 0.0
    return nv, sf / max(nv, 1)


@scalar
def reference_sums(images, cx, cy, half, fm, nparam, vec, H):
    """One pass over the reference subset: the Gauss-Newton Hessian (upper triangle) into ``H``,
    ``sum J`` and ``sum J (f - fm)`` into ``vec``; returns ``sum (f - fm)^2`` and ``sum (f - fm)``.

    Affine warps take the sums row by row: ``J = [gx, gx xi, gx eta, gy, gy xi, gy eta]``, so every entry
    is a sum of a gradient product (``gx gx``, ``gx gy``, ``gy gy``) times ``1, xi, xi^2`` along the row,
    times a power of the row's ``eta`` (:func:`_affine_reference_sums`): 12 products per pixel instead
    of 33 updates of the workspace arrays."""
    if nparam == 6:
        return _affine_reference_sums(images, cx, cy, half, fm, vec, H)
    rows, cols = images.ref_valid.shape
    dy0, dy1, dx0, dx1 = subset_bounds(cx, cy, half, rows, cols)
    J, Jsum, Jf = vec[V_J], vec[V_JSUM], vec[V_JF]
    for r in range(nparam):
        Jsum[r] = 0.0
        Jf[r] = 0.0
        for c in range(nparam):
            H[r, c] = 0.0
    inv_h = 1.0 / half
    ssf = 0.0
    sfc = 0.0
    for dy in range(dy0, dy1 + 1):
        yy = cy + dy
        for dx in range(dx0, dx1 + 1):
            xx = cx + dx
            if images.ref_valid[yy, xx] == 0:
                continue
            fc = images.ref_f[yy, xx] - fm
            ssf += fc * fc
            sfc += fc
            gx = images.ref_gx[yy, xx] * half
            gy = images.ref_gy[yy, xx] * half
            steepest_descent(gx, gy, dx * inv_h, dy * inv_h, nparam, J)
            for r in range(nparam):
                jr = J[r]
                Jsum[r] += jr
                Jf[r] += jr * fc
                for c in range(r, nparam):
                    H[r, c] += jr * J[c]
    return ssf, sfc


@scalar
def _add_row_moments(m, eta, s0, s1, s2):
    """``m[0:6] +=`` the moments ``1, xi, eta, xi^2, xi eta, eta^2`` of a quantity, from its sums along one
    subset row (``eta``) times ``1, xi, xi^2``."""
    m[0] += s0
    m[1] += s1
    m[2] += eta * s0
    m[3] += s2
    m[4] += eta * s1
    m[5] += eta * eta * s0


@scalar
def _add_row_terms(v, o, eta, s0, s1):
    """``v[o:o + 3] +=`` the sums of a quantity times ``1, xi, eta`` (the affine ``J``'s factors of ``gx``
    or ``gy``), from its sums along one subset row (``eta``) times ``1, xi``."""
    v[o] += s0
    v[o + 1] += s1
    v[o + 2] += eta * s0


@scalar
def _affine_reference_sums(images, cx, cy, half, fm, vec, H):
    """:func:`reference_sums` for affine warps (``nparam == 6``), from per-row sums (see there); the
    moments of ``gx gx``, ``gx gy``, ``gy gy`` are gathered in the rows ``V_J``, ``V_JG``, ``V_B`` of ``vec``
    (scratch until the iterations)."""
    rows, cols = images.ref_valid.shape
    dy0, dy1, dx0, dx1 = subset_bounds(cx, cy, half, rows, cols)
    Jsum, Jf, mxx, mxy, myy = vec[V_JSUM], vec[V_JF], vec[V_J], vec[V_JG], vec[V_B]
    for r in range(6):
        for c in range(6):
            H[r, c] = 0.0
        Jsum[r] = 0.0
        Jf[r] = 0.0
        mxx[r] = 0.0
        mxy[r] = 0.0
        myy[r] = 0.0
    inv_h = 1.0 / half
    ssf = 0.0
    sfc = 0.0
    for dy in range(dy0, dy1 + 1):
        yy = cy + dy
        if not _row_any(images.ref_valid, yy, cx + dx0, cx + dx1):
            continue  # adds nothing (invalid pixels enter as zeros)
        eta = dy * inv_h
        # along the row: sums of gx gx, gx gy, gy gy times 1, xi, xi^2; of gx, gy and gx fc, gy fc times 1, xi
        a0 = a1 = a2 = b0 = b1 = b2 = c0 = c1 = c2 = 0.0
        sx0 = sx1 = sy0 = sy1 = fx0 = fx1 = fy0 = fy1 = 0.0
        for dx in range(dx0, dx1 + 1):
            # branch-free (an invalid pixel enters as zeros: what skipping it gives), so that it vectorises
            xx = uint64(cx + dx)
            valid = images.ref_valid[yy, xx] != 0
            xi = dx * inv_h
            fc = images.ref_f[yy, xx] - fm if valid else 0.0
            ssf += fc * fc
            sfc += fc
            gx = images.ref_gx[yy, xx] if valid else 0.0
            gy = images.ref_gy[yy, xx] if valid else 0.0
            gxx = gx * gx
            gxy = gx * gy
            gyy = gy * gy
            a0 += gxx
            a1 += gxx * xi
            a2 += gxx * xi * xi
            b0 += gxy
            b1 += gxy * xi
            b2 += gxy * xi * xi
            c0 += gyy
            c1 += gyy * xi
            c2 += gyy * xi * xi
            sx0 += gx
            sx1 += gx * xi
            sy0 += gy
            sy1 += gy * xi
            fx0 += gx * fc
            fx1 += gx * fc * xi
            fy0 += gy * fc
            fy1 += gy * fc * xi
        _add_row_moments(mxx, eta, a0, a1, a2)
        _add_row_moments(mxy, eta, b0, b1, b2)
        _add_row_moments(myy, eta, c0, c1, c2)
        _add_row_terms(Jsum, 0, eta, sx0, sx1)
        _add_row_terms(Jsum, 3, eta, sy0, sy1)
        _add_row_terms(Jf, 0, eta, fx0, fx1)
        _add_row_terms(Jf, 3, eta, fy0, fy1)
    # J = [gx m, gy m] with m = (1, xi, eta): H[r, c] = sum g_r g_c m_r m_c, the moment of m_r m_c; moment
    # index of m_r m_c for r, c in 0..2
    h2 = half * half
    for r in range(3):
        for c in range(3):
            k = r + c if r == 0 or c == 0 else r + c + 1  # 1:0, xi:1, eta:2, xi^2:3, xi eta:4, eta^2:5
            if c >= r:
                H[r, c] = mxx[k] * h2
                H[r + 3, c + 3] = myy[k] * h2
            H[r, c + 3] = mxy[k] * h2
    for r in range(6):
        Jsum[r] *= half
        Jf[r] *= half
    return ssf, sfc


def _make_row_sums(general: bool):
    """The row sums of :func:`deformed_sums`: for any order and a missing-pixel map (``general``), or for the
    cubic spline and none (a copy of the same source with those branches gone: the one LLVM vectorises)."""

    @scalar
    def row_sums(images, yy, cx, dx0, dx1, x0, x1, x2, y0, y1, y2, fm, inv_h, order, check_bad, wx, wy):
        """The sums of :func:`deformed_sums` along one subset row.

        Branch-free for the cubic spline, so that LLVM vectorises it over the row's pixels: an invalid reference
        pixel contributes ``g = 0`` (exactly what skipping it gives); a valid one warped outside the image, or
        onto a missing pixel (``check_bad``), is counted, not returned at (the caller returns OUT_OF_BOUNDS, or
        else NAN_INPUT, for the row); the spline is read at the warped point clamped into the image (the point
        itself for a pixel that counts), so that no read leaves the coefficients, whatever the warp.

        Returns ``(outside, missing, sum g', sum g'^2, sum (f - fm) g', sum gx g' (1, xi, xi^2),
        sum gy g' (1, xi, xi^2))``.
        """
        c = images.def_coef
        xmax = c.shape[1] - 2 * PAD - 1.0
        ymax = c.shape[0] - 2 * PAD - 1.0
        outside = 0
        missing = 0
        sg = sgg = sfg = ga0 = ga1 = ga2 = gb0 = gb1 = gb2 = 0.0
        for dx in range(dx0, dx1 + 1):
            xx = uint64(cx + dx)
            valid = images.ref_valid[yy, xx] != 0
            x = x0 + dx * (x1 + dx * x2)
            y = y0 + dx * (y1 + dx * y2)
            inside = (x >= 0.0) & (x <= xmax) & (y >= 0.0) & (y <= ymax)  # False for NaN
            outside += valid & (not inside)
            # read at the point clamped into the image (NaN to 0): itself for a pixel that counts
            x = x if x >= 0.0 else 0.0
            x = x if x <= xmax else xmax
            y = y if y >= 0.0 else 0.0
            y = y if y <= ymax else ymax
            if general and check_bad:
                missing += valid & (images.def_bad[uint64(y + 0.5), uint64(x + 0.5)] != 0)
            g = (spline_value(c, x, y, order, wx, wy) if general else interpolate_cubic(c, x, y)) - fm
            g = g if valid else 0.0
            xi = dx * inv_h
            sg += g
            sgg += g * g
            sfg += (images.ref_f[yy, xx] - fm) * g
            gxg = images.ref_gx[yy, xx] * g
            gyg = images.ref_gy[yy, xx] * g
            ga0 += gxg
            ga1 += gxg * xi
            ga2 += gxg * xi * xi
            gb0 += gyg
            gb1 += gyg * xi
            gb2 += gyg * xi * xi
        return outside, missing, sg, sgg, sfg, ga0, ga1, ga2, gb0, gb1, gb2

    return row_sums


_row_sums = _make_row_sums(True)
_cubic_row_sums = _make_row_sums(False)


@scalar
def _add_row_quadratic_terms(v, o, eta, s0, s1, s2):
    """``v[o:o + 6] +=`` the sums of a quantity times ``1, xi, eta, xi^2 / 2, xi eta, eta^2 / 2`` (the quadratic
    ``J``'s factors of ``gx`` or ``gy``), from its sums along one subset row (``eta``) times ``1, xi, xi^2``."""
    v[o] += s0
    v[o + 1] += s1
    v[o + 2] += eta * s0
    v[o + 3] += 0.5 * s2
    v[o + 4] += eta * s1
    v[o + 5] += 0.5 * eta * eta * s0


@scalar
def _add_row_jg(Jg, nparam, eta, half, ga0, ga1, ga2, gb0, gb1, gb2):
    """``Jg +=`` one subset row's ``sum J g``, from its sums of ``gx g`` and ``gy g`` times ``1, xi, xi^2``
    (the steepest-descent row, :func:`steepest_descent`, is ``half`` times a gradient times monomials of
    ``xi`` and ``eta``)."""
    if nparam == 6:
        _add_row_terms(Jg, 0, eta, ga0 * half, ga1 * half)
        _add_row_terms(Jg, 3, eta, gb0 * half, gb1 * half)
        return
    _add_row_quadratic_terms(Jg, 0, eta, ga0 * half, ga1 * half, ga2 * half)
    _add_row_quadratic_terms(Jg, 6, eta, gb0 * half, gb1 * half, gb2 * half)


@scalar
def _row_any(valid, yy, x0, x1):
    """Whether row ``yy`` of the reference's valid map has a nonzero pixel in columns ``x0 .. x1``: a dense
    subset's row answers at its first pixel; the tracker's whole-particle subsets, thinned to every k-th row
    (:func:`dic.register._subsample`), skip the other rows' interpolation (95 % of their pixels)."""
    for x in range(x0, x1 + 1):
        if valid[yy, x] != 0:
            return True
    return False


@scalar
def deformed_sums(images, cx, cy, half, fm, nparam, order, vec, wx, wy, row):
    """One pass over the deformed subset at the warp ``vec[V_P]``: ``sum J (g - fm)`` into ``vec``.

    Returns ``(status, sum g', sum g'^2, sum (f - fm) g')`` with ``g' = g - fm`` (shifted by the reference
    mean, which keeps the variance free of cancellation); status is 0, or OUT_OF_BOUNDS / NAN_INPUT for a
    subset whose warp leaves the deformed image or touches a missing pixel.

    Row by row (:func:`_row_sums`, vectorised for the cubic spline): ``sum J g'`` from the row's sums of
    ``gx g'``, ``gy g'`` times ``1, xi, xi^2`` (:func:`_add_row_jg`); the pass stops after the first row with a
    valid pixel outside (OUT_OF_BOUNDS, which wins within a row) or on a missing pixel (NAN_INPUT).
    """
    rows, cols = images.ref_valid.shape
    drows = images.def_coef.shape[0] - 2 * PAD
    dcols = images.def_coef.shape[1] - 2 * PAD
    check_bad = images.def_bad.shape[0] == drows and images.def_bad.shape[1] == dcols
    dy0, dy1, dx0, dx1 = subset_bounds(cx, cy, half, rows, cols)
    Jg, p = vec[V_JG], vec[V_P]
    for r in range(nparam):
        Jg[r] = 0.0
    inv_h = 1.0 / half
    sg = 0.0
    sgg = 0.0
    sfg = 0.0
    for dy in range(dy0, dy1 + 1):
        yy = cy + dy
        if not _row_any(images.ref_valid, yy, cx + dx0, cx + dx1):
            continue  # a row without a valid pixel adds nothing and flags nothing: its spline reads skipped
        eta = dy * inv_h
        warp_row(p, nparam, dy, half, row)
        x0, x1, x2 = cx + row[0], row[1], row[2]
        y0, y1, y2 = cy + row[3], row[4], row[5]
        if order == 3 and not check_bad:
            outside, missing, s0, s1, s2, ga0, ga1, ga2, gb0, gb1, gb2 = _cubic_row_sums(
                images, yy, cx, dx0, dx1, x0, x1, x2, y0, y1, y2, fm, inv_h, order, check_bad, wx, wy)
        else:
            outside, missing, s0, s1, s2, ga0, ga1, ga2, gb0, gb1, gb2 = _row_sums(
                images, yy, cx, dx0, dx1, x0, x1, x2, y0, y1, y2, fm, inv_h, order, check_bad, wx, wy)
        if outside != 0:
            return S.OUT_OF_BOUNDS, sg, sgg, sfg
        if missing != 0:
            return S.NAN_INPUT, sg, sgg, sfg
        sg += s0
        sgg += s1
        sfg += s2
        _add_row_jg(Jg, nparam, eta, half, ga0, ga1, ga2, gb0, gb1, gb2)
    return 0, sg, sgg, sfg


# ------------------------------------------------------------------------------------------------ one point
@scalar(inline=False)
def setup_point(images, opts, cx, cy, nparam, vec, H, Hinv, work):
    """The reference side of the IC-GN of the subset centred on pixel ``(cx, cy)``, which no warp changes:
    its valid pixels' count ``nv`` and mean ``fm``, ``sum J`` and ``sum J (f - fm)`` (into ``vec``), the
    inverse Hessian (into ``Hinv``; ``H`` and ``work`` are scratch), ``sum (f - fm)`` and ``df = |f - fm|``.

    Returns ``(status, nv, fm, sfc, df)``, ``nv`` as a float; status is CONVERGED (here: nothing stops the
    iterations), TOO_FEW_VALID, NAN_INPUT or ILL_CONDITIONED (the other values are then meaningless)."""
    half = opts.half
    nv, fm = subset_mean(images, cx, cy, half)
    if nv < opts.min_valid:
        return S.TOO_FEW_VALID, float(nv), fm, math.nan, math.nan
    ssf, sfc = reference_sums(images, cx, cy, half, fm, nparam, vec, H)
    if not math.isfinite(ssf):
        return S.NAN_INPUT, float(nv), fm, sfc, math.nan
    df = math.sqrt(ssf)
    if not hessian_inverse(H, Hinv, nparam, work, df, opts.max_condition):
        return S.ILL_CONDITIONED, float(nv), fm, sfc, df
    return S.CONVERGED, float(nv), fm, sfc, df


@scalar(inline=False)
def iterate_point(images, opts, cx, cy, nparam, order, vec, Hinv, W, wwork, wxy, nv, fm, sfc, df):
    """The Gauss-Newton iterations of the subset centred on pixel ``(cx, cy)`` from the warp ``vec[V_P]``
    (= ``vec[V_P0]``), its reference side set up (:func:`setup_point`: ``nv``, ``fm``, ``sfc``, ``df``,
    ``vec[V_JSUM]``, ``vec[V_JF]`` and ``Hinv``).

    Returns ``(status, zncc, iterations)``; the final warp is left in ``vec[V_P]`` (meaningful only when
    the status is CONVERGED)."""
    half = opts.half
    Jsum, Jf, Jg, b, p, dp, p0 = vec[V_JSUM], vec[V_JF], vec[V_JG], vec[V_B], vec[V_P], vec[V_DP], vec[V_P0]
    nw = 3 if nparam == 6 else 6
    ui = 3 if nparam == 6 else 6  # index of v in the parameter vector
    st = S.MAX_ITERATIONS
    it = 0
    last_zncc = math.nan
    prev_norm = math.nan  # no contraction known before the second increment
    while it < opts.max_iterations:
        it += 1
        bad, sg, sgg, sfg = deformed_sums(images, cx, cy, half, fm, nparam, order, vec, wxy[0], wxy[1], wxy[2])
        if bad != 0:
            st = bad
            break
        gm = sg / nv  # mean of g minus fm
        ssg = sgg - gm * sg  # sum (g - mean g)^2
        if not (ssg > VARIANCE_FLOOR * sgg):
            st = S.DIVERGED
            break
        dg = math.sqrt(ssg)
        ratio = df / dg
        # sum J [(f - fm) - (df/dg)(g - gm)] from the one-pass sums
        for r in range(nparam):
            b[r] = Jf[r] - ratio * (Jg[r] - gm * Jsum[r])
        last_zncc = (sfg - gm * sfc) / (df * dg)
        if not gauss_newton_update(Hinv, b, dp, p, nparam, nw, W[0], W[1], W[2], W[3], wwork):
            st = S.DIVERGED
            break
        # divergence: moved too far from the start, or a gradient far from the start's
        if diverged(p[0] - p0[0], p[ui] - p0[ui], p[1] - p0[1], p[2] - p0[2], p[ui + 1] - p0[ui + 1],
                    p[ui + 2] - p0[ui + 2], opts.max_shift):
            st = S.DIVERGED
            break
        norm = increment_norm(dp, nparam)
        if norm < opts.tolerance:
            st = S.CONVERGED
            break
        # contracting (the increment at most half the last one): the next increment, about norm^2 / prev_norm,
        # would be below a tenth of the tolerance; the iteration that would only confirm convergence is saved.
        # A tenth: what is left undone is then of the order of what the plain stop leaves undone (the increment
        # after one below the tolerance, ~ratio x tolerance); at the full tolerance the undone gradient
        # increments (up to 1.7e-4) moved the 40-grain bench's worst <C> by 2.2e-4 (kappa 0.5, 2.57e-3 ->
        # 2.79e-3 from the truth)
        if norm <= 0.5 * prev_norm and norm * norm < EARLY_STOP * opts.tolerance * prev_norm:
            st = S.CONVERGED
            break
        prev_norm = norm
    if st == S.CONVERGED and not (last_zncc >= opts.min_zncc):
        st = S.LOW_ZNCC
    return st, last_zncc, it


@scalar(inline=False)
def refine_point(images, opts, cx, cy, nparam, order, vec, H, Hinv, work, W, wwork, wxy):
    """IC-GN of the subset centred on pixel ``(cx, cy)`` from the warp ``vec[V_P]`` (= ``vec[V_P0]``):
    :func:`setup_point`, then :func:`iterate_point`.

    The whole per-point algorithm, shared by the CPU kernel (:func:`icgn`) and its CUDA twin
    (:mod:`dic.kernels.cuda_icgn`): they differ only in how points are spread over threads and where the
    workspaces live. Workspaces: ``vec`` ``(VEC_ROWS, nparam)``, ``H``, ``Hinv`` ``(nparam, nparam)``, ``work``
    ``(nparam, 2 nparam)``, ``W`` ``(4, nw, nw)`` and ``wwork`` ``(nw, 2 nw)`` with ``nw`` 3 (affine) or 6
    (quadratic), ``wxy`` ``(3, 6)``.

    Returns ``(status, zncc, iterations)``; the final warp is left in ``vec[V_P]`` (meaningful only when
    the status is CONVERGED).
    """
    st, nv, fm, sfc, df = setup_point(images, opts, cx, cy, nparam, vec, H, Hinv, work)
    if st != S.CONVERGED:
        return st, math.nan, 0
    return iterate_point(images, opts, cx, cy, nparam, order, vec, Hinv, W, wwork, wxy, nv, fm, sfc, df)


# ------------------------------------------------------------------------------------------------- the kernel
@njit(cache=True)
def _outputs(n_points, nparam):
    """The kernels' outputs before any point is done: warps NaN, status 0, ZNCC NaN, iterations 0."""
    return (np.full((n_points, nparam), np.nan), np.zeros(n_points, dtype=np.int8), np.full(n_points, np.nan),
            np.zeros(n_points, dtype=np.int32))


@njit(inline="always", cache=True)
def _put(i, st, z, it, vec, p_out, status, zncc, iterations):
    """Point ``i``'s outcome into the kernels' outputs (its warp from ``vec[V_P]`` only if converged)."""
    status[i] = st
    zncc[i] = z
    iterations[i] = it
    if st == S.CONVERGED:
        for k in range(p_out.shape[1]):
            p_out[i, k] = vec[V_P, k]


@njit(parallel=True, cache=True, fastmath=FASTMATH, nogil=True)
def icgn(images, centers, p0, opts):
    """Refine the warp of every subset (CPU, parallel over chunks of points).

    Parameters
    ----------
    images : Images
        The reference (values, gradients, valid map) and deformed (B-spline coefficients, bad-pixel map)
        arrays.
    centers : ndarray of shape (N, 2), int64
        Subset centres ``(x, y)`` in reference pixels.
    p0 : ndarray of shape (N, nparam), float64
        Starting warps in normalised units (see the module docstring).
    opts : IcgnOptions

    Returns
    -------
    p : ndarray of shape (N, nparam), float64   final warps (NaN unless converged)
    status : ndarray of shape (N,), int8
    zncc : ndarray of shape (N,), float64        at the last evaluated warp (NaN if none)
    iterations : ndarray of shape (N,), int32
    """
    n_points = centers.shape[0]
    nparam = p0.shape[1]
    nw = 3 if nparam == 6 else 6
    p_out, status, zncc, iterations = _outputs(n_points, nparam)
    n_chunks = (n_points + CHUNK - 1) // CHUNK
    for chunk in prange(n_chunks):
        # per-chunk workspaces, allocated once for CHUNK points (their size does not depend on the subset)
        vec = np.empty((VEC_ROWS, nparam))
        H = np.empty((nparam, nparam))
        Hinv = np.empty((nparam, nparam))
        work = np.empty((nparam, 2 * nparam))
        W = np.empty((4, nw, nw))
        wwork = np.empty((nw, 2 * nw))
        wxy = np.empty((3, 6))
        for i in range(chunk * CHUNK, min(n_points, (chunk + 1) * CHUNK)):
            for k in range(nparam):
                vec[V_P, k] = p0[i, k]
                vec[V_P0, k] = p0[i, k]
            st, z, it = refine_point(images, opts, centers[i, 0], centers[i, 1], nparam, opts.order, vec, H, Hinv,
                                     work, W, wwork, wxy)
            _put(i, st, z, it, vec, p_out, status, zncc, iterations)
    return p_out, status, zncc, iterations


# ------------------------------------------------------------- the kernel in two halves: set up once, iterate
#: columns of :func:`icgn_setup`'s per-point rows before ``sum J``, ``sum J (f - fm)`` and ``H^-1``:
#: ``nv, fm, sum (f - fm), df``
SETUP_SCALARS = 4


@njit(cache=True)
def setup_width(nparam):
    """Columns of one point's row of :func:`icgn_setup`: its scalars, ``sum J``, ``sum J (f - fm)`` and the
    inverse Hessian."""
    return SETUP_SCALARS + 2 * nparam + nparam * nparam


@njit(parallel=True, cache=True, fastmath=FASTMATH, nogil=True)
def icgn_setup(images, centers, opts, nparam):
    """The reference side of every point's IC-GN (:func:`setup_point`), to be kept as long as the reference
    and reused frame after frame by :func:`icgn_prepared` (a sequence correlates one reference with many
    frames; the set-up is about one iteration's work, 10-20 % of a point's).

    Only the reference arrays of ``images`` are read (the deformed ones may be any). Returns ``status``
    ``(N,)`` int8 (CONVERGED: ready, else why the point cannot be measured) and ``setup`` ``(N,
    setup_width(nparam))`` float64: ``nv, fm, sum (f - fm), df``, then ``sum J``, ``sum J (f - fm)`` and the
    inverse Hessian row by row."""
    n_points = centers.shape[0]
    width = setup_width(nparam)
    status = np.zeros(n_points, dtype=np.int8)
    setup = np.full((n_points, width), np.nan)
    n_chunks = (n_points + CHUNK - 1) // CHUNK
    for chunk in prange(n_chunks):
        vec = np.empty((VEC_ROWS, nparam))
        H = np.empty((nparam, nparam))
        Hinv = np.empty((nparam, nparam))
        work = np.empty((nparam, 2 * nparam))
        for i in range(chunk * CHUNK, min(n_points, (chunk + 1) * CHUNK)):
            st, nv, fm, sfc, df = setup_point(images, opts, centers[i, 0], centers[i, 1], nparam, vec, H, Hinv,
                                              work)
            status[i] = st
            if st != S.CONVERGED:
                continue
            row = setup[i]
            row[0], row[1], row[2], row[3] = nv, fm, sfc, df
            o = SETUP_SCALARS
            for k in range(nparam):
                row[o + k] = vec[V_JSUM, k]
                row[o + nparam + k] = vec[V_JF, k]
            o += 2 * nparam
            for r in range(nparam):
                for c in range(nparam):
                    row[o + r * nparam + c] = Hinv[r, c]
    return status, setup


@njit(parallel=True, cache=True, fastmath=FASTMATH, nogil=True)
def icgn_prepared(images, centers, p0, opts, setup_status, setup):
    """:func:`icgn` with every point's reference side from :func:`icgn_setup` (made with the same reference
    arrays, centres, ``half``, ``min_valid`` and ``max_condition``): the same results, bit for bit, without
    the set-up's pass over each reference subset."""
    n_points = centers.shape[0]
    nparam = p0.shape[1]
    nw = 3 if nparam == 6 else 6
    p_out, status, zncc, iterations = _outputs(n_points, nparam)
    n_chunks = (n_points + CHUNK - 1) // CHUNK
    for chunk in prange(n_chunks):
        vec = np.empty((VEC_ROWS, nparam))
        Hinv = np.empty((nparam, nparam))
        W = np.empty((4, nw, nw))
        wwork = np.empty((nw, 2 * nw))
        wxy = np.empty((3, 6))
        for i in range(chunk * CHUNK, min(n_points, (chunk + 1) * CHUNK)):
            if setup_status[i] != S.CONVERGED:
                status[i] = setup_status[i]
                continue
            row = setup[i]
            o = SETUP_SCALARS
            for k in range(nparam):
                vec[V_P, k] = p0[i, k]
                vec[V_P0, k] = p0[i, k]
                vec[V_JSUM, k] = row[o + k]
                vec[V_JF, k] = row[o + nparam + k]
            o += 2 * nparam
            for r in range(nparam):
                for c in range(nparam):
                    Hinv[r, c] = row[o + r * nparam + c]
            st, z, it = iterate_point(images, opts, centers[i, 0], centers[i, 1], nparam, opts.order, vec, Hinv, W,
                                      wwork, wxy, row[0], row[1], row[2], row[3])
            _put(i, st, z, it, vec, p_out, status, zncc, iterations)
    return p_out, status, zncc, iterations
