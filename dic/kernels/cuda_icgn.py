"""CUDA twin of :func:`dic.kernels.icgn.icgn`: IC-GN with the ZNSSD criterion, one GPU thread per point.

Same packed inputs (:class:`~dic.kernels.icgn.Images`, centres, starts,
:class:`~dic.kernels.icgn.IcgnOptions`), same statuses and the same warp parameters as the CPU kernel (to
rounding): the whole per-point algorithm, :func:`dic.kernels.icgn.refine_point`, and the scalar math it
calls are not re-written here but compiled from the CPU kernel's own sources
(:mod:`dic.kernels.targets`). What this module adds is the GPU side of the launch:

* **Compile-time sizes.** Kernels are specialised by :func:`icgn_kernel` on the number of parameters
  (6 or 12) and the B-spline order (3 or 5); the thread-local workspaces (``cuda.local.array``) have
  exactly the size that case needs, and the fixed-size loops of the inlined device functions unroll.
* **No gathered subset.** Each thread reads its subset's reference values and gradients in place
  (neighbouring threads hold neighbouring points, so the reads overlap and hit L1/L2): a point's
  workspace does not grow with the subset.
* **Structure of arrays.** Per-point inputs and outputs are transposed, ``centers`` ``(2, N)`` and the
  warps ``(nparam, N)``, so that the threads of a warp read and write consecutive addresses.

Kernel arguments are namedtuples of device arrays and scalars, which numba-cuda passes to kernels as it
passes their members ("Kernel Arguments" in the numba-cuda reference: tuples and tuple subclasses such as
namedtuple, nested or holding arrays; numba PR #6343).

Importing this module imports ``numba.cuda``; :mod:`dic.gpu` imports it only when the CUDA backend is
used.
"""

from __future__ import annotations

import inspect
from functools import cache
from typing import NamedTuple

from numba import cuda, float64

from dic.kernels import icgn as _cpu
from dic.kernels import status as S
from dic.kernels.targets import cuda_device

__all__ = ["icgn_kernel", "Outputs", "SUPPORTED_PARAMS", "SUPPORTED_ORDERS"]

#: warp parameter counts (affine, quadratic) and B-spline orders (cubic, quintic) the kernel handles
SUPPORTED_PARAMS = (6, 12)
SUPPORTED_ORDERS = (3, 5)
NAN = float("nan")


class Outputs(NamedTuple):
    """What the CUDA kernel writes, one entry per point (every entry of every point is written)."""

    p: object  #: (nparam, N) float64: final warps, normalised units, NaN unless converged
    status: object  #: (N,) int8
    zncc: object  #: (N,) float64
    iterations: object  #: (N,) int32


# the per-point algorithm, compiled from the CPU kernel's source as a device function
refine_point = cuda_device(_cpu.refine_point)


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

    ``max_registers`` (None: the compiler's choice) limits the registers per thread;
    ``bench/bench_gpu.py`` measures caps of 128 and 96 against no cap (the float64 kernels are
    register-heavy: each thread has 16 independent coefficient loads per pixel to hide L1 latency with).

    Launch with one thread per point, ``kernel[blocks, threads](images, centers, p0, opts, out)``: the
    arguments of :func:`dic.kernels.icgn.icgn` except for the transposed per-point arrays, ``centers``
    ``(2, N)`` int64 and ``p0`` ``(nparam, N)`` float64, followed by the :class:`Outputs` to fill.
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
    ORDER = order
    ROWS = _cpu.VEC_ROWS
    P, P0 = _cpu.V_P, _cpu.V_P0

    def kernel(images, centers, p0, opts, out):
        i = cuda.grid(1)
        if i >= centers.shape[1]:
            return
        vec = cuda.local.array((ROWS, NP), float64)
        H = cuda.local.array((NP, NP), float64)
        Hinv = cuda.local.array((NP, NP), float64)
        work = cuda.local.array((NP, NP2), float64)
        W = cuda.local.array((4, NW, NW), float64)
        wwork = cuda.local.array((NW, NW2), float64)
        wxy = cuda.local.array((3, 6), float64)
        for k in range(NP):
            vec[P, k] = p0[k, i]
            vec[P0, k] = p0[k, i]
        st, z, it = refine_point(images, opts, centers[0, i], centers[1, i], NP, ORDER, vec, H, Hinv, work, W,
                                 wwork, wxy)
        out.status[i] = st
        out.zncc[i] = z
        out.iterations[i] = it
        for k in range(NP):
            out.p[k, i] = vec[P, k] if st == S.CONVERGED else NAN

    kernel.__qualname__ = f"icgn_kernel_{nparam}p_order{order}"
    return cuda.jit(**_kernel_options(max_registers))(kernel)
