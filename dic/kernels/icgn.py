"""Inverse-compositional Gauss-Newton (IC-GN) subset refinement with the ZNSSD criterion.

For every point the reference subset, its gradients, the steepest-descent images and the Hessian are
computed once; each iteration interpolates the deformed image at the warped subset, solves
``dp = -H^-1 sum J^T [(f - fm) - (df / dg)(g - gm)]`` and composes ``W(p) <- W(p) o W(dp)^-1``.
First-order warps compose as 3 x 3 matrices; second-order warps as the 6 x 6 matrices of Gao et al.

Work is in subset-local, normalised coordinates ``xi = (x - xc) / h``, ``eta = (y - yc) / h`` with ``h`` the
subset half-width, so that every Hessian entry has the same scale and its condition number means
something. In these units the parameter vector is

* affine (6):     ``[u, ux, uy, v, vx, vy]`` with ``u`` in units of ``h``;
* quadratic (12): ``[u, ux, uy, uxx, uxy, uyy, v, vx, vy, vxx, vxy, vyy]``, second derivatives times ``h``.

The orchestration (:mod:`dic.correlate`) converts from and to pixels. The CUDA twin of :func:`icgn` is
:mod:`dic.kernels.cuda_icgn`; the scalar helpers below (``@scalar``) are compiled for both targets from
this one source (:mod:`dic.kernels.targets`).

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

import numpy as np
from numba import njit, prange

from dic.kernels.bspline import PAD, interpolate, interpolate_cubic, interpolate_quintic, scalar
from dic.status import Status

S_CONVERGED = int(Status.CONVERGED)
S_MAX_ITERATIONS = int(Status.MAX_ITERATIONS)
S_DIVERGED = int(Status.DIVERGED)
S_OUT_OF_BOUNDS = int(Status.OUT_OF_BOUNDS)
S_TOO_FEW_VALID = int(Status.TOO_FEW_VALID)
S_ILL_CONDITIONED = int(Status.ILL_CONDITIONED)
S_LOW_ZNCC = int(Status.LOW_ZNCC)
S_NAN_INPUT = int(Status.NAN_INPUT)

#: points handled by one workspace allocation (parallel chunks)
CHUNK = 16
#: reassociation and contraction only: NaN/inf checks must survive (no "nnan"/"ninf")
FASTMATH = {"reassoc", "contract", "arcp", "nsz"}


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


@njit(parallel=True, cache=True, fastmath=FASTMATH)
def icgn(
    ref_f,
    ref_gx,
    ref_gy,
    def_coef,
    ref_valid,
    def_bad,
    centers,
    p0,
    half,
    order,
    max_iterations,
    tolerance,
    min_valid,
    max_condition,
    max_shift,
    min_zncc,
):
    """Refine the warp of every subset.

    Parameters
    ----------
    ref_f, ref_gx, ref_gy : ndarray of shape (rows, cols), float64
        Reference image and its x and y derivatives (from its B-spline, :func:`dic.bspline.gradients`).
    def_coef : ndarray of shape (drows + 2 PAD, dcols + 2 PAD), float64
        B-spline coefficients of the deformed image (its size may differ from the reference's; both
        share pixel coordinates).
    ref_valid : ndarray of shape (rows, cols), uint8
        1 where a reference pixel may enter a subset (inside the mask, finite).
    def_bad : ndarray of shape (drows, dcols) or (1, 1), uint8
        1 where interpolating the deformed image would touch a non-finite pixel; a (1, 1) array means
        the deformed image is finite everywhere (the check is skipped).
    centers : ndarray of shape (N, 2), int64
        Subset centres ``(x, y)`` in reference pixels.
    p0 : ndarray of shape (N, nparam), float64
        Starting warps in normalised units (see module docstring).
    half : int
        Subset half-width ``h``; the subset is ``(2h + 1)^2`` pixels.
    order : int
        B-spline order (3 or 5).
    tolerance : float
        Convergence threshold on the increment norm, in units of ``h``.
    min_valid : int
        Fewest valid pixels a subset may have.
    max_condition : float
        Largest accepted Frobenius condition number of the Hessian.
    max_shift : float
        A warp whose translation moves more than this (units of ``h``) from ``p0``, or one of whose
        displacement-gradient entries moves by more than 1 from ``p0``'s, has diverged.
    min_zncc : float
        Converged points below this ZNCC are flagged LOW_ZNCC.

    Returns
    -------
    p : ndarray of shape (N, nparam), float64   final warps (NaN unless converged)
    status : ndarray of shape (N,), int8
    zncc : ndarray of shape (N,), float64        at the last evaluated warp (NaN if none)
    iterations : ndarray of shape (N,), int32
    """
    n_points = centers.shape[0]
    nparam = p0.shape[1]
    rows, cols = ref_valid.shape
    drows = def_coef.shape[0] - 2 * PAD
    dcols = def_coef.shape[1] - 2 * PAD
    side = 2 * half + 1
    npix = side * side
    inv_h = 1.0 / half
    check_bad = def_bad.shape[0] == drows and def_bad.shape[1] == dcols

    p_out = np.full((n_points, nparam), np.nan)
    status = np.zeros(n_points, dtype=np.int8)
    zncc = np.full(n_points, np.nan)
    iterations = np.zeros(n_points, dtype=np.int32)

    n_chunks = (n_points + CHUNK - 1) // CHUNK
    for chunk in prange(n_chunks):
        # per-chunk workspace, allocated once for CHUNK points
        xi = np.empty(npix)
        eta = np.empty(npix)
        fc = np.empty(npix)
        gxs = np.empty(npix)
        gys = np.empty(npix)
        gv = np.empty(npix)
        wx = np.empty(6)
        wy = np.empty(6)
        dwx = np.empty(6)
        dwy = np.empty(6)
        J = np.empty(nparam)
        H = np.empty((nparam, nparam))
        Hinv = np.empty((nparam, nparam))
        work = np.empty((nparam, 2 * nparam))
        b = np.empty(nparam)
        p = np.empty(nparam)
        dp = np.empty(nparam)
        nw = 3 if nparam == 6 else 6
        Wp = np.empty((nw, nw))
        Wd = np.empty((nw, nw))
        Wdi = np.empty((nw, nw))
        Wn = np.empty((nw, nw))
        wwork = np.empty((nw, 2 * nw))

        for i in range(chunk * CHUNK, min(n_points, (chunk + 1) * CHUNK)):
            cx = centers[i, 0]
            cy = centers[i, 1]
            # ---- reference subset: values, gradients (in normalised units), valid pixels
            nv = 0
            for dy in range(-half, half + 1):
                yy = cy + dy
                if yy < 0 or yy >= rows:
                    continue
                for dx in range(-half, half + 1):
                    xx = cx + dx
                    if xx < 0 or xx >= cols or ref_valid[yy, xx] == 0:
                        continue
                    xi[nv] = dx * inv_h
                    eta[nv] = dy * inv_h
                    fc[nv] = ref_f[yy, xx]
                    gxs[nv] = ref_gx[yy, xx] * half
                    gys[nv] = ref_gy[yy, xx] * half
                    nv += 1
            if nv < min_valid:
                status[i] = S_TOO_FEW_VALID
                continue
            fm = 0.0
            for k in range(nv):
                fm += fc[k]
            fm /= nv
            ssf = 0.0
            for k in range(nv):
                fc[k] -= fm
                ssf += fc[k] * fc[k]
            if not math.isfinite(ssf):
                status[i] = S_NAN_INPUT
                continue
            df = math.sqrt(ssf)
            # ---- Hessian of the ZNSSD (constant in IC-GN)
            for r in range(nparam):
                for c in range(nparam):
                    H[r, c] = 0.0
            for k in range(nv):
                steepest_descent(gxs[k], gys[k], xi[k], eta[k], nparam, J)
                for r in range(nparam):
                    jr = J[r]
                    for c in range(r, nparam):
                        H[r, c] += jr * J[c]
            if not hessian_inverse(H, Hinv, nparam, work, df, max_condition):
                status[i] = S_ILL_CONDITIONED
                continue
            # ---- Gauss-Newton iterations
            for k in range(nparam):
                p[k] = p0[i, k]
            st = S_MAX_ITERATIONS
            it = 0
            last_zncc = np.nan
            while it < max_iterations:
                it += 1
                # deformed subset at the current warp
                sg = 0.0
                bad = False
                for k in range(nv):
                    xw, yw = warp_point(p, nparam, xi[k], eta[k])
                    x = cx + xw * half
                    y = cy + yw * half
                    if not (x >= 0.0 and x <= dcols - 1.0 and y >= 0.0 and y <= drows - 1.0):
                        st = S_OUT_OF_BOUNDS
                        bad = True
                        break
                    if check_bad and def_bad[int(y + 0.5), int(x + 0.5)] != 0:
                        st = S_NAN_INPUT
                        bad = True
                        break
                    if order == 3:
                        g = interpolate_cubic(def_coef, x, y)
                    elif order == 5:
                        g = interpolate_quintic(def_coef, x, y, wx, wy)
                    else:
                        g = interpolate(def_coef, x, y, order, wx, wy, dwx, dwy)
                    gv[k] = g
                    sg += g
                if bad:
                    break
                gm = sg / nv
                ssg = 0.0
                for k in range(nv):
                    gv[k] -= gm
                    ssg += gv[k] * gv[k]
                if not (ssg > 0.0):
                    st = S_DIVERGED
                    break
                dg = math.sqrt(ssg)
                ratio = df / dg
                for r in range(nparam):
                    b[r] = 0.0
                cross = 0.0
                for k in range(nv):
                    res = fc[k] - ratio * gv[k]
                    cross += fc[k] * gv[k]
                    steepest_descent(gxs[k], gys[k], xi[k], eta[k], nparam, J)
                    for r in range(nparam):
                        b[r] += J[r] * res
                last_zncc = cross / (df * dg)
                if not gauss_newton_update(Hinv, b, dp, p, nparam, nw, Wp, Wd, Wdi, Wn, wwork):
                    st = S_DIVERGED
                    break
                # divergence: moved too far from the start, or a gradient far from the start's
                u_idx = 3 if nparam == 6 else 6
                if diverged(p[0] - p0[i, 0], p[u_idx] - p0[i, u_idx], p[1] - p0[i, 1], p[2] - p0[i, 2],
                            p[u_idx + 1] - p0[i, u_idx + 1], p[u_idx + 2] - p0[i, u_idx + 2], max_shift):
                    st = S_DIVERGED
                    break
                if increment_norm(dp, nparam) < tolerance:
                    st = S_CONVERGED
                    break
            iterations[i] = it
            if st == S_CONVERGED and not (last_zncc >= min_zncc):
                st = S_LOW_ZNCC
            status[i] = st
            zncc[i] = last_zncc
            if st == S_CONVERGED:
                for k in range(nparam):
                    p_out[i, k] = p[k]
    return p_out, status, zncc, iterations
