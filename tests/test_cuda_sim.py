"""The CUDA backend without a GPU: its kernels under numba-cuda's simulator against the CPU kernels, and the
choice of backend (``Settings.backend``) on a machine without CUDA.

The simulator has to be switched on before ``numba.cuda`` is first imported, while the rest of the suite
uses numba normally in this process; so every simulated run happens in one subprocess
(``tests/_cuda_sim_worker.py``, ``NUMBA_ENABLE_CUDASIM=1``) fed with inputs made here, and the
comparisons happen here, against the CPU kernels run in this process. Inputs are tiny (40-48 px images,
11 px subsets, a handful of points, 3-4 threads a block): the simulator runs the kernels as Python.
"""

from __future__ import annotations

import logging
import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import dic
from dic import gpu
from dic.correlate import _scale, kernel_options
from dic.image import Prepared
from dic.kernels.bspline import interpolate, interpolate_cubic, interpolate_quintic
from dic.kernels.icgn import Images, icgn
from dic.status import UNIQUENESS, Status
from synthetic import speckle as sy

ROOT = Path(__file__).resolve().parents[1]
WORKER = Path(__file__).with_name("_cuda_sim_worker.py")
SIZE = (40, 40)
SUBSET = 11


# ----------------------------------------------------------------------------------------------- inputs
def _pair(seed=3, nan_patch=False, striped_patch=False):
    field = sy.Affine(A=((0.02, 0.01), (-0.01, -0.015)), t=(0.6, -0.4), center=(20.0, 20.0))
    ref, de, _ = sy.image_pair(SIZE, field, noise=0.5, seed=seed)
    ref = ref.astype(np.float64)
    de = de.astype(np.float64)
    if striped_patch:  # texture along x only around (30, 10): a singular Hessian, ILL_CONDITIONED
        ref[:30, 22:] = 100.0 + 40.0 * np.sin(np.arange(22, SIZE[1]))[None, :]
    if nan_patch:  # missing pixels under the warped subset of (10, 30): NAN_INPUT
        de[28:31, 8:11] = np.nan
    return field, ref, de


POINTS = np.array(
    [[14, 14], [20, 20], [26, 15], [15, 26], [25, 25], [20, 12], [2, 3], [37, 20]], dtype=np.float64
)


def _kernel_args(shape, interpolation, *, mask=None, points=POINTS, start_error=0.0, seed=3, **kw):
    """Arguments of ``icgn`` for one case, built as dic.correlate builds them (``kernel_options`` of the
    case's settings, some overridden by ``kw``), starts at the rounded truth."""
    s = dic.Settings(subset=SUBSET, shape=shape, interpolation=interpolation)
    field, ref, de = _pair(
        seed, nan_patch=kw.pop("nan_patch", False), striped_patch=kw.pop("striped_patch", False)
    )
    rp, dp = Prepared(ref, s.order), Prepared(de, s.order)
    valid = rp.finite if mask is None else rp.finite & mask
    centers = np.rint(points).astype(np.int64)
    true = field.displacement(centers.astype(np.float64))
    vi = 3 if s.n_params == 6 else 6
    p_px = np.zeros((len(centers), s.n_params))
    p_px[:, 0] = np.round(true[:, 0]) + start_error
    p_px[:, vi] = np.round(true[:, 1])
    p0 = np.ascontiguousarray(p_px * _scale(s.n_params, s.half))
    opts = kernel_options(s)._replace(min_valid=60, max_shift=2.0)
    opts = type(opts).make(**{**opts._asdict(), **kw})
    return Images(*rp.gradients, valid.astype(np.uint8), dp.coef, dp.bad), centers, p0, opts


def _kernel_cases() -> list[tuple[str, tuple, int]]:
    """(name, icgn arguments, threads per block)."""
    half_mask = np.ones(SIZE, bool)
    half_mask[:, 28:] = False  # (37, 20) keeps too few pixels; (26, 15), (25, 25) lose some
    sorted_pts = POINTS[np.lexsort((POINTS[:, 0], POINTS[:, 1]))]
    cases = [
        (f"{shape} {interp}", _kernel_args(shape, interp), 4)
        for shape in ("affine", "quadratic")
        for interp in ("bicubic", "quintic")
    ]
    cases += [
        (
            "mask, sorted points, 3 threads a block",
            _kernel_args("affine", "bicubic", mask=half_mask, points=sorted_pts),
            3,
        ),
        (
            "striped patch, NaN pixels",
            _kernel_args(
                "affine",
                "bicubic",
                nan_patch=True,
                striped_patch=True,
                points=np.array([[30.0, 10.0], [10.0, 30.0], [12.0, 16.0]]),
            ),
            4,
        ),
        ("2 iterations", _kernel_args("affine", "bicubic", max_iterations=2), 4),
        ("strict ZNCC", _kernel_args("affine", "quintic", min_zncc=0.999999), 4),
        (
            "start 3 px off, small shift",
            _kernel_args("quadratic", "bicubic", start_error=3.0, max_shift=0.1),
            4,
        ),
    ]
    return cases


def _probe_inputs():
    rng = np.random.default_rng(5)
    out = []
    for order in (3, 5):
        _, ref, _ = _pair()
        c = Prepared(ref, order).coef
        xs = rng.uniform(0.0, SIZE[1] - 1.0, 24)
        ys = rng.uniform(0.0, SIZE[0] - 1.0, 24)
        out.append((c, xs, ys, order))
    return out


def _correlate_inputs():
    field = sy.Affine(A=((0.02, 0.01), (-0.01, -0.015)), t=(1.6, -0.9), center=(24.0, 24.0))
    ref, de, _ = sy.image_pair((48, 48), field, noise=0.5, seed=4)
    pts = sy.grid_points((48, 48), step=7, margin=10)
    return [
        (ref, de, pts, {"subset": SUBSET, "search_radius": 4}),
        (
            ref,
            de,
            pts[:5],
            {"subset": SUBSET, "search_radius": 4, "shape": "quadratic", "interpolation": "quintic"},
        ),
    ]


# ------------------------------------------------------------------------------------------ the simulator
@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    """CPU results computed here, then the same inputs through the CUDA code under the simulator."""
    pytest.importorskip("numba.cuda")
    cases = _kernel_cases()
    probes = _probe_inputs()
    corr = _correlate_inputs()
    cpu = {
        "kernels": [icgn(*args) for _, args, _ in cases],  # compiles (or loads) the CPU kernels first
        "probes": [_cpu_probe(*p) for p in probes],
        "correlate": [dic.correlate(r, d, p, settings=dic.Settings(**kw)) for r, d, p, kw in corr],
    }
    d = tmp_path_factory.mktemp("cudasim")
    job, out = d / "job.pkl", d / "out.pkl"
    with open(job, "wb") as f:
        pickle.dump(
            {"kernels": [{"args": a, "block": b} for _, a, b in cases], "probes": probes, "correlate": corr},
            f,
        )
    env = dict(os.environ, NUMBA_ENABLE_CUDASIM="1", PYTHONPATH=str(ROOT))
    proc = subprocess.run(
        [sys.executable, str(WORKER), str(job), str(out)],
        env=env,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, f"simulator worker failed:\n{proc.stdout}\n{proc.stderr[-4000:]}"
    with open(out, "rb") as f:
        sim = pickle.load(f)
    return cases, cpu, sim


def _cpu_probe(c, xs, ys, order):
    w = np.empty((4, 6))
    return np.array(
        [
            [interpolate_cubic(c, x, y) for x, y in zip(xs, ys, strict=True)],
            [interpolate_quintic(c, x, y, w[0], w[1]) for x, y in zip(xs, ys, strict=True)],
            [interpolate(c, x, y, order, w[0], w[1], w[2], w[3]) for x, y in zip(xs, ys, strict=True)],
        ]
    )


def test_worker_ran_on_the_simulator(simulated):
    _, _, sim = simulated
    assert sim["simulator"] and sim["available"] and sim["backend"] == "cuda"


def test_bspline_device_functions_equal_the_cpu_ones(simulated):
    _, cpu, sim = simulated
    for want, got in zip(cpu["probes"], sim["probes"], strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-11)


def test_cuda_kernel_matches_the_cpu_kernel(simulated):
    cases, cpu, sim = simulated
    seen = set()
    for (name, _, _), (pc, sc, zc, ic), (pg, sg, zg, ig) in zip(
        cases, cpu["kernels"], sim["kernels"], strict=True
    ):
        seen.update(int(x) for x in sc)
        np.testing.assert_array_equal(sg, sc, err_msg=f"{name}: status")
        np.testing.assert_array_equal(ig, ic, err_msg=f"{name}: iterations")
        assert pg.shape == pc.shape and sg.dtype == sc.dtype and ig.dtype == ic.dtype, name
        np.testing.assert_array_equal(np.isnan(pg), np.isnan(pc), err_msg=f"{name}: NaN pattern")
        np.testing.assert_allclose(pg, pc, rtol=1e-9, atol=1e-12, equal_nan=True, err_msg=f"{name}: p")
        np.testing.assert_allclose(zg, zc, rtol=0, atol=1e-10, equal_nan=True, err_msg=f"{name}: zncc")
    # the cases exercise every status the kernel can give (the uniqueness checks come after it)
    assert seen == {int(s) for s in Status if s != Status.NOT_COMPUTED and s not in UNIQUENESS}, sorted(seen)


def test_correlate_on_the_cuda_backend_matches_the_cpu(simulated):
    _, cpu, sim = simulated
    for rc, rg in zip(cpu["correlate"], sim["correlate"], strict=True):
        np.testing.assert_array_equal(rg["status"], rc.status)
        assert rc.converged.sum() >= len(rc.status) - 1
        for key, want in (("u", rc.u), ("v", rc.v), ("grad", rc.grad), ("zncc", rc.zncc)):
            np.testing.assert_allclose(rg[key], want, rtol=0, atol=1e-9, equal_nan=True, err_msg=key)


# ------------------------------------------------------------------------------------- choosing a backend
def test_backend_setting_is_validated():
    assert dic.Settings().backend == "cpu"
    for b in ("cpu", "cuda", "auto"):
        assert dic.Settings.from_dict(dic.Settings(backend=b).to_dict()).backend == b
    with pytest.raises(ValueError, match="backend"):
        dic.Settings(backend="gpu")


def test_import_dic_and_cpu_backend_do_not_import_numba_cuda():
    code = (
        "import sys, numpy as np, dic\n"
        "img = (np.random.default_rng(0).random((48, 48)) * 200).astype(np.uint8)\n"
        "dic.correlate(img, img, [[24.0, 24.0]], settings=dic.Settings(subset=11, backend='cpu'))\n"
        "assert 'numba.cuda' not in sys.modules, 'numba.cuda imported'\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]


def _tiny_pair():
    field = sy.Affine(A=((0.01, 0.0), (0.0, -0.01)), t=(1.2, 0.7), center=(24.0, 24.0))
    ref, de, _ = sy.image_pair((48, 48), field, noise=0.5, seed=9)
    return ref, de, sy.grid_points((48, 48), step=8, margin=12)


def test_auto_falls_back_to_the_cpu_with_one_log_line(monkeypatch, caplog):
    if gpu.cuda_available():
        pytest.skip("a CUDA GPU (or the simulator) is available here: 'auto' uses it")
    monkeypatch.setattr(gpu, "_fallback_logged", False)
    ref, de, pts = _tiny_pair()
    want = dic.correlate(ref, de, pts, settings=dic.Settings(subset=11, search_radius=4))
    s = dic.Settings(subset=11, search_radius=4, backend="auto")
    with caplog.at_level(logging.INFO, logger="dic"):
        r1 = dic.correlate(ref, de, pts, settings=s)
        r2 = dic.correlate(ref, de, pts, settings=s)
    lines = [rec for rec in caplog.records if "backend" in rec.getMessage()]
    assert len(lines) == 1, [rec.getMessage() for rec in lines]
    assert lines[0].name == "dic" and lines[0].levelno == logging.INFO
    assert "CPU" in lines[0].getMessage() and "auto" in lines[0].getMessage()
    for r in (r1, r2):
        np.testing.assert_array_equal(r.u, want.u)
        np.testing.assert_array_equal(r.status, want.status)


def test_cuda_backend_without_a_gpu_raises_naming_the_setting():
    if gpu.cuda_available():
        pytest.skip("a CUDA GPU (or the simulator) is available here")
    ref, de, pts = _tiny_pair()
    with pytest.raises(RuntimeError, match=r"Settings\.backend='cuda'"):
        dic.correlate(ref, de, pts, settings=dic.Settings(subset=11, backend="cuda"))


def test_scalar_math_is_compiled_from_one_source_per_target():
    """The CUDA twin of a scalar function calls the CUDA twins of its callees, never CPU code."""
    pytest.importorskip("numba.cuda")
    from dic.kernels import bspline
    from dic.kernels.targets import cuda_device, is_scalar, python_source

    assert is_scalar(bspline.interpolate) and not is_scalar(icgn)
    dev = cuda_device(bspline.interpolate)
    assert dev is cuda_device(bspline.interpolate)  # memoised
    src = python_source(bspline.interpolate)
    assert dev.py_func.__code__ is src.__code__  # the same compiled source
    assert dev.py_func.__globals__["weights"] is cuda_device(bspline.weights)
    assert cuda_device(bspline.weights).py_func.__globals__["cubic_weights"] is cuda_device(
        bspline.cubic_weights
    )
    assert bspline.weights is not cuda_device(bspline.weights)  # the CPU binding is untouched
