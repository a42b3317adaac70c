"""Runs the CUDA code paths under numba-cuda's simulator, for tests/test_cuda_sim.py.

    NUMBA_ENABLE_CUDASIM=1 python tests/_cuda_sim_worker.py JOB.pkl OUT.pkl

The simulator must be chosen before ``numba.cuda`` is first imported, and the rest of the test suite
imports numba normally, so the simulated runs happen in this separate process. ``JOB.pkl`` holds the
inputs made by the test (packed kernel arguments, interpolation probes, image pairs for dic.correlate);
``OUT.pkl`` receives the simulated outputs, which the test compares with the CPU's.
"""

from __future__ import annotations

import os
import pickle
import sys
import time
from pathlib import Path

# The simulator runs every CUDA thread of a block as a Python thread and polls them from the main thread.
# Spread over several cores, those threads hand the GIL back and forth across cores, which made the same
# run 10-20 times slower (80 s instead of 5 s on 2 idle cores); on one core the hand-offs are cheap.
if hasattr(os, "sched_setaffinity"):
    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
from numba import config, cuda, float64  # noqa: E402

import dic  # noqa: E402
from dic import gpu  # noqa: E402
from dic.kernels.bspline import interpolate, interpolate_cubic, interpolate_quintic  # noqa: E402
from dic.kernels.targets import cuda_device  # noqa: E402

_cubic = cuda_device(interpolate_cubic)
_quintic = cuda_device(interpolate_quintic)
_generic = cuda_device(interpolate)


@cuda.jit
def _probe(c, xs, ys, order, out):
    """The three B-spline device functions at points ``(xs, ys)``: rows cubic, quintic, generic."""
    i = cuda.grid(1)
    if i < xs.shape[0]:
        w = cuda.local.array((4, 6), float64)
        out[0, i] = _cubic(c, xs[i], ys[i])
        out[1, i] = _quintic(c, xs[i], ys[i], w[0], w[1])
        out[2, i] = _generic(c, xs[i], ys[i], order, w[0], w[1], w[2], w[3])


def main(job_path: str, out_path: str) -> None:
    with open(job_path, "rb") as f:
        job = pickle.load(f)
    t0 = time.perf_counter()
    out = {
        "simulator": bool(config.ENABLE_CUDASIM),
        "available": gpu.cuda_available(),
        "backend": gpu.resolve_backend("cuda"),
        "kernels": [],
        "probes": [],
        "correlate": [],
    }
    for case in job["kernels"]:
        out["kernels"].append(gpu.icgn(*case["args"], block=case["block"]))
    for c, xs, ys, order in job["probes"]:
        res = np.zeros((3, len(xs)))
        _probe[(len(xs) + 7) // 8, 8](c, xs, ys, order, res)
        out["probes"].append(res)
    for ref, de, pts, kw in job["correlate"]:
        r = dic.correlate(ref, de, pts, settings=dic.Settings(backend="cuda", **kw))
        out["correlate"].append({"u": r.u, "v": r.v, "grad": r.grad, "status": r.status, "zncc": r.zncc})
    out["seconds"] = time.perf_counter() - t0
    with open(out_path, "wb") as f:
        pickle.dump(out, f)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
