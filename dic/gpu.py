"""Host side of the CUDA backend: which backend runs, device copies of the images, transfers, launches.

The kernel itself is :mod:`dic.kernels.cuda_icgn` (a pure function of device arrays and scalars); this
module decides whether it runs (:func:`resolve_backend`), keeps the images the kernel reads on the GPU
for as long as their :class:`dic.image.Prepared` lives (:func:`device_images`: a sequence uploads each
frame once, however many correlations use it), and wraps the launch in :func:`icgn`, which takes the
packed arguments of :func:`dic.kernels.icgn.icgn` (:class:`~dic.kernels.icgn.Images`, centres, starts,
:class:`~dic.kernels.icgn.IcgnOptions`) and returns its outputs.

``numba.cuda`` is imported lazily, on the first call that needs it: ``import dic`` works without
numba-cuda, without a CUDA driver and without a GPU, and the CPU backend never touches CUDA. Under the
CUDA simulator (``NUMBA_ENABLE_CUDASIM=1`` set before numba.cuda is first imported) the simulator counts
as a GPU: the same code runs as Python, which is how the tests check the kernel without a GPU.
"""

from __future__ import annotations

import functools
import logging
import time
import weakref

import numpy as np

from dic.kernels.icgn import IcgnOptions, Images
from dic.settings import BACKENDS

__all__ = [
    "BLOCK",
    "BACKENDS",
    "cuda_available",
    "cuda_unavailable_reason",
    "resolve_backend",
    "device_images",
    "icgn",
]

log = logging.getLogger("dic")

#: threads per block of the IC-GN launch (one thread per point): a multiple of the warp size, small
#: enough that the register-heavy float64 kernel keeps several blocks resident per multiprocessor
BLOCK = 128

_fallback_logged = False


def _cuda():
    """``numba.cuda``, imported on first use."""
    from numba import cuda

    return cuda


@functools.cache
def cuda_unavailable_reason() -> str | None:
    """Why the CUDA backend cannot run here, or None when it can (a GPU, or the simulator); asked once per
    process (``correlate`` and every frame of a sequence call it)."""
    try:
        cuda = _cuda()
    except ImportError as e:
        return f"numba-cuda is not installed ({e}); pip install numba-cuda"
    except Exception as e:  # an incompatible numba-cuda fails on import in other ways
        return f"numba.cuda cannot be imported: {type(e).__name__}: {e}"
    try:
        if cuda.is_available():
            return None
    except Exception as e:  # a broken driver install raises rather than answering False
        return f"numba.cuda.is_available() failed: {e}"
    return "numba.cuda.is_available() is False: no CUDA driver or no GPU on this machine"


def cuda_available() -> bool:
    """Whether the CUDA backend can run: numba-cuda with a driver and a GPU, or its simulator."""
    return cuda_unavailable_reason() is None


def resolve_backend(backend: str) -> str:
    """The backend that runs for ``Settings.backend``: ``"cpu"`` or ``"cuda"``.

    ``"cpu"`` never imports numba.cuda. ``"cuda"`` without a usable GPU raises RuntimeError naming the
    setting. ``"auto"`` takes the GPU when there is one and otherwise the CPU, saying so in one log line
    (logger ``"dic"``, INFO) the first time in the process.
    """
    global _fallback_logged
    if backend == "cpu":
        return "cpu"
    if backend not in BACKENDS:
        raise ValueError(f"Settings.backend={backend!r}: must be one of {BACKENDS}")
    why = cuda_unavailable_reason()
    if why is None:
        return "cuda"
    if backend == "cuda":
        raise RuntimeError(
            f"Settings.backend='cuda' but CUDA cannot run: {why}. Use backend='cpu' or 'auto'."
        )
    if not _fallback_logged:
        _fallback_logged = True
        log.info("Settings.backend='auto': running on the CPU (%s)", why)
    return "cpu"


# ------------------------------------------------------------------------------------------ device arrays
#: Prepared image -> its device arrays; entries go when the Prepared is garbage-collected
_UPLOADED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _upload_once(prepared, key: str, make):
    per = _UPLOADED.setdefault(prepared, {})
    if key not in per:
        per[key] = make()
    return per[key]


def device_images(reference, deformed, ref_valid: np.ndarray, *, timings: dict | None = None) -> Images:
    """The :class:`~dic.kernels.icgn.Images` the IC-GN kernel reads, on the GPU.

    Reference values and gradients, and the deformed image's B-spline coefficients and bad-pixel map, are
    uploaded once per :class:`dic.image.Prepared` and shared by every correlation that uses it; only the
    reference's valid map (it depends on the mask of each call) is uploaded per call. ``timings``, when
    given, gets ``upload`` (seconds this call spent copying to the GPU; 0 for arrays already there).
    """
    cuda = _cuda()
    t = time.perf_counter()
    ref_f, ref_gx, ref_gy = _upload_once(
        reference, "gradients", lambda: tuple(cuda.to_device(a) for a in reference.gradients)
    )
    images = Images(
        ref_f=ref_f,
        ref_gx=ref_gx,
        ref_gy=ref_gy,
        ref_valid=cuda.to_device(np.ascontiguousarray(ref_valid, dtype=np.uint8)),
        def_coef=_upload_once(deformed, "coef", lambda: cuda.to_device(deformed.coef)),
        def_bad=_upload_once(deformed, "bad", lambda: cuda.to_device(deformed.bad)),
    )
    cuda.synchronize()
    if timings is not None:
        timings["upload"] = timings.get("upload", 0.0) + time.perf_counter() - t
    return images


#: dtype of each image array the kernel reads
_IMAGE_DTYPES = {"ref_valid": np.uint8, "def_bad": np.uint8}


def _on_device(cuda, images: Images) -> Images:
    """``images`` with every numpy array copied to the GPU (device arrays are kept as they are)."""
    return Images(
        *(
            cuda.to_device(np.ascontiguousarray(a, dtype=_IMAGE_DTYPES.get(name, np.float64)))
            if isinstance(a, np.ndarray)
            else a
            for name, a in zip(Images._fields, images, strict=True)
        )
    )


def icgn(
    images: Images,
    centers: np.ndarray,
    p0: np.ndarray,
    opts: IcgnOptions,
    *,
    block: int = BLOCK,
    max_registers: int | None = None,
    timings: dict | None = None,
):
    """:func:`dic.kernels.icgn.icgn` on the GPU: the same arguments and the same outputs.

    The arrays of ``images`` may be numpy arrays (copied to the GPU for this call) or device arrays
    (:func:`device_images`, reused). ``centers`` ``(N, 2)`` and ``p0`` ``(N, nparam)`` are host arrays;
    they are transposed (so that consecutive threads read consecutive addresses) and, when the points are
    not already in row-major order, sorted by ``(y, x)`` for the launch (so that the threads of a warp
    read overlapping subsets), and the outputs are put back in the caller's order.

    Parameters
    ----------
    block : int
        Threads per block.
    max_registers : int, optional
        Register cap per thread of the kernel variant (see :func:`dic.kernels.cuda_icgn.icgn_kernel`).
    timings : dict, optional
        Filled with seconds: ``upload`` (points and starts, plus any numpy image argument), ``kernel``
        (the launch, synchronised; includes compilation on the first call of a kernel variant),
        ``download``.

    Returns
    -------
    p : ndarray (N, nparam) float64, status : (N,) int8, zncc : (N,) float64, iterations : (N,) int32
    """
    from dic.kernels.cuda_icgn import Outputs, icgn_kernel

    cuda = _cuda()
    centers = np.asarray(centers, dtype=np.int64)
    p0 = np.asarray(p0, dtype=np.float64)
    n, nparam = p0.shape
    kernel = icgn_kernel(int(nparam), int(opts.order), max_registers)  # validates the combination
    if n == 0:
        return (
            np.empty((0, nparam)),
            np.empty(0, np.int8),
            np.empty(0),
            np.empty(0, np.int32),
        )
    if block < 1:
        raise ValueError(f"block must be >= 1, got {block}")
    t0 = time.perf_counter()
    key = centers[:, 1] * (int(centers[:, 0].max()) + 1) + centers[:, 0]
    perm = None if n < 2 or bool(np.all(key[1:] >= key[:-1])) else np.argsort(key, kind="stable")
    c_t = centers.T if perm is None else centers[perm].T
    p_t = p0.T if perm is None else p0[perm].T
    d_images = _on_device(cuda, images)
    d_c = cuda.to_device(np.ascontiguousarray(c_t))
    d_p0 = cuda.to_device(np.ascontiguousarray(p_t))
    out = Outputs(
        p=cuda.device_array((nparam, n), dtype=np.float64),
        status=cuda.device_array(n, dtype=np.int8),
        zncc=cuda.device_array(n, dtype=np.float64),
        iterations=cuda.device_array(n, dtype=np.int32),
    )
    cuda.synchronize()
    t1 = time.perf_counter()
    grid = (n + block - 1) // block
    kernel[grid, block](d_images, d_c, d_p0, opts, out)
    cuda.synchronize()
    t2 = time.perf_counter()
    p = np.ascontiguousarray(out.p.copy_to_host().T)
    status = out.status.copy_to_host()
    zncc = out.zncc.copy_to_host()
    iterations = out.iterations.copy_to_host()
    if perm is not None:
        inv = np.empty_like(perm)
        inv[perm] = np.arange(n)
        p, status, zncc, iterations = p[inv], status[inv], zncc[inv], iterations[inv]
    t3 = time.perf_counter()
    if timings is not None:
        timings["upload"] = timings.get("upload", 0.0) + (t1 - t0)
        timings["kernel"] = timings.get("kernel", 0.0) + (t2 - t1)
        timings["download"] = timings.get("download", 0.0) + (t3 - t2)
    return p, status, zncc, iterations
