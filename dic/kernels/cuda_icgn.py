"""CUDA twin of :func:`dic.kernels.icgn.icgn`: IC-GN with the ZNSSD criterion, one GPU thread per point.

Same inputs, same statuses and the same warp parameters as the CPU kernel (to rounding): the scalar math
(B-spline interpolation, warp matrices, steepest-descent rows, Gauss-Jordan inversion, increment norm)
is not re-written here but compiled from the CPU kernels' own sources (:mod:`dic.kernels.targets`).

What differs is the memory layout, chosen for throughput on a GPU:

* **No gathered subset.** The CPU kernel copies each subset (values, gradients, coordinates) into
  per-chunk arrays of ``(2h + 1)^2`` entries; one GPU thread per point cannot afford that (31 px subsets
  would need ~38 KB of local memory per thread, and the size is not a compile-time constant). The GPU
  thread re-reads the reference value and gradients from global memory at every pixel of every
  iteration instead: neighbouring threads hold neighbouring points, so the reads overlap and hit L1/L2.
* **One pass per iteration.** The ZNSSD residual needs the mean of the deformed subset before its sums,
  which the CPU kernel gets with a second pass over the stored values. The GPU kernel accumulates, in one
  pass, ``sum g``, ``sum g^2``, ``sum f g`` and ``sum J g`` of the deformed values ``g`` shifted by the
  reference mean (to keep the variance free of cancellation) and forms the same right-hand side
  ``sum J [(f - fm) - (df/dg)(g - gm)] = sum J f_c - (df/dg) (sum J g - gm sum J)`` from sums of ``J`` and
  ``J f_c`` computed once per point. Float64 throughout.
* **Compile-time sizes.** Kernels are specialised by :func:`icgn_kernel` on the number of parameters
  (6 or 12) and the B-spline order (3 or 5); the thread-local workspaces (``cuda.local.array``) have
  exactly the size that case needs, and the fixed-size loops unroll, so the per-pixel work arrays can
  live in registers.
* **Structure of arrays.** Per-point inputs and outputs are transposed, ``centers`` ``(2, N)`` and the
  warps ``(nparam, N)``, so that the threads of a warp read and write consecutive addresses.

Importing this module imports ``numba.cuda``; :mod:`dic.gpu` imports it only when the CUDA backend is
used.
"""

from __future__ import annotations

import inspect
import math
from functools import cache

from numba import cuda, float64

from dic.kernels import icgn as _cpu
from dic.kernels.bspline import PAD
from dic.kernels.targets import cuda_device

__all__ = ["icgn_kernel", "SUPPORTED_PARAMS", "SUPPORTED_ORDERS"]

#: warp parameter counts (affine, quadratic) and B-spline orders (cubic, quintic) the kernel handles
SUPPORTED_PARAMS = (6, 12)
SUPPORTED_ORDERS = (3, 5)

S_CONVERGED = _cpu.S_CONVERGED
S_MAX_ITERATIONS = _cpu.S_MAX_ITERATIONS
S_DIVERGED = _cpu.S_DIVERGED
S_OUT_OF_BOUNDS = _cpu.S_OUT_OF_BOUNDS
S_TOO_FEW_VALID = _cpu.S_TOO_FEW_VALID
S_ILL_CONDITIONED = _cpu.S_ILL_CONDITIONED
S_LOW_ZNCC = _cpu.S_LOW_ZNCC
S_NAN_INPUT = _cpu.S_NAN_INPUT
NAN = float("nan")

#: relative floor of the deformed subset's variance: below it (a flat subset, to float64 rounding of the
#: one-pass sums) the point has diverged, as the CPU kernel's exact zero variance does
VARIANCE_FLOOR = 1e-14

# the shared scalar math, compiled from the CPU kernels' sources as device functions
invert = cuda_device(_cpu.invert)
hessian_inverse = cuda_device(_cpu.hessian_inverse)
gauss_newton_update = cuda_device(_cpu.gauss_newton_update)
diverged = cuda_device(_cpu.diverged)
warp_matrix = cuda_device(_cpu.warp_matrix)
params_from_matrix = cuda_device(_cpu.params_from_matrix)
warp_point = cuda_device(_cpu.warp_point)
steepest_descent = cuda_device(_cpu.steepest_descent)
increment_norm = cuda_device(_cpu.increment_norm)
interpolate_cubic = cuda_device(_cpu.interpolate_cubic)
interpolate_quintic = cuda_device(_cpu.interpolate_quintic)


def _kernel_options(max_registers: int | None) -> dict:
    """``cuda.jit`` options this numba-cuda (or its simulator) accepts. The kernel uses no shared memory,
    so the unified L1/shared store goes to L1, which caches the overlapping subset reads;
    ``max_registers`` caps the registers per thread (more resident threads, possibly spills)."""
    try:
        params = inspect.signature(cuda.jit).parameters
    except (TypeError, ValueError):  # pragma: no cover
        params = {}
    opts = {}
    if "shared_memory_carveout" in params:
        opts["shared_memory_carveout"] = "MaxL1"
    takes_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())
    if max_registers is not None and takes_any:  # the simulator's jit takes no such option
        opts["max_registers"] = int(max_registers)
    return opts


@cache
def icgn_kernel(nparam: int, order: int, max_registers: int | None = None):
    """The CUDA IC-GN kernel for ``nparam`` warp parameters (6 or 12) and B-spline ``order`` (3 or 5).

    ``max_registers`` (None: the compiler's choice) limits the registers per thread. Compiled for sm_90
    (numba-cuda 0.30, ptxas 12.9) without a limit, the affine kernels take ~255 registers and no spills
    (8 resident warps per multiprocessor: each thread has 16 independent coefficient loads per pixel to
    hide L1 latency with), the quadratic ones 255 registers and ~5.5 KB of local memory each;
    ``bench/bench_gpu.py`` measures caps of 128 and 96 against it.

    Launch with one thread per point, ``kernel[blocks, threads](...)``; the arguments are those of
    :func:`dic.kernels.icgn.icgn` except for the transposed per-point arrays, followed by the outputs::

        kernel(ref_f, ref_gx, ref_gy, def_coef, ref_valid, def_bad,
               centers,            # (2, N) int64: x row, y row
               p0,                 # (nparam, N) float64, normalised units
               half, max_iterations, tolerance, min_valid, max_condition, max_shift, min_zncc,
               p_out,              # (nparam, N) float64: final warps, NaN unless converged
               status,             # (N,) int8
               zncc,               # (N,) float64
               iterations)         # (N,) int32

    Every output entry of every point is written (no initialisation needed).
    """
    if nparam not in SUPPORTED_PARAMS or order not in SUPPORTED_ORDERS:
        raise ValueError(
            f"CUDA IC-GN supports {SUPPORTED_PARAMS} parameters and B-spline orders {SUPPORTED_ORDERS}, "
            f"got {nparam} parameters, order {order}"
        )
    # compile-time constants (closure variables are frozen into the kernel)
    NP = nparam
    NP2 = 2 * nparam
    NW = 3 if nparam == 6 else 6
    NW2 = 2 * NW
    UI = 3 if nparam == 6 else 6  # index of v in the parameter vector
    ORDER = order

    def kernel(
        ref_f,
        ref_gx,
        ref_gy,
        def_coef,
        ref_valid,
        def_bad,
        centers,
        p0,
        half,
        max_iterations,
        tolerance,
        min_valid,
        max_condition,
        max_shift,
        min_zncc,
        p_out,
        status,
        zncc,
        iterations,
    ):
        i = cuda.grid(1)
        if i >= centers.shape[1]:
            return
        J = cuda.local.array(NP, float64)
        Jsum = cuda.local.array(NP, float64)  # sum J over the subset
        Jf = cuda.local.array(NP, float64)  # sum J (f - fm)
        Jg = cuda.local.array(NP, float64)  # sum J (g - fm), per iteration
        b = cuda.local.array(NP, float64)
        p = cuda.local.array(NP, float64)
        dp = cuda.local.array(NP, float64)
        H = cuda.local.array((NP, NP), float64)
        Hinv = cuda.local.array((NP, NP), float64)
        work = cuda.local.array((NP, NP2), float64)
        Wp = cuda.local.array((NW, NW), float64)
        Wd = cuda.local.array((NW, NW), float64)
        Wdi = cuda.local.array((NW, NW), float64)
        Wn = cuda.local.array((NW, NW), float64)
        wwork = cuda.local.array((NW, NW2), float64)
        wx = cuda.local.array(6, float64)
        wy = cuda.local.array(6, float64)

        rows = ref_valid.shape[0]
        cols = ref_valid.shape[1]
        drows = def_coef.shape[0] - 2 * PAD
        dcols = def_coef.shape[1] - 2 * PAD
        check_bad = def_bad.shape[0] == drows and def_bad.shape[1] == dcols
        inv_h = 1.0 / half
        cx = centers[0, i]
        cy = centers[1, i]
        for k in range(NP):
            p_out[k, i] = NAN
        status[i] = 0
        zncc[i] = NAN
        iterations[i] = 0

        # ---- reference subset, pass 1: valid pixels and mean
        nv = 0
        sf = 0.0
        for dy in range(-half, half + 1):
            yy = cy + dy
            if yy < 0 or yy >= rows:
                continue
            for dx in range(-half, half + 1):
                xx = cx + dx
                if xx < 0 or xx >= cols or ref_valid[yy, xx] == 0:
                    continue
                nv += 1
                sf += ref_f[yy, xx]
        if nv < min_valid:
            status[i] = S_TOO_FEW_VALID
            return
        fm = sf / nv
        # ---- pass 2: spread, Hessian (constant in IC-GN), sums of J and J (f - fm)
        for r in range(NP):
            Jsum[r] = 0.0
            Jf[r] = 0.0
            for c in range(NP):
                H[r, c] = 0.0
        ssf = 0.0
        sfc = 0.0
        for dy in range(-half, half + 1):
            yy = cy + dy
            if yy < 0 or yy >= rows:
                continue
            eta = dy * inv_h
            for dx in range(-half, half + 1):
                xx = cx + dx
                if xx < 0 or xx >= cols or ref_valid[yy, xx] == 0:
                    continue
                fc = ref_f[yy, xx] - fm
                ssf += fc * fc
                sfc += fc
                steepest_descent(ref_gx[yy, xx] * half, ref_gy[yy, xx] * half, dx * inv_h, eta, NP, J)
                for r in range(NP):
                    jr = J[r]
                    Jsum[r] += jr
                    Jf[r] += jr * fc
                    for c in range(r, NP):
                        H[r, c] += jr * J[c]
        if not math.isfinite(ssf):
            status[i] = S_NAN_INPUT
            return
        df = math.sqrt(ssf)
        if not hessian_inverse(H, Hinv, NP, work, df, max_condition):
            status[i] = S_ILL_CONDITIONED
            return

        # ---- Gauss-Newton iterations
        for k in range(NP):
            p[k] = p0[k, i]
        st = S_MAX_ITERATIONS
        it = 0
        last_zncc = NAN
        while it < max_iterations:
            it += 1
            # deformed subset at the current warp, one pass: sums of g' = g - fm
            sg = 0.0
            sgg = 0.0
            sfg = 0.0
            for r in range(NP):
                Jg[r] = 0.0
            bad = False
            for dy in range(-half, half + 1):
                yy = cy + dy
                if yy < 0 or yy >= rows:
                    continue
                eta = dy * inv_h
                for dx in range(-half, half + 1):
                    xx = cx + dx
                    if xx < 0 or xx >= cols or ref_valid[yy, xx] == 0:
                        continue
                    xi = dx * inv_h
                    xw, yw = warp_point(p, NP, xi, eta)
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
                    if ORDER == 3:
                        g = interpolate_cubic(def_coef, x, y) - fm
                    else:
                        g = interpolate_quintic(def_coef, x, y, wx, wy) - fm
                    sg += g
                    sgg += g * g
                    sfg += (ref_f[yy, xx] - fm) * g
                    steepest_descent(ref_gx[yy, xx] * half, ref_gy[yy, xx] * half, xi, eta, NP, J)
                    for r in range(NP):
                        Jg[r] += J[r] * g
                if bad:
                    break
            if bad:
                break
            gm = sg / nv  # mean of g minus fm
            ssg = sgg - gm * sg  # sum (g - mean g)^2
            if not (ssg > VARIANCE_FLOOR * sgg):
                st = S_DIVERGED
                break
            dg = math.sqrt(ssg)
            ratio = df / dg
            for r in range(NP):
                b[r] = Jf[r] - ratio * (Jg[r] - gm * Jsum[r])
            last_zncc = (sfg - gm * sfc) / (df * dg)
            if not gauss_newton_update(Hinv, b, dp, p, NP, NW, Wp, Wd, Wdi, Wn, wwork):
                st = S_DIVERGED
                break
            # divergence: moved too far from the start, or a gradient far from the start's
            if diverged(p[0] - p0[0, i], p[UI] - p0[UI, i], p[1] - p0[1, i], p[2] - p0[2, i],
                        p[UI + 1] - p0[UI + 1, i], p[UI + 2] - p0[UI + 2, i], max_shift):
                st = S_DIVERGED
                break
            if increment_norm(dp, NP) < tolerance:
                st = S_CONVERGED
                break
        iterations[i] = it
        if st == S_CONVERGED and not (last_zncc >= min_zncc):
            st = S_LOW_ZNCC
        status[i] = st
        zncc[i] = last_zncc
        if st == S_CONVERGED:
            for k in range(NP):
                p_out[k, i] = p[k]

    kernel.__qualname__ = f"icgn_kernel_{nparam}p_order{order}"
    return cuda.jit(**_kernel_options(max_registers))(kernel)
