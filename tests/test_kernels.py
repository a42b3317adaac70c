"""The fast kernels against slow, obviously correct references (tests/naive.py) and against scipy."""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit
from scipy import ndimage

import dic
from dic import bspline
from dic.fftinit import integer_search
from dic.kernels import icgn as K
from dic.kernels.bspline import interpolate, interpolate_cubic, interpolate_quintic
from dic.status import Status
from synthetic import speckle as sy
from tests import naive


@njit(cache=True)
def _interp_many(c, x, y, order):
    w = np.empty((4, 6))
    out = np.empty(len(x))
    for i in range(len(x)):
        out[i] = interpolate(c, x[i], y[i], order, w[0], w[1], w[2], w[3])
    return out


@njit(cache=True)
def _interp_cubic_many(c, x, y):
    out = np.empty(len(x))
    for i in range(len(x)):
        out[i] = interpolate_cubic(c, x[i], y[i])
    return out


@njit(cache=True)
def _interp_quintic_many(c, x, y):
    w = np.empty((2, 6))
    out = np.empty(len(x))
    for i in range(len(x)):
        out[i] = interpolate_quintic(c, x[i], y[i], w[0], w[1])
    return out


@pytest.mark.parametrize("order", [3, 5])
def test_bspline_interpolation_matches_scipy(order, rng):
    img = ndimage.gaussian_filter(rng.random((37, 53)), 1.5) * 200
    c = bspline.coefficients(img, order)
    x = rng.uniform(0, 52, 500)
    y = rng.uniform(0, 36, 500)
    x[:4] = [0.0, 52.0, 0.0, 52.0]  # the corners too
    y[:4] = [0.0, 0.0, 36.0, 36.0]
    ref = naive.spline_value(c, x, y, order)
    np.testing.assert_allclose(_interp_many(c, x, y, order), ref, rtol=0, atol=1e-9)
    fast = _interp_cubic_many(c, x, y) if order == 3 else _interp_quintic_many(c, x, y)
    np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-9)
    # at the nodes the spline reproduces the image exactly
    jj, ii = np.meshgrid(np.arange(53.0), np.arange(37.0))
    np.testing.assert_allclose(_interp_many(c, jj.ravel(), ii.ravel(), order), img.ravel(), atol=1e-9)


@pytest.mark.parametrize("order", [3, 5])
@pytest.mark.parametrize("shape", [(8, 8), (9, 61), (70, 11), (300, 257)])
@pytest.mark.parametrize("dtype", [np.float64, np.float32, np.uint8, np.uint16, np.int16])
def test_parallel_prefilter_is_scipys_spline_filter(order, shape, dtype, rng):
    img = (rng.random(shape) * 250).astype(dtype)
    c = bspline.coefficients(img, order)
    ref = bspline.coefficients_reference(img, order)
    assert c.shape == ref.shape and c.dtype == np.float64 and c.flags.c_contiguous
    np.testing.assert_allclose(c, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    # the thread-pool and the calling-thread versions are the same function
    from dic.kernels.prefilter import spline_coefficients, spline_coefficients_serial

    a = np.ascontiguousarray(img.astype(np.float64))
    p = bspline._POLES[order]
    np.testing.assert_array_equal(spline_coefficients(a, p, bspline.PAD), spline_coefficients_serial(a, p, bspline.PAD))


@pytest.mark.parametrize("order", [3, 5])
def test_bspline_gradients_match_finite_differences_of_the_spline(order, rng):
    img = ndimage.gaussian_filter(rng.random((30, 41)), 2.0) * 200
    c = bspline.coefficients(img, order)
    f, fx, fy = bspline.gradients(c, order)
    ii, jj = np.mgrid[3:27, 3:38].astype(float)
    h = 1e-5
    dfx = (naive.spline_value(c, jj + h, ii, order) - naive.spline_value(c, jj - h, ii, order)) / (2 * h)
    dfy = (naive.spline_value(c, jj, ii + h, order) - naive.spline_value(c, jj, ii - h, order)) / (2 * h)
    np.testing.assert_allclose(fx[3:27, 3:38], dfx, atol=1e-5)
    np.testing.assert_allclose(fy[3:27, 3:38], dfy, atol=1e-5)
    np.testing.assert_allclose(f, img, atol=1e-9)
    # the parallel node kernel is the separable correlation, to rounding
    for a, b in zip(bspline.gradients(c, order), bspline.gradients_reference(c, order), strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-10)


@njit(cache=True)
def _compose_roundtrip(p, nparam):
    nw = 3 if nparam == 6 else 6
    W = np.empty((nw, nw))
    Wi = np.empty((nw, nw))
    work = np.empty((nw, 2 * nw))
    K.warp_matrix(p, nparam, W)
    ok = K.invert(W, Wi, nw, work)
    q = np.empty(nparam)
    K.params_from_matrix(W, nparam, q)
    return ok, W @ Wi, q


@pytest.mark.parametrize("nparam", [6, 12])
def test_warp_matrices_invert_and_round_trip(nparam, rng):
    p = rng.normal(0, 0.05, nparam)
    ok, eye, q = _compose_roundtrip(p, nparam)
    assert ok
    np.testing.assert_allclose(eye, np.eye(eye.shape[0]), atol=1e-12)
    np.testing.assert_allclose(q, p, atol=1e-15)


@njit(cache=True)
def _warp(p, nparam, xi, eta):
    out = np.empty((len(xi), 2))
    for k in range(len(xi)):
        out[k, 0], out[k, 1] = K.warp_point(p, nparam, xi[k], eta[k])
    return out


def test_quadratic_warp_point_matches_its_matrix(rng):
    p = rng.normal(0, 0.05, 12)
    xi, eta = rng.uniform(-1, 1, 20), rng.uniform(-1, 1, 20)
    ok, _, _ = _compose_roundtrip(p, 12)
    W = np.empty((6, 6))
    K.warp_matrix.py_func(p, 12, W)
    vec = np.stack([xi * xi, xi * eta, eta * eta, xi, eta, np.ones_like(xi)])
    np.testing.assert_allclose(_warp(p, 12, xi, eta), (W @ vec)[3:5].T, atol=1e-14)


def test_fft_search_matches_direct_zncc(rng):
    field = sy.translation(4.3, -2.6)
    ref, de, _ = sy.image_pair((120, 150), field, noise=1.5, seed=21)
    ref, de = ref.astype(float), de.astype(float)
    centers = np.array([[60, 55], [80, 70], [40, 40]])
    disp, peak = integer_search(
        ref, de, centers, np.zeros((3, 2)), half=10, radius=8, ref_valid=np.ones(ref.shape, bool)
    )
    for k, c in enumerate(centers):
        z = naive.zncc_map(ref, de, c, 10, 8)
        iy, ix = np.unravel_index(np.argmax(z), z.shape)
        assert abs(disp[k, 0] - (ix - 8)) <= 0.5 and abs(disp[k, 1] - (iy - 8)) <= 0.5
        assert peak[k] == pytest.approx(z.max(), abs=1e-9)
    np.testing.assert_allclose(disp, np.tile([4.3, -2.6], (3, 1)), atol=0.35)


def test_fft_search_with_a_mask_ignores_masked_pixels():
    field = sy.translation(-3.2, 5.4)
    ref, de, _ = sy.image_pair((120, 150), field, noise=1.0, seed=22)
    ref = ref.astype(float)
    de = de.astype(float)
    valid = np.ones(ref.shape, bool)
    valid[:, :75] = False  # the left half of the subset is garbage in the reference
    ref[:, :75] = 0.0
    disp, _ = integer_search(
        ref, de, np.array([[75, 60]]), np.zeros((1, 2)), half=12, radius=8, ref_valid=valid
    )
    np.testing.assert_allclose(disp[0], [-3.2, 5.4], atol=0.35)


def test_icgn_matches_a_direct_znssd_minimisation():
    field = sy.Affine(A=((0.015, -0.01), (0.008, -0.012)), t=(0.6, -0.35), center=(70.0, 60.0))
    ref, de, _ = sy.image_pair((130, 150), field, noise=0.0, seed=23, bits=None)
    pts = np.array([[70.0, 60.0], [55.0, 75.0], [90.0, 50.0]])
    r = dic.correlate(ref, de, pts, settings=dic.Settings(subset=25, tolerance=1e-6))
    assert r.converged.all()
    for k, c in enumerate(pts.astype(int)):
        pref = naive.znssd_fit(ref, de, c, 12, np.zeros(6))
        np.testing.assert_allclose(r.params[k], pref, atol=2e-4)


def test_status_codes_in_the_kernel_match_the_enum():
    from dic.kernels import status as codes

    in_kernels = {name: value for name, value in vars(codes).items() if name.isupper()}
    assert in_kernels == {s.name: int(s) for s in Status}
    assert [int(s) for s in Status] == list(range(len(Status)))  # stored in files: values never move


def test_quadratic_icgn_matches_a_direct_znssd_minimisation():
    """The 12-parameter warp of the kernel (inverse-compositional, normalised units) against the naive
    forward-additive least-squares fit of the same criterion (tests/naive.py), on a second-order field."""
    B = (((2e-4, -1e-4), (-1e-4, 1.5e-4)), ((-1.2e-4, 0.8e-4), (0.8e-4, 2.5e-4)))
    field = sy.Quadratic(t=(0.45, -0.3), A=((0.012, -0.006), (0.004, -0.01)), B=B, center=(75.0, 65.0))
    ref, de, _ = sy.image_pair((140, 160), field, noise=0.0, seed=24, bits=None)
    pts = np.array([[75.0, 65.0], [60.0, 80.0], [95.0, 52.0]])
    r = dic.correlate(ref, de, pts, settings=dic.Settings(subset=29, shape="quadratic", tolerance=1e-7))
    assert r.converged.all()
    for k, c in enumerate(pts.astype(int)):
        pref = naive.znssd_fit(ref, de, c, 14, np.zeros(12))
        # the fit recovers the field (so the comparison is about the same optimum) ...
        g = field.gradient(c[None].astype(float))[0]
        np.testing.assert_allclose(pref[[1, 2, 7, 8]], g.ravel(), atol=3e-4)
        np.testing.assert_allclose(pref[[3, 4, 5, 9, 10, 11]], np.asarray(B)[[0, 0, 0, 1, 1, 1], [0, 0, 1, 0, 0, 1],
                                                                              [0, 1, 1, 0, 1, 1]], atol=3e-5)
        # ... and the kernel lands on it: displacement and gradients to 1e-4, curvatures to 1e-5
        np.testing.assert_allclose(r.params[k][[0, 1, 2, 6, 7, 8]], pref[[0, 1, 2, 6, 7, 8]], atol=1e-4)
        np.testing.assert_allclose(r.params[k][[3, 4, 5, 9, 10, 11]], pref[[3, 4, 5, 9, 10, 11]], atol=1e-5)


def test_least_squares_strain_kernel_matches_the_naive_fit(rng):
    """dic.strain.least_squares_gradient (cell lists, numba) against one lstsq per point (tests/naive.py), on a
    non-affine field with two regions, failed points and isolated points."""
    from dic.strain import least_squares_gradient

    X = rng.uniform(0, 200, (1500, 2))
    U = np.column_stack([0.01 * X[:, 0] + 2e-4 * X[:, 1] ** 2, -0.02 * X[:, 1] + 1e-4 * X[:, 0] * X[:, 1]])
    U[rng.random(len(X)) < 0.08] = np.nan
    labels = (X[:, 0] + 0.3 * X[:, 1] > 110).astype(int)
    valid = rng.random(len(X)) > 0.05
    X = np.vstack([X, [[400.0, 400.0], [401.0, 400.0]]])  # two points with too few neighbours
    U = np.vstack([U, np.zeros((2, 2))])
    labels, valid = np.concatenate([labels, [0, 0]]), np.concatenate([valid, [True, True]])
    for window in (9.0, 17.5):
        got = least_squares_gradient(X, U, window=window, valid=valid, labels=labels)
        want = naive.plane_fit_gradient(X, U, window=window, valid=valid, labels=labels)
        np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-10, equal_nan=True)
        assert np.isfinite(got[:, 0, 0]).mean() > 0.6 and np.all(np.isnan(got[-2:]))  # most points are fitted


@njit(cache=True)
def _rows(p, nparam, half, dxs, dys):
    row = np.empty(6)
    out = np.empty((len(dys), len(dxs), 2))
    for a in range(len(dys)):
        K.warp_row(p, nparam, dys[a], half, row)
        for b in range(len(dxs)):
            dx = dxs[b]
            out[a, b, 0] = row[0] + dx * (row[1] + dx * row[2])
            out[a, b, 1] = row[3] + dx * (row[4] + dx * row[5])
    return out


@pytest.mark.parametrize("nparam", [6, 12])
def test_row_form_of_the_warp_is_the_point_form(nparam, rng):
    """The kernel warps a subset row by row (warp_row); that is warp_point's map, in pixels."""
    p = rng.normal(0, 0.05, nparam)
    half = 15
    d = np.arange(-half, half + 1, dtype=np.float64)
    got = _rows(p, nparam, half, d, d)
    want = np.array([[np.array(K.warp_point(p, nparam, dx / half, dy / half)) * half for dx in d] for dy in d])
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


@njit(cache=True)
def _deformed_sums(images, centers, p, half, order):
    """``icgn.deformed_sums`` at warps ``p`` (normalised units): status, the three sums and ``sum J g'``."""
    n, nparam = p.shape
    out = np.full((n, 4 + nparam), np.nan)
    vec = np.zeros((K.VEC_ROWS, nparam))
    wxy = np.empty((3, 6))
    for i in range(n):
        _, fm = K.subset_mean(images, centers[i, 0], centers[i, 1], half)
        vec[K.V_P, :] = p[i]
        st, sg, sgg, sfg = K.deformed_sums(images, centers[i, 0], centers[i, 1], half, fm, nparam, order, vec,
                                           wxy[0], wxy[1], wxy[2])
        out[i, 0] = st
        if st == 0:
            out[i, 1:4] = sg, sgg, sfg
            out[i, 4:] = vec[K.V_JG]
    return out


@pytest.mark.parametrize("nparam", [6, 12])
def test_vectorised_rows_of_the_deformed_sums_match_the_pixel_loop_and_scipy(nparam, rng):
    """The deformed-subset sums of the kernel: its vectorised cubic rows (no missing-pixel map), its general
    rows (the same inputs with an all-clear missing-pixel map, which routes every row there) and scipy's spline
    pixel by pixel (tests/naive.py) agree, for warps inside the image, warps leaving it by a fraction of a
    pixel or more (OUT_OF_BOUNDS from both paths) and masked subsets."""
    img = ndimage.gaussian_filter(rng.random((60, 75)), 1.5) * 200
    de = ndimage.gaussian_filter(rng.random((58, 71)), 1.5) * 200  # another size: the deformed window
    coef = bspline.coefficients(de, 3)
    f, gx, gy = bspline.gradients(bspline.coefficients(img, 3), 3)
    valid = np.ones(img.shape, np.uint8)
    valid[40:, 50:] = 0  # masked corner: subsets about (52, 42) are partly masked
    valid[10:13, 20:24] = 0
    half = 7
    centers = np.array([[30, 30], [21, 11], [52, 42], [8, 8], [66, 30], [7, 30], [40, 7]], dtype=np.int64)
    scale = np.ones(nparam)
    vi = nparam // 2
    scale[[0, vi]] = 1.0 / half
    if nparam == 12:
        scale[[3, 4, 5, 9, 10, 11]] = half
    cases = []
    for c in centers:
        for _ in range(3):
            p = rng.normal(0, 0.02, nparam)
            p[[0, vi]] = rng.uniform(-1.5, 1.5, 2)
            if nparam == 12:
                p[[3, 4, 5, 9, 10, 11]] = rng.normal(0, 2e-3, 6)
            cases.append((c, p))
    # the subset about (8, 8) (leftmost pixel x = 1) moved to just outside the left edge (by 1e-9 px and by
    # 0.3 px) and to just inside it (1e-9 px)
    for eps in (1e-9, 0.3, -1e-9):
        p = np.zeros(nparam)
        p[0] = -1.0 - eps
        cases.append((np.array([8, 8]), p))
    c = np.array([c for c, _ in cases], dtype=np.int64)
    p_px = np.array([p for _, p in cases])
    p = p_px * scale
    fast = _deformed_sums(K.Images(f, gx, gy, valid, coef, np.zeros((1, 1), np.uint8)), c, p, half, 3)
    loop = _deformed_sums(K.Images(f, gx, gy, valid, coef, np.zeros(de.shape, np.uint8)), c, p, half, 3)
    np.testing.assert_array_equal(fast[:, 0], loop[:, 0])
    np.testing.assert_allclose(fast, loop, rtol=1e-11, atol=1e-9)
    for k, (cc, pp) in enumerate(cases):
        st, sums = naive.deformed_sums(f, gx, gy, valid, coef, cc, half, pp)
        assert fast[k, 0] == st, (k, cc, pp)
        if st == 0:
            want = np.concatenate([sums[:3], sums[3]])
            np.testing.assert_allclose(fast[k, 1:], want, rtol=1e-9, atol=1e-7 * np.abs(want).max())
    statuses = set(fast[:, 0].astype(int))
    assert statuses == {0, Status.OUT_OF_BOUNDS}, statuses
    assert fast[-3, 0] == Status.OUT_OF_BOUNDS and fast[-2, 0] == Status.OUT_OF_BOUNDS and fast[-1, 0] == 0


@pytest.mark.parametrize("shape", ["affine", "quadratic"])
def test_the_kernel_set_up_once_gives_the_same_bits_as_the_kernel_that_sets_up_each_point(shape, rng):
    """``icgn_setup`` then ``icgn_prepared`` (a sequence's reference set up once, reused frame after frame)
    against ``icgn``: the same warps, statuses, ZNCC and iterations bit for bit, on points that converge
    and on points the set-up stops (masked out, no texture, NaN under the subset) or the iterations stop
    (a start too far off)."""
    from dic.correlate import _Problem, kernel_options
    from dic.image import Prepared

    field = sy.Affine(A=((0.012, -0.008), (0.006, -0.01)), t=(1.4, -0.8), center=(80.0, 70.0))
    ref, de, _ = sy.image_pair((150, 170), field, noise=0.01, seed=41, bits=None)
    ref, de = ref.copy(), de.copy()
    ref[:, 135:] = 100.0 + 40.0 * np.sin(np.arange(135, 170))  # texture along x only: ill-conditioned
    de[100:104, 30:34] = np.nan  # NaN under a warped subset
    mask = np.ones(ref.shape, bool)
    mask[115:150, 90:135] = False  # masked out: too few valid pixels
    s = dic.Settings(subset=21, shape=shape)
    prob = _Problem(Prepared(ref, s.order), Prepared(de, s.order), mask, s)
    c = np.column_stack([rng.integers(12, 124, 300), rng.integers(12, 138, 300)]).astype(np.int64)
    c[:4] = [[150, 40], [32, 102], [120, 130], [100, 140]]
    nparam = s.n_params
    p0 = np.zeros((len(c), nparam))
    vi = 3 if nparam == 6 else 6
    u = field.displacement(c.astype(float))
    p0[:, 0], p0[:, vi] = np.rint(u[:, 0]) / s.half, np.rint(u[:, 1]) / s.half
    p0[-20:, 0] += 9.0 / s.half  # starts far off: some diverge or end elsewhere
    o = kernel_options(s)
    plain = K.icgn(prob.images, c, p0, o)
    st, setup = K.icgn_setup(prob.images, c, o, nparam)
    assert setup.shape == (len(c), K.setup_width(nparam))
    prepared = K.icgn_prepared(prob.images, c, p0, o, st, setup)
    for a, b in zip(plain, prepared, strict=True):
        np.testing.assert_array_equal(a, b)
    assert plain[1][:4].tolist() == [int(x) for x in (Status.ILL_CONDITIONED, Status.NAN_INPUT,
                                                       Status.TOO_FEW_VALID, Status.TOO_FEW_VALID)]
    assert (plain[1] == Status.CONVERGED).mean() > 0.8 and (plain[1][-20:] != Status.CONVERGED).any()
    # the set-up's own stops, where the iterations never start
    assert st.tolist()[:4] == [int(Status.ILL_CONDITIONED), 0, int(Status.TOO_FEW_VALID), int(Status.TOO_FEW_VALID)]
    assert np.all(plain[3][[0, 2, 3]] == 0) and plain[3][1] > 0
