"""A point is converged only if its match is unique (issue 14): false matches, half-textured subsets, holes,
repeating textures, and the measures behind the tests (dic.uniqueness), on every path (FFT start, starts
from neighbours, a caller's init, feature starts, sequences).

Images are rendered analytically (synthetic.speckle); "unrelated" pairs are two independent speckles, where
no displacement exists to be found. 8-bit, 1.5 grey levels of noise unless said otherwise.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

import dic
from dic import uniqueness as uq
from dic.sequence import SequenceCorrelator
from dic.status import Status
from synthetic import speckle as sy

SHAPE = (300, 380)
CENTER = (190.0, 150.0)


def _unrelated(shape=SHAPE, seed=1, noise=1.5):
    ext = (-60, shape[1] + 60, -60, shape[0] + 60)
    a = sy.render(sy.make_speckle(ext, seed=seed), shape, None, noise=noise, seed=seed + 1)
    b = sy.render(sy.make_speckle(ext, seed=seed + 2), shape, None, noise=noise, seed=seed + 3)
    return a, b


@pytest.fixture(scope="module")
def unrelated():
    return _unrelated()


def _assert_nothing(r):
    assert not r.converged.any(), dic.status_counts(r.status)
    assert np.all(np.isnan(r.u)) and np.all(np.isnan(r.zncc)) and np.all(np.isnan(r.grad))


# ---------------------------------------------------------------------------------------- unrelated images
@pytest.mark.parametrize("subset", [7, 9, 11, 15, 21, 31])
def test_unrelated_images_give_no_converged_point(unrelated, subset):
    a, b = unrelated
    pts = sy.grid_points(SHAPE, step=7, margin=16)
    _assert_nothing(dic.correlate(a, b, pts, settings=dic.Settings(subset=subset)))


@pytest.mark.parametrize(
    ("subset", "start", "radius"),
    [(7, "zeros", 16), (11, "random", 16), (31, "zeros", 16), (9, "random", 40), (7, "fft", 40), (31, "fft", 40)],
)
def test_unrelated_images_with_init_or_a_wide_search(unrelated, subset, start, radius):
    a, b = unrelated
    pts = sy.grid_points(SHAPE, step=11, margin=16)
    rng = np.random.default_rng(subset)
    init = {
        "zeros": np.zeros((len(pts), 2)),
        "random": np.column_stack([rng.uniform(-12, 12, (len(pts), 2)), rng.uniform(-0.1, 0.1, (len(pts), 4))]),
        "fft": None,
    }[start]
    s = dic.Settings(subset=subset, search_radius=radius)
    _assert_nothing(dic.correlate(a, b, pts, settings=s, init=init))


def test_unrelated_images_with_feature_start(unrelated):
    a, b = unrelated
    pts = sy.grid_points(SHAPE, step=23, margin=20)
    _assert_nothing(dic.correlate(a, b, pts, settings=dic.Settings(subset=11, feature_start="always")))


def test_unrelated_frames_in_a_sequence(unrelated):
    a, b = unrelated
    pts = sy.grid_points(SHAPE, step=13, margin=20)
    for mode in ("fixed", "auto"):
        frames = list(dic.correlate_sequence([a, b, a], pts, settings=dic.Settings(subset=11), reference=mode))
        _assert_nothing(frames[1])
    # a predicted motion (as the particle pipeline gives) that is wrong: still nothing
    seq = SequenceCorrelator(a, pts, settings=dic.Settings(subset=15))
    rng = np.random.default_rng(3)
    predicted = np.column_stack([rng.uniform(-5, 5, (len(pts), 2)), np.zeros((len(pts), 4))])
    _assert_nothing(seq.step(b, predicted=predicted))


# ---------------------------------------------------------------------------------------- related images
@pytest.mark.parametrize(
    "field",
    [
        sy.translation(0.37, -0.61),
        sy.Affine(A=((0.02, 0.01), (0.0, 0.0)), t=(0.4, -0.3), center=CENTER),
        sy.rotation(5.0, center=CENTER, scale=(0.9, 1.0), t=(1.3, -0.8)),
    ],
    ids=["translation", "affine", "compression-rotation"],
)
def test_related_images_keep_their_points(field):
    ref, de, _ = sy.image_pair(SHAPE, field, noise=1.5, seed=4)
    pts = sy.grid_points(SHAPE, step=9, margin=50)
    true = field.displacement(pts)
    for subset, floor, rms in ((11, 0.95, 0.04), (15, 1.0, 0.02), (31, 1.0, 0.01)):
        r = dic.correlate(ref, de, pts, settings=dic.Settings(subset=subset))
        e = np.hypot(r.u - true[:, 0], r.v - true[:, 1])[r.converged]
        assert r.converged.mean() >= floor, (subset, dic.status_counts(r.status))
        assert np.sqrt(np.mean(e**2)) <= rms, subset


def test_points_near_the_deformed_edge_are_verified_inside_it():
    """45 % tension: points whose own 15 px subset stays inside the deformed image but whose larger
    verification subset, centred, would leave it. The verification subset is shifted inward (still holding
    the point's subset): before, 8 such points came back AMBIGUOUS."""
    shape, c = (300, 380), (190.0, 150.0)
    field = sy.rotation(10.0, center=c, scale=(1.45, 1.0))
    ref, de, _ = sy.image_pair(shape, field, noise=1.5, seed=4)
    pts = sy.grid_points(shape, step=7, margin=50)
    X = pts + field.displacement(pts)
    # the deformed 15 px subset's half-extent along x is about 7 * (1.45 cos 10 + sin 10) = 11.2 px; along y
    # about 7 * (1.45 sin 10 + cos 10) = 8.7 px (plus 2 px of interpolation support)
    gap_x = np.minimum(X[:, 0], shape[1] - 1 - X[:, 0]) - 13.2
    gap_y = np.minimum(X[:, 1], shape[0] - 1 - X[:, 1]) - 10.7
    near = (np.minimum(gap_x, gap_y) >= 1.0) & (np.minimum(gap_x, gap_y) < 6.0)
    assert near.sum() >= 20
    true = field.displacement(pts[near])
    r = dic.correlate(ref, de, pts[near], settings=dic.Settings(subset=15))
    assert r.converged.all(), dic.status_counts(r.status)
    assert np.all(np.hypot(r.u - true[:, 0], r.v - true[:, 1]) <= 0.1)


# ------------------------------------------------------------------------------------ half-textured pair
@pytest.fixture(scope="module")
def half_textured():
    """Speckle on the material left of X = 200, blank (background plus noise) right of it, under 45 %
    tension along x and a 10 degree rotation in one step."""
    shape, c = (360, 440), (220.0, 180.0)
    field = sy.rotation(10.0, center=c, scale=(1.45, 1.0))
    full = sy.make_speckle((-200, 640, -200, 560), seed=21)
    speckle = full.select(full.centers[:, 0] < 200.0)
    ref = sy.render(speckle, shape, None, noise=1.5, seed=1)
    de = sy.render(speckle, shape, field, noise=1.5, seed=2)
    return ref, de, field, sy.grid_points(shape, step=8, margin=20)


@pytest.mark.parametrize("start", ["default", "zeros", "rotation only"])
def test_half_textured_subsets_are_never_wrong(half_textured, start):
    ref, de, field, pts = half_textured
    init = {
        "default": None,
        "zeros": np.zeros((len(pts), 2)),
        "rotation only": sy.rotation(10.0, center=(220.0, 180.0)).displacement(pts),
    }[start]
    true = field.displacement(pts)
    for subset in (15, 31):
        r = dic.correlate(ref, de, pts, settings=dic.Settings(subset=subset), init=init)
        e = np.hypot(r.u - true[:, 0], r.v - true[:, 1])
        ok = r.converged
        assert np.all(e[ok] <= 0.1), (subset, np.sort(e[ok])[-5:])
        # the textured part away from the edge of the texture and of the image keeps today's accuracy and
        # coverage (today: 98 % at 15 px, 91 % at 31 px, RMS 0.015 and 0.005 px)
        X = pts + true
        m = 2 * subset
        inner = (pts[:, 0] < 200 - m) & (X[:, 0] > m) & (X[:, 0] < 440 - m) & (X[:, 1] > m) & (X[:, 1] < 360 - m)
        assert r.converged[inner].mean() >= 0.9, (subset, dic.status_counts(r.status[inner]))
        assert np.sqrt(np.mean(e[inner & ok] ** 2)) <= (0.02 if subset == 15 else 0.008)
        # subsets straddling the edge of the texture: flagged, not guessed
        straddle = np.abs(pts[:, 0] - 203) < 4
        assert not r.converged[straddle].any() or np.all(e[straddle & ok] <= 0.1)
    assert np.any(r.status == Status.ONE_SIDED)


@pytest.mark.parametrize("seed", [21, 23])
def test_subsets_across_the_edge_of_the_texture(seed):
    """A fine grid across the edge of the texture, where today 1-7 points converged 0.1-6.8 px off."""
    shape, c = (360, 440), (220.0, 180.0)
    field = sy.rotation(10.0, center=c, scale=(1.45, 1.0))
    full = sy.make_speckle((-200, 640, -200, 560), seed=seed)
    speckle = full.select(full.centers[:, 0] < 200.0)
    ref = sy.render(speckle, shape, None, noise=1.5, seed=1)
    de = sy.render(speckle, shape, field, noise=1.5, seed=2)
    X, Y = np.meshgrid(np.arange(176.0, 232.0, 2.0), np.arange(60.0, 300.0, 8.0))
    pts = np.column_stack([X.ravel(), Y.ravel()])
    true = field.displacement(pts)
    for subset in (21, 31):
        r = dic.correlate(ref, de, pts, settings=dic.Settings(subset=subset))
        e = np.hypot(r.u - true[:, 0], r.v - true[:, 1])
        assert np.all(e[r.converged] <= 0.1), (subset, np.sort(e[r.converged])[-5:])
        assert r.converged[pts[:, 0] < 190].mean() >= 0.9


def test_leverage_of_one_sided_texture():
    rows, cols = 64, 96
    img = sy.render(sy.make_speckle((-20, cols + 20, -20, rows + 20), seed=5), (rows, cols), None, noise=0.5, seed=6)
    half = img.astype(float).copy()
    half[:, 48:] = 40.0  # blank right of x = 47.5
    rng = np.random.default_rng(0)
    half[:, 48:] += rng.normal(0, 0.5, half[:, 48:].shape)
    from dic.correlate import _Problem
    from dic.image import Prepared

    s = dic.Settings(subset=31)
    for image, lo, hi in ((img, 1.0, 1.5), (half, 1.5, np.inf)):
        prob = _Problem(Prepared(image, 3), Prepared(image, 3), None, s)
        t = prob.texture(np.array([[30, 32], [48, 32], [56, 32]]), 15)
        assert lo <= t.leverage[0] <= hi or image is half
        if image is half:
            # centre on the texture's edge: half the subset textured, the limit; past it: one-sided
            assert 1.6 <= t.leverage[1] <= 2.6, t.leverage
            assert t.leverage[2] > 2.0, t.leverage
        else:
            assert np.all(t.leverage <= 1.5), t.leverage


def test_verification_sizes_side_by_side_and_all_at_once_agree():
    # the sides past the first EAGER_SIDES are tested for all pending points at once: the same sizes as
    # testing each side in turn (a texture that ends, speckle that fades, limits per point)
    from dic.correlate import _fits, _Problem, _Sizes, _verification_sizes
    from dic.image import Prepared

    rows, cols = 160, 220
    img = sy.render(sy.make_speckle((-20, cols + 20, -20, rows + 20), seed=5), (rows, cols), None, noise=0.5, seed=6)
    img = img.astype(float)
    img[:, 120:] = 40.0 + np.random.default_rng(0).normal(0, 0.5, (rows, cols - 120))
    img[:, 60:120] = 40.0 + (img[:, 60:120] - 40.0) * np.linspace(1.0, 0.05, 60)  # contrast fading to the edge
    centers = np.array([[x, y] for x in range(20, 200, 4) for y in (40, 80, 120)], dtype=np.int64)
    for subset, limits in ((11, 2.0), (15, np.where(np.arange(len(centers)) % 2, 1.5, 2.0))):
        s = dic.Settings(subset=subset)
        prob = _Problem(Prepared(img, 3), Prepared(img, 3), None, s)
        limit = np.broadcast_to(np.asarray(limits, float), len(centers))
        want = np.zeros(len(centers), dtype=np.int64)
        growth, pending = prob.texture_growth(centers), np.arange(len(centers))
        for side in range(subset + 4, uq.VERIFY_GROWTH * subset + 1, 4):
            fit = _fits(prob, s, growth.grow(side // 2), limit[pending])
            want[pending[fit]] = side
            pending = pending[~fit]
            growth.keep(~fit)
        got = _verification_sizes(prob, s, _Sizes(prob, s, centers).ladder, np.arange(len(centers)), limits)
        np.testing.assert_array_equal(got, want)
        sizes = set(got.tolist())
        assert 0 in sizes and len(sizes - {0, subset + 4, subset + 8}) >= 2, sizes  # the batched sides decide some


def test_self_similarity_is_searched_once_per_point_for_any_set_of_points(monkeypatch):
    # the repeat test asks frame after frame for overlapping sets of points: each point is searched once per
    # reference, and its value is the one a search of that point alone gives (whatever its batch)
    import importlib

    from dic.correlate import _Problem
    from dic.image import Prepared

    correlate = importlib.import_module("dic.correlate")
    rows, cols = 120, 160
    img = sy.render(sy.make_speckle((-20, cols + 20, -20, rows + 20), seed=5), (rows, cols), None, noise=0.5, seed=6)
    s = dic.Settings(subset=15)
    ref = Prepared(img, 3)
    centers = np.array([[x, y] for x in range(20, 140, 10) for y in (30, 60, 90)], dtype=np.int64)
    exclude = np.full(len(centers), 3.0)
    searched = []
    search = correlate.integer_search

    def counting(*a, **k):
        searched.append(len(a[2]))
        return search(*a, **k)

    monkeypatch.setattr(correlate, "integer_search", counting)
    first = _Problem(ref, Prepared(img, 3), None, s).self_similarity(centers[:20], 7, exclude[:20])
    again = _Problem(ref, Prepared(img, 3), None, s).self_similarity(centers[10:], 7, exclude[10:])  # a new frame
    assert searched == [20, len(centers) - 20]  # only the points not seen before
    np.testing.assert_array_equal(again[:10], first[10:])
    alone = np.array([search(img, img, centers[i:i + 1], np.zeros((1, 2)), half=7, radius=s.search_radius,
                             ref_valid=np.ones(img.shape, bool), exclude=exclude[i:i + 1])[1][0]
                      for i in range(len(centers))])
    np.testing.assert_allclose(np.concatenate([first, again[10:]]), alone, rtol=1e-12, atol=1e-12)
    assert np.isfinite(alone).all() and np.all(alone < 0.9)
    other = _Problem(Prepared(img, 3), Prepared(img, 3), None, s)  # another reference: searched afresh
    other.self_similarity(centers[:5], 7, exclude[:5])
    assert searched[-1] == 5


# ------------------------------------------------------------------------------- holes and foreign content
@pytest.mark.parametrize("subset", [11, 31])
def test_points_in_a_hole_or_in_foreign_content_do_not_converge(subset):
    field = sy.translation(2.3, -1.4)
    ref, de, _ = sy.image_pair(SHAPE, field, noise=1.5, seed=14, bits=None)
    pts = sy.grid_points(SHAPE, step=6, margin=20)
    h = subset // 2
    X = pts + field.displacement(pts)
    # a NaN block in the deformed image, and elsewhere a block of another speckle (an occlusion)
    hole, foreign = (60, 150, 70, 170), (210, 330, 150, 270)  # x0, x1, y0, y1 in the deformed image
    de = de.copy()
    x0, x1, y0, y1 = hole
    de[y0:y1, x0:x1] = np.nan
    other = sy.render(sy.make_speckle((-60, 440, -60, 360), seed=77), SHAPE, None, noise=1.5, seed=78, bits=None)
    fx0, fx1, fy0, fy1 = foreign
    de[fy0:fy1, fx0:fx1] = other[fy0:fy1, fx0:fx1]
    for kw in ({}, {"init": field.displacement(pts)}, {"settings": dic.Settings(subset=subset, search_radius=40)}):
        kw.setdefault("settings", dic.Settings(subset=subset))
        r = dic.correlate(ref, de, pts, **kw)
        for x0, x1, y0, y1 in (hole, foreign):
            deep = (X[:, 0] - h > x0) & (X[:, 0] + h < x1) & (X[:, 1] - h > y0) & (X[:, 1] + h < y1)
            assert deep.sum() >= 5
            assert not r.converged[deep].any(), (subset, dic.status_counts(r.status[deep]))
        true = field.displacement(pts)
        e = np.hypot(r.u - true[:, 0], r.v - true[:, 1])
        assert np.all(e[r.converged] < 0.1)


# -------------------------------------------------------------------------------------- repeating texture
def test_a_repeating_texture_is_never_converged():
    period = 9.0
    g = np.arange(-60, 440, period)
    X, Y = np.meshgrid(g, g)
    centres = np.column_stack([X.ravel(), Y.ravel()])
    lattice = sy.Speckle(centres, np.full(len(centres), 1.6), np.full(len(centres), 90.0), 40.0)
    pts = sy.grid_points(SHAPE, step=25, margin=40)
    for t in ((0.3, 0.4), (9.3, 0.4)):
        ref = sy.render(lattice, SHAPE, None, noise=1.5, seed=1)
        de = sy.render(lattice, SHAPE, sy.translation(*t), noise=1.5, seed=2)
        for init in (None, np.zeros((len(pts), 2))):
            r = dic.correlate(ref, de, pts, init=init)
            _assert_nothing(r)
            assert np.all(r.status == Status.REPEATED)


# ------------------------------------------------------------------------------------- noise and scaling
@pytest.mark.parametrize(("noise", "bits"), [(0.0, 8), (1.5, 8), (5.0, 8), (2.0, None)])
def test_noise_level_is_measured_in_the_image(noise, bits):
    img = sy.render(sy.make_speckle((-40, 420, -40, 340), seed=3), SHAPE, None, noise=noise, seed=4, bits=bits)
    f = img.astype(np.float64)
    want = np.hypot(noise, 1 / np.sqrt(12)) if bits else noise
    assert uq.noise_sigma(f, np.isfinite(f)) == pytest.approx(want, rel=0.06)


def test_scaled_images_give_the_same_statuses():
    field = sy.translation(0.37, -0.61)
    ref, de, _ = sy.image_pair(SHAPE, field, noise=1.5, seed=11, bits=None)
    pts = sy.grid_points(SHAPE, step=17, margin=20)
    base = dic.correlate(ref, de, pts, settings=dic.Settings(subset=15))
    for k_ref, k_def in ((1e200, 1e200), (1e-200, 1e-200), (1e200, 1e-200), (3.0, 7.0)):
        r = dic.correlate(ref * k_ref, de * k_def, pts, settings=dic.Settings(subset=15))
        np.testing.assert_array_equal(r.status, base.status)
        np.testing.assert_allclose(r.u, base.u, atol=1e-9)
    # NaN and inf pixels keep their meaning in a scaled image
    de2 = de * 1e200
    de2[140:160, 180:200] = np.inf
    r = dic.correlate(ref * 1e200, de2, [[190.0, 150.0]])
    assert r.status[0] == Status.NAN_INPUT


# ------------------------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    ("points", "exc"),
    [
        (np.array([[10 + 1j, 20.0]]), TypeError),
        ([["10", "20"]], TypeError),
        ([[True, 20.0]], TypeError),
        (np.array([[True, False]]), TypeError),
        ([[object(), 2.0]], TypeError),
        ([[10.0, np.inf]], ValueError),
        ([[1.0, 2.0, 3.0]], ValueError),
    ],
)
def test_points_must_be_real_numbers(points, exc):
    img = np.zeros((40, 50), np.uint8)
    with pytest.raises(exc, match="points"):
        dic.correlate(img, img, points)
    if exc is TypeError:
        with pytest.raises(TypeError, match="points"):
            SequenceCorrelator(img, points)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("column", [0, 1, 2, 5])
def test_init_must_be_finite_everywhere(bad, column):
    img = np.zeros((40, 50), np.uint8)
    init = np.zeros((1, 6))
    init[0, column] = bad
    with pytest.raises(ValueError, match="init"):
        dic.correlate(img, img, [[20.0, 20.0]], init=init)
    with pytest.raises(TypeError, match="init"):
        dic.correlate(img, img, [[20.0, 20.0]], init=np.zeros((1, 2), complex))


@pytest.mark.parametrize(
    ("kw", "exc"),
    [
        ({"max_residual": 1.0}, ValueError),
        ({"max_residual": np.inf}, ValueError),
        ({"max_residual": "6"}, TypeError),
        ({"max_leverage": 0.5}, ValueError),
        ({"max_leverage": np.nan}, ValueError),
        ({"tolerance": np.inf}, ValueError),
        ({"min_zncc": True}, TypeError),
    ],
)
def test_uniqueness_settings_are_validated(kw, exc):
    with pytest.raises(exc, match=next(iter(kw))):
        dic.Settings(**kw)


# ----------------------------------------------------------------------------------------- determinism
def test_checks_are_deterministic_across_repeats_and_threads(unrelated):
    field = sy.rotation(5.0, center=CENTER, scale=(0.9, 1.0), t=(1.3, -0.8))
    ref, de, _ = sy.image_pair(SHAPE, field, noise=1.5, seed=4)
    a, b = unrelated
    pts = sy.grid_points(SHAPE, step=13, margin=20)
    for x, y in ((ref, de), (a, b)):
        runs = [dic.correlate(x, y, pts, settings=dic.Settings(subset=11, threads=t)) for t in (1, 2, 2)]
        for r in runs[1:]:
            np.testing.assert_array_equal(r.status, runs[0].status)
            np.testing.assert_array_equal(r.u, runs[0].u)
            np.testing.assert_array_equal(r.grad, runs[0].grad)


# ---------------------------------------------------------------------------- measures behind the tests
def test_false_match_model_is_monotone_and_bounded():
    K = np.array([0.0, 5, 20, 50, 100, 200, 1000])
    z = uq.false_match_zncc(K, np.full(len(K), 2.4), reach=18.0)
    assert np.all(np.diff(z) <= 0) and z[0] == 1.0 and 0 < z[-1] < 0.5
    # a wider search makes a false match likelier
    assert np.all(uq.false_match_zncc(K, np.full(len(K), 2.4), reach=42.0) >= z)


def test_gradient_noise_gain_matches_white_noise():
    rng = np.random.default_rng(0)
    noise = rng.normal(0, 1, (256, 256))
    from dic.bspline import coefficients, gradients

    for order in (3, 5):
        _, gx, gy = gradients(coefficients(noise, order), order)
        inner = (slice(8, -8), slice(8, -8))
        measured = np.mean(gx[inner] ** 2 + gy[inner] ** 2)
        assert uq.gradient_noise_gain(order) == pytest.approx(measured, rel=0.03)


def test_highpass_and_filters_equal_scipy():
    from dic.kernels import texture as tk

    rng = np.random.default_rng(1)
    a = rng.normal(0, 1, (37, 53))
    want = ndimage.correlate1d(ndimage.correlate1d(a, uq.HP, axis=1, mode="reflect"), uq.HP, axis=0, mode="reflect")
    np.testing.assert_allclose(tk.highpass(a, uq.HP), want, rtol=1e-5, atol=1e-3)
    # the noise filter's 7 taps take a one-pass path; any other length the tap-by-tap loop: the same sums
    five = np.array([1.0, -4.0, 6.0, -4.0, 1.0])
    want5 = ndimage.correlate1d(ndimage.correlate1d(a, five, axis=1, mode="reflect"), five, axis=0, mode="reflect")
    np.testing.assert_allclose(tk.highpass(a, five), want5, rtol=1e-5, atol=1e-3)
    nine = tk.highpass(a, np.concatenate([[0.0], uq.HP, [0.0]]))  # zero outer taps: the general path, same filter
    np.testing.assert_allclose(nine, tk.highpass(a, uq.HP), rtol=1e-6, atol=1e-6)
    m = rng.random((37, 53)) > 0.1
    for grow in (True, False):
        f = ndimage.binary_dilation if grow else ndimage.binary_erosion
        want = f(m, np.ones((5, 5), bool), border_value=0)
        np.testing.assert_array_equal(tk.square_filter(m.astype(np.uint8), 2, grow).astype(bool), want)
    none = np.zeros((1, 1), np.uint8)
    np.testing.assert_allclose(tk.summed_area(a, none)[1:, 1:], a.cumsum(0).cumsum(1), atol=1e-12)
    # in place on float32 and integer images, and away from excluded pixels; the counts of a mask
    a32 = a.astype(np.float32)
    np.testing.assert_allclose(tk.summed_area(a32, none)[1:, 1:], a32.astype(np.float64).cumsum(0).cumsum(1),
                               atol=1e-9)
    u8 = rng.integers(0, 256, a.shape).astype(np.uint8)
    np.testing.assert_array_equal(tk.summed_area(u8, none)[1:, 1:], u8.astype(np.float64).cumsum(0).cumsum(1))
    reach = (rng.random(a.shape) > 0.9).astype(np.uint8)
    np.testing.assert_allclose(tk.summed_area(a, reach)[1:, 1:], np.where(reach, 0.0, a).cumsum(0).cumsum(1),
                               atol=1e-12)
    counts = tk.count_table(reach)
    assert counts.dtype == np.int32 and counts[0].max() == 0 and counts[:, 0].max() == 0
    np.testing.assert_array_equal(counts[1:, 1:], reach.astype(np.int64).cumsum(0).cumsum(1))
    # the squared high-pass with pixels zeroed; the strided sample where the support is finite and clear; a
    # float32 magnitude is the square root of its rounded square (the noise median is taken on squares)
    full = tk.highpass(a, uq.HP)
    exclude = (rng.random(a.shape) > 0.995).astype(np.uint8)
    squared = tk.highpass(a, uq.HP, square=True, zero=exclude)
    np.testing.assert_array_equal(squared, np.where(exclude, 0, full * full))
    np.testing.assert_array_equal(np.sqrt(full * full), np.abs(full))
    holes = rng.random(a.shape) > 0.005
    for finite, step in ((holes, 3), (holes, 1), (np.ones_like(m), 1), (np.ones_like(m), 4)):
        vals, ok = tk.support_sample(squared, finite.astype(np.uint8), bool(finite.all()), exclude, step, 3)
        usable = finite & (exclude == 0)
        want = ndimage.binary_erosion(usable, np.ones((7, 7), bool), border_value=0)[::step, ::step]
        np.testing.assert_array_equal(ok.astype(bool), want)
        np.testing.assert_array_equal(vals[want], squared[::step, ::step][want])
        assert want.sum() > 20
    stats = tk.value_stats(a, m.astype(np.uint8), False)
    lo, hi = a[m].min(), a[m].max()
    assert stats[:3] == (lo, hi, m.sum())
    assert stats[3] == pytest.approx(np.std(a[m]), rel=1e-13)
    np.testing.assert_array_equal(stats[4], m & ((a == lo) | (a == hi)))
    assert stats[5] == 2


def test_sparse_dilation_equals_the_filter_and_serves_the_clipped_reach(monkeypatch):
    """dilate_sparse marks the square about each nonzero pixel: the filter's dilation, bit for bit, at any
    density, radius, shape and run of pixels; ImageMaps takes it for a few clipped pixels and the filter for
    many, with the same map."""
    from dic.kernels import texture as tk

    rng = np.random.default_rng(5)
    for _trial in range(300):
        shape = tuple(int(v) for v in rng.integers(1, 45, 2))
        m = (rng.random(shape) < rng.choice([0.0, 0.01, 0.1, 0.5, 1.0])).astype(np.uint8)
        radius = int(rng.integers(0, 5))
        np.testing.assert_array_equal(tk.dilate_sparse(m, radius), tk.square_filter(m, radius, True),
                                      err_msg=f"{shape} radius {radius}")
    sparse_calls = []
    dilate_sparse = tk.dilate_sparse
    monkeypatch.setattr(tk, "dilate_sparse", lambda *a: sparse_calls.append(1) or dilate_sparse(*a))
    for fraction in (0.001, 0.06):  # sparse and dense clipped pixels: each path
        data = rng.integers(1, 255, (60, 70)).astype(np.uint8)
        data[rng.random(data.shape) < fraction] = 255
        data[0, 0] = 0
        m = uq.ImageMaps(data, None, 3)
        sparse_calls.clear()
        m.clipped_reach  # noqa: B018 - made on first use, by the path this density takes
        assert len(sparse_calls) == (1 if fraction < 0.01 else 0)
        want = tk.square_filter(m.clipped, 2, True)
        np.testing.assert_array_equal(m.clipped_reach, want)
        assert 0 < want.sum() < want.size


def test_texture_kernels_equal_the_naive_sums():
    from dic.bspline import coefficients, gradients
    from dic.kernels import texture as tk
    from tests import naive

    ref, de, _ = sy.image_pair((90, 110), sy.Affine(A=((0.03, 0.01), (-0.02, 0.0)), t=(0.6, -0.4)), noise=1.0, seed=2)
    f = ref.astype(np.float64)
    coef = coefficients(f, 3)
    _, gx, gy = gradients(coef, 3)
    rng = np.random.default_rng(4)
    valid = (rng.random(f.shape) > 0.2).astype(np.uint8)
    resid = rng.random(f.shape).astype(np.float32)
    centers = np.array([[40, 30], [3, 5], [105, 85], [55, 45]], dtype=np.int64)
    out = tk.subset_texture(f, gx, gy, valid, resid, np.zeros((1, 1), np.uint8), centers, 7, 1)
    keys = ["valid", "ssf", "sssig", "resid", "w", "wx", "wy", "wxx", "wxy", "wyy"]
    for row, c in zip(out, centers, strict=True):
        want = naive.subset_texture(f, gx, gy, valid, resid, c, 7)
        np.testing.assert_allclose(row[:10], [want[k] for k in keys], rtol=1e-9, atol=1e-6)
        np.testing.assert_allclose(row[11:], [want[k] for k in ("x", "y", "xx", "xy", "yy")], atol=1e-9)
    # every other pixel, scaled to the whole subset: the same measures to sampling precision
    full = tk.subset_texture(f, gx, gy, np.ones_like(valid), resid, np.zeros((1, 1), np.uint8), centers[[0, 3]], 12, 1)
    sparse = tk.subset_texture(f, gx, gy, np.ones_like(valid), resid, np.zeros((1, 1), np.uint8), centers[[0, 3]], 12, 2)
    np.testing.assert_allclose(sparse[:, [0, 1, 2, 3, 4, 13, 15]], full[:, [0, 1, 2, 3, 4, 13, 15]], rtol=0.2)
    # the residual of a warp, with nothing clipped: every pixel counted
    dcoef = coefficients(de.astype(np.float64), 3)
    p_px = np.array([[0.5, 0.02, 0.0, -0.3, -0.01, 0.01], [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]])
    cs = np.array([[50, 40], [60, 50]], dtype=np.int64)
    from dic.correlate import _scale

    none = np.zeros((1, 1), np.uint8)
    ones = np.ones(f.shape, np.uint8)
    res = tk.match_residual(f, ones, resid, none, dcoef, resid, none, cs, p_px * _scale(6, 9), 9, 3)
    for row, c, p in zip(res, cs, p_px, strict=True):
        assert row[tk.R_USED] == 19 * 19
        assert row[tk.R_SSR] == pytest.approx(naive.match_residual(f, dcoef, 3, c, 9, p), rel=1e-9)


def test_grown_texture_equals_the_texture_of_each_side():
    """TextureGrowth adds only each larger subset's new ring: the same measures as summing the whole
    subset at every side (strides 1 and 2 on either side of SPARSE_HALF, a ragged valid mask, centres
    near the border, points dropped along the way)."""
    from types import SimpleNamespace

    from dic.bspline import coefficients, gradients

    ref, _, _ = sy.image_pair((120, 140), sy.Affine(A=((0.0, 0.0), (0.0, 0.0)), t=(0.0, 0.0)), noise=1.0, seed=5)
    f = ref.astype(np.float64)
    _, gx, gy = gradients(coefficients(f, 3), 3)
    rng = np.random.default_rng(6)
    valid = (rng.random(f.shape) > 0.3).astype(np.uint8)
    valid[:, 90:] = 0
    images = SimpleNamespace(ref_f=f, ref_gx=gx, ref_gy=gy, ref_valid=valid)
    m = uq.ImageMaps(f, np.ones(f.shape, bool), 3)
    centers = np.array([[60, 50], [4, 3], [88, 100], [70, 60], [135, 115]], dtype=np.int64)
    growth = uq.TextureGrowth(images, m, centers, 1.3)
    keep = np.arange(len(centers))
    for half in (3, 5, 7, 9, 11, 13, 15, 17, 21):
        got = growth.grow(half)
        want = uq.texture(images, m, centers[keep], half, 1.3)
        assert got.half == want.half == half
        for name in uq.Texture._FIELDS:
            np.testing.assert_allclose(getattr(got, name), getattr(want, name), rtol=1e-12, atol=1e-9, err_msg=name)
        if half == 9:
            growth.keep([0, 2, 3, 4])
            keep = keep[[0, 2, 3, 4]]
    with pytest.raises(ValueError, match="only grow"):
        growth.grow(19)


def test_texture_ladder_gives_the_growths_sums_for_any_centres_in_any_order():
    """TextureLadder computes a side only for the centres asked and keeps it: asked in any order, for any
    subset of its centres, it gives what a TextureGrowth grown through the same sides gives, bit for bit
    (strides 1 and 2, so one side is summed again from nothing), and it sums each centre and side once."""
    from types import SimpleNamespace

    from dic.bspline import coefficients, gradients

    ref, _, _ = sy.image_pair((120, 140), sy.Affine(A=((0.0, 0.0), (0.0, 0.0)), t=(0.0, 0.0)), noise=1.0, seed=5)
    f = ref.astype(np.float64)
    _, gx, gy = gradients(coefficients(f, 3), 3)
    rng = np.random.default_rng(7)
    valid = (rng.random(f.shape) > 0.3).astype(np.uint8)
    images = SimpleNamespace(ref_f=f, ref_gx=gx, ref_gy=gy, ref_valid=valid)
    m = uq.ImageMaps(f, np.ones(f.shape, bool), 3)
    centers = rng.integers(0, 120, (30, 2)).astype(np.int64)
    halves = (5, 7, 9, 11, 13, 15)
    growth = uq.TextureGrowth(images, m, centers, 1.3)
    want = [growth.sums(h) for h in halves]
    ladder = uq.TextureLadder(images, m, centers, halves, 1.3)
    calls = []
    real = uq.tk.grow_texture_sums
    try:
        uq.tk.grow_texture_sums = lambda *a: calls.append(len(a[6])) or real(*a)
        for _ in range(12):
            k = int(rng.integers(0, len(halves)))
            idx = rng.choice(len(centers), int(rng.integers(1, 12)), replace=False)
            np.testing.assert_array_equal(ladder.sums(k, idx), want[k][idx])
        everything = ladder.textures(range(len(halves)), np.arange(len(centers)))
    finally:
        uq.tk.grow_texture_sums = real
    assert sum(calls) == len(centers) * len(halves)  # each centre and side summed once
    np.testing.assert_array_equal(everything.valid, np.concatenate([w[:, uq.tk.T_VALID] for w in want]))
    assert np.array_equal(everything.half, np.repeat(halves, len(centers)))


def test_box_sums_direct_equal_the_summed_area_tables():
    """ImageMaps.box_sums sums few boxes directly and many from the tables: the same values either way."""
    rng = np.random.default_rng(8)
    data = rng.integers(0, 256, (70, 90)).astype(np.float64)  # extremes present: clipped pixels and reach
    m = uq.ImageMaps(data, np.ones(data.shape, bool), 3)
    assert m.clipped.size > 1
    r0 = rng.integers(0, 60, 40)
    c0 = rng.integers(0, 80, 40)
    r1, c1 = r0 + rng.integers(0, 11, 40), c0 + rng.integers(0, 11, 40)
    direct = m.box_sums(r0, r1, c0, c1)
    assert m._tables is None  # few boxes: no table made
    table_res, table_clip = m.tables
    want_res = uq._box(table_res, r0, r1, c0, c1)
    want_near = uq._box(table_clip, r0, r1, c0, c1) > 0
    np.testing.assert_allclose(direct[0], want_res, rtol=1e-12, atol=1e-9)
    np.testing.assert_array_equal(direct[1], want_near)
    assert direct[1].any() and not direct[1].all()
    again = m.box_sums(r0, r1, c0, c1)  # the tables exist now: used
    np.testing.assert_array_equal(again[0], want_res)
