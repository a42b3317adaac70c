"""Scalar functions written once and compiled for two targets: the CPU (numba) and CUDA (numba-cuda).

The IC-GN kernels of both backends share their scalar math (B-spline weights and interpolation, warp
matrices, steepest-descent rows, small matrix inversion): one Python source, so that a fix or a change
reaches both and the twins cannot drift apart. :func:`scalar` decorates such a function:

* the name is bound to the CPU version, ``njit(inline="always", cache=True)``, which the CPU kernels
  call as usual (numba inlines it at the IR level, so the CPU kernels are compiled exactly as before);
* :func:`cuda_device` builds the CUDA version on demand, ``cuda.jit(device=True)``, from the same
  Python function. A scalar function that calls other scalar functions names them as module globals,
  which at run time are the CPU dispatchers; the CUDA version is compiled from a copy of the function
  whose globals map each such callee to *its* CUDA version (recursively), so each target gets the right
  callees. Under the CUDA simulator (``NUMBA_ENABLE_CUDASIM=1``) the same substitution makes the whole
  call tree run as plain Python, never as CPU machine code.

Rules for scalar functions: take only scalars and preallocated arrays (the CUDA kernels pass
``cuda.local.array`` workspaces), allocate nothing, use no Python objects, and call only ``math``,
builtins the two targets share (``abs``, ``int``, ``range``) and other scalar functions.

``numba.cuda`` is imported only inside :func:`cuda_device`: importing this module (and :mod:`dic`) works
without numba-cuda or a CUDA driver.
"""

from __future__ import annotations

import inspect
import types

from numba import njit

__all__ = ["scalar", "cuda_device", "is_scalar", "python_source"]

#: id of each CPU dispatcher made by :func:`scalar` -> (dispatcher, the plain Python function)
_REGISTRY: dict[int, tuple[object, types.FunctionType]] = {}
#: id of a plain Python function -> its CUDA device function (built once per process)
_CUDA: dict[int, object] = {}


def scalar(fn: types.FunctionType | None = None, *, inline: bool = True):
    """Decorator: compile ``fn`` for the CPU (inlined into its callers unless ``inline=False``) and register
    it for CUDA. ``@scalar`` or ``@scalar(inline=False)``.

    Returns the CPU dispatcher, so that CPU kernels call the function by its name as usual. A function
    called once per point or per iteration need not be inlined (LLVM calls it; the same bits): keeping
    it out of a ``parallel=True`` kernel's IR keeps that kernel's compilation short.
    """
    if fn is None:
        return lambda f: scalar(f, inline=inline)
    cpu = njit(inline="always", cache=True)(fn) if inline else njit(cache=True)(fn)
    _REGISTRY[id(cpu)] = (cpu, fn)
    return cpu


def is_scalar(obj) -> bool:
    """Whether ``obj`` is a CPU dispatcher made by :func:`scalar`."""
    return id(obj) in _REGISTRY and _REGISTRY[id(obj)][0] is obj


def python_source(obj) -> types.FunctionType:
    """The plain Python function behind a :func:`scalar` dispatcher (or ``obj`` itself if it is one)."""
    if is_scalar(obj):
        return _REGISTRY[id(obj)][1]
    if isinstance(obj, types.FunctionType):
        return obj
    raise TypeError(f"{obj!r} is neither a scalar function nor a plain Python function")


def _device_options(cuda) -> dict:
    """Options of ``cuda.jit`` for scalar device functions, as far as this numba-cuda (or its simulator)
    knows them: inlined at the NVVM level, so that small workspaces indexed by constants can live in
    registers instead of local memory."""
    try:
        known = set(inspect.signature(cuda.jit).parameters)
    except (TypeError, ValueError):  # pragma: no cover - a jit without a signature
        known = set()
    opts = {"device": True}
    if "forceinline" in known:
        opts["forceinline"] = True
    return opts


def cuda_device(obj):
    """The CUDA device function compiled from the same source as the :func:`scalar` function ``obj``.

    ``obj`` is a scalar function's CPU dispatcher or a plain Python function (a kernel-module helper
    written in the same style). Every global name of its body that refers to a scalar function is
    re-bound to that function's CUDA version in a private copy of the module globals; nothing else
    changes. Results are memoised: one device function per source function and process.
    """
    fn = python_source(obj)
    key = id(fn)
    if key in _CUDA:
        return _CUDA[key]
    from numba import cuda  # lazy: dic imports without numba-cuda or a driver

    glb = dict(fn.__globals__)
    for name in fn.__code__.co_names:
        callee = fn.__globals__.get(name)
        if callee is not None and is_scalar(callee):
            glb[name] = cuda_device(callee)
    clone = types.FunctionType(fn.__code__, glb, fn.__name__, fn.__defaults__, fn.__closure__)
    clone.__qualname__ = fn.__qualname__
    clone.__doc__ = fn.__doc__
    clone.__module__ = fn.__module__
    dev = cuda.jit(**_device_options(cuda))(clone)
    _CUDA[key] = dev
    return dev
