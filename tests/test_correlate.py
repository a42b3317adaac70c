"""Accuracy and honesty of dic.correlate against analytically rendered speckle with known fields.

Images are non-square (rows != cols) so that swapped axes fail. 8-bit speckle with 1.5 grey levels of noise
and 31 px subsets unless said otherwise (issue 2).
"""

from __future__ import annotations

import numpy as np
import pytest

import dic
from dic.status import Status
from synthetic import speckle as sy

SHAPE = (300, 380)
CENTER = (190.0, 150.0)
NOISE = 1.5


def _points(step=9, margin=42):
    return sy.grid_points(SHAPE, step=step, margin=margin)


def _errors(r, field, pts):
    true = field.displacement(pts)
    ok = r.converged
    e = np.column_stack([r.u - true[:, 0], r.v - true[:, 1]])[ok]
    ge = (r.grad - field.gradient(pts))[ok]
    return e, ge


def _rms(a):
    return float(np.sqrt(np.mean(np.sum(np.atleast_2d(a) ** 2, axis=-1))))


@pytest.fixture(scope="module")
def translation_pair():
    field = sy.translation(0.37, -0.61)
    ref, de, _ = sy.image_pair(SHAPE, field, noise=NOISE, seed=11)
    return ref, de, field


def test_subpixel_translation_with_noise(translation_pair):
    ref, de, field = translation_pair
    pts = _points()
    r = dic.correlate(ref, de, pts, settings=dic.Settings(subset=31))
    assert r.converged.mean() >= 0.99
    e, ge = _errors(r, field, pts)
    assert _rms(e) <= 0.01
    assert r.u.dtype == np.float64 and r.status.dtype == np.int8 and r.grad.shape == (len(pts), 2, 2)
    assert np.all(r.zncc[r.converged] > 0.99)


@pytest.mark.parametrize("shift", [(0.1, 0.0), (0.25, -0.25), (0.5, 0.4), (-0.8, 0.15)])
def test_translation_without_noise_has_tiny_systematic_error(shift):
    field = sy.translation(*shift)
    ref, de, _ = sy.image_pair(SHAPE, field, noise=0.0, seed=5)
    pts = _points(step=15)
    r = dic.correlate(ref, de, pts)
    assert r.converged.all()
    e, _ = _errors(r, field, pts)
    bias = np.abs(e.mean(axis=0))
    assert np.all(bias <= 0.002), bias


def test_homogeneous_affine():
    field = sy.Affine(A=((0.02, 0.01), (0.0, 0.0)), t=(0.4, -0.3), center=CENTER)
    ref, de, _ = sy.image_pair(SHAPE, field, noise=NOISE, seed=2)
    pts = _points()
    r = dic.correlate(ref, de, pts)
    assert r.converged.mean() >= 0.99
    e, ge = _errors(r, field, pts)
    assert _rms(e) <= 0.01
    assert float(np.sqrt(np.mean(ge**2))) <= 2e-3


def test_compression_with_rotation_in_one_step():
    field = sy.rotation(5.0, center=CENTER, scale=(0.9, 1.0), t=(1.3, -0.8))
    ref, de, _ = sy.image_pair(SHAPE, field, noise=NOISE, seed=4)
    pts = _points(margin=50)
    r = dic.correlate(ref, de, pts)
    assert r.converged.mean() >= 0.95
    e, ge = _errors(r, field, pts)
    assert _rms(e) <= 0.02
    assert float(np.sqrt(np.mean(ge**2))) <= 2e-3


def test_sinusoid_with_quadratic_shape():
    field = sy.Sinusoid(amplitude=0.35, period=64.0, component=0, axis=0)
    ref, de, _ = sy.image_pair(SHAPE, field, noise=NOISE, seed=6)
    pts = _points(step=7, margin=30)
    quad = dic.correlate(ref, de, pts, settings=dic.Settings(subset=21, shape="quadratic"))
    assert quad.converged.mean() >= 0.99
    e_quad, _ = _errors(quad, field, pts)
    assert _rms(e_quad) <= 0.03
    # the affine shape cannot follow the curvature: the second-order shape must earn its place
    affine = dic.correlate(ref, de, pts, settings=dic.Settings(subset=21, shape="affine"))
    e_aff, _ = _errors(affine, field, pts)
    assert _rms(e_quad) < 0.6 * _rms(e_aff)


def test_quintic_interpolation_matches_truth(translation_pair):
    ref, de, field = translation_pair
    pts = _points(step=15)
    r = dic.correlate(ref, de, pts, settings=dic.Settings(interpolation="quintic"))
    assert r.converged.mean() >= 0.99
    e, _ = _errors(r, field, pts)
    assert _rms(e) <= 0.01


def test_textureless_patch_is_never_converged():
    # remove the speckle from a rectangle of the material: only noise is left there
    rows, cols = SHAPE
    full = sy.make_speckle((-60, cols + 60, -60, rows + 60), seed=9)
    x0, x1, y0, y1 = 120, 260, 90, 210
    c = full.centers
    inside = (c[:, 0] > x0 - 8) & (c[:, 0] < x1 + 8) & (c[:, 1] > y0 - 8) & (c[:, 1] < y1 + 8)
    speckle = full.select(~inside)
    field = sy.translation(0.3, 0.2)
    ref, de, _ = sy.image_pair(SHAPE, field, noise=NOISE, seed=9, speckle=speckle)
    pts = _points(step=8, margin=20)
    r = dic.correlate(ref, de, pts)
    h = 15
    flat = (pts[:, 0] - h >= x0) & (pts[:, 0] + h <= x1) & (pts[:, 1] - h >= y0) & (pts[:, 1] + h <= y1)
    assert flat.sum() >= 10
    assert not np.any(r.converged[flat])
    assert np.all(np.isnan(r.u[flat])) and np.all(np.isnan(r.zncc[flat]))
    # and the textured points around it are fine
    far = ~flat & (np.abs(pts[:, 0] - 190) > 110)
    assert r.converged[far].mean() > 0.95


def test_constant_image_is_ill_conditioned():
    ref = np.full((80, 96), 100, np.uint8)
    r = dic.correlate(ref, ref, [[40.0, 40.0], [50.0, 30.0]])
    assert np.all(r.status == Status.ILL_CONDITIONED)


def test_one_dimensional_texture_is_ill_conditioned():
    x = np.arange(120)
    stripes = (100 + 60 * np.sin(2 * np.pi * x / 7.3))[None, :].repeat(90, 0)
    r = dic.correlate(stripes, stripes, [[60.0, 45.0]])
    assert r.status[0] == Status.ILL_CONDITIONED


def test_results_identical_on_one_and_two_threads(translation_pair):
    ref, de, _ = translation_pair
    pts = _points(step=11)
    r1 = dic.correlate(ref, de, pts, settings=dic.Settings(threads=1))
    r2 = dic.correlate(ref, de, pts, settings=dic.Settings(threads=2))
    np.testing.assert_array_equal(r1.status, r2.status)
    np.testing.assert_array_equal(r1.u, r2.u)
    np.testing.assert_array_equal(r1.v, r2.v)
    np.testing.assert_array_equal(r1.grad, r2.grad)
    np.testing.assert_array_equal(r1.iterations, r2.iterations)


def test_non_integer_points_get_the_field_at_the_point():
    field = sy.Affine(A=((0.03, 0.0), (0.0, -0.02)), center=CENTER)
    ref, de, _ = sy.image_pair(SHAPE, field, noise=0.0, seed=8)
    pts = _points(step=23) + np.array([0.4, -0.3])
    r = dic.correlate(ref, de, pts)
    e, _ = _errors(r, field, pts)
    assert r.converged.all() and _rms(e) < 0.005


def test_init_extends_reach_beyond_the_search_radius():
    field = sy.translation(27.4, -19.2)
    ref, de, _ = sy.image_pair(SHAPE, field, noise=NOISE, seed=12)
    pts = sy.grid_points(SHAPE, step=25, margin=60)
    s = dic.Settings(search_radius=5, feature_start="never")
    blind = dic.correlate(ref, de, pts, settings=s)
    assert blind.converged.mean() < 0.2  # 33 px away, a 5 px search cannot find it ...
    auto = dic.correlate(ref, de, pts, settings=dic.Settings(search_radius=5))
    assert auto.converged.all() and "features" in auto.timings  # ... feature matching can ...
    guided = dic.correlate(ref, de, pts, settings=s, init=np.tile([26.0, -18.0], (len(pts), 1)))
    assert guided.converged.all()  # ... and so can a rough start (1.4 px off)
    e, _ = _errors(guided, field, pts)
    assert _rms(e) <= 0.01
    again = dic.correlate(ref, de, pts, settings=s, init=guided)
    np.testing.assert_allclose(again.u, guided.u, atol=2e-3)
    assert again.iterations.mean() <= guided.iterations.mean()


def test_mask_removes_pixels_and_flags_empty_subsets():
    field = sy.translation(0.3, 0.45)
    ref, de, _ = sy.image_pair(SHAPE, field, noise=NOISE, seed=13)
    yy, xx = np.mgrid[: SHAPE[0], : SHAPE[1]]
    mask = np.hypot(xx - 190, yy - 150) < 100  # a disk of material
    # background: a different pattern moving differently; a mask must keep it out of the sums
    de = de.copy()
    ref2, de2, _ = sy.image_pair(SHAPE, sy.translation(-3.0, 2.0), noise=NOISE, seed=99)
    ref = np.where(mask, ref, ref2)
    de_mask = np.hypot(xx - 190 - 0.3, yy - 150 - 0.45) < 100
    de = np.where(de_mask, de, de2)
    pts = sy.grid_points(SHAPE, step=10, margin=20)
    # the deformed image mixes material and background within ~2 px of the boundary (interpolation
    # support), so a mask keeps a rim out, as the tracker's masks do
    eroded = np.hypot(xx - 190, yy - 150) < 97
    r = dic.correlate(ref, de, pts, mask=eroded)
    d = np.hypot(pts[:, 0] - 190, pts[:, 1] - 150)
    edge = (d < 92) & (d > 80)  # subsets that straddle the boundary
    assert r.converged[edge].mean() > 0.9
    e, _ = _errors(r, field, pts)
    assert _rms(e) < 0.02
    # without the mask the background texture drags the boundary points away or makes them fail
    plain = dic.correlate(ref, de, pts)
    e_plain, _ = _errors(plain, field, pts)
    assert plain.converged[edge].mean() < 0.5 or _rms(e_plain) > 2 * _rms(e)
    outside = d > 125  # subset entirely in the background
    assert np.all(r.status[outside] == Status.TOO_FEW_VALID)


def test_nan_pixels_are_flagged_not_propagated():
    field = sy.translation(0.2, 0.1)
    ref, de, _ = sy.image_pair(SHAPE, field, noise=NOISE, seed=14, bits=None)
    de = de.copy()
    de[140:160, 180:200] = np.nan
    pts = _points(step=10)
    r = dic.correlate(ref, de, pts)
    near = (np.abs(pts[:, 0] - 190) < 25) & (np.abs(pts[:, 1] - 150) < 25)
    assert np.all(r.status[near] == Status.NAN_INPUT)
    assert np.all(np.isfinite(r.u[r.converged]))
    assert r.converged[~near].mean() > 0.97


def test_subset_leaving_the_image_is_shifted_inward_or_flagged():
    """A point whose warped subset leaves the deformed image is measured by the same subset shifted inward
    (still holding the point), to the accuracy of the others; one that has itself left (or whose shifted
    subset cannot fit) is OUT_OF_BOUNDS."""
    field = sy.translation(6.0, 0.0)
    ref, de, _ = sy.image_pair(SHAPE, field, noise=NOISE, seed=15)
    cols = SHAPE[1]
    pts = np.array([[cols - 12.0, 150.0], [190.0, 150.0], [cols - 11.0, 100.0], [cols - 5.0, 120.0],
                    [cols - 12.0, 200.0]])
    r = dic.correlate(ref, de, pts)
    assert list(r.status[:3]) == [Status.CONVERGED] * 3  # deformed 6, -, 5 px inside the image
    assert r.status[3] == Status.OUT_OF_BOUNDS  # deformed 1 px outside
    np.testing.assert_allclose(r.u[:3], 6.0, atol=0.02)
    np.testing.assert_allclose(r.v[:3], 0.0, atol=0.02)
    assert r.timings["shifted"] > 0  # the shifted pass ran (the params refer to the points' own centres)
    # without a converged neighbour to start from, nothing is shifted
    r1 = dic.correlate(ref, de, pts[[4]])
    assert r1.status[0] == Status.OUT_OF_BOUNDS


def test_failed_points_have_nan_values_everywhere():
    field = sy.translation(0.3, 0.3)
    ref, de, _ = sy.image_pair(SHAPE, field, noise=NOISE, seed=16)
    de = np.full_like(de, 90)  # nothing to match
    de[::2] = 100
    r = dic.correlate(ref, de, _points(step=30))
    bad = ~r.converged
    assert bad.all()
    for a in (r.u, r.v, r.zncc):
        assert np.all(np.isnan(a[bad]))
    assert np.all(np.isnan(r.grad[bad]))


# ------------------------------------------------------------------------------------------------ bad input
@pytest.mark.parametrize(
    ("kwargs", "exc", "word"),
    [
        ({"reference": np.zeros((40, 50, 3), np.uint8)}, ValueError, "reference"),
        ({"deformed": np.zeros((40, 51), np.uint8)}, ValueError, "deformed"),
        ({"points": np.zeros((3, 3))}, ValueError, "points"),
        ({"points": [[60.0, 10.0]]}, ValueError, "points"),
        ({"points": [[np.nan, 10.0]]}, ValueError, "points"),
        ({"reference": [[1, 2], [3, 4]]}, TypeError, "reference"),
        ({"mask": np.ones((40, 50))}, TypeError, "mask"),
        ({"mask": np.ones((41, 50), bool)}, ValueError, "mask"),
        ({"init": np.zeros((2, 2))}, ValueError, "init"),
        ({"settings": {"subset": 31}}, TypeError, "settings"),
    ],
)
def test_bad_input_names_the_argument(kwargs, exc, word):
    args = {"reference": np.zeros((40, 50), np.uint8), "deformed": np.zeros((40, 50), np.uint8)}
    args["points"] = [[20.0, 20.0]]
    args.update(kwargs)
    ref, de, pts = args.pop("reference"), args.pop("deformed"), args.pop("points")
    with pytest.raises(exc, match=word):
        dic.correlate(ref, de, pts, **args)


@pytest.mark.parametrize(
    ("kw", "word"),
    [
        ({"subset": 30}, "subset"),
        ({"subset": 5}, "subset"),
        ({"shape": "cubic"}, "shape"),
        ({"interpolation": "linear"}, "interpolation"),
        ({"tolerance": 0}, "tolerance"),
        ({"min_zncc": 2}, "min_zncc"),
        ({"min_valid_fraction": 0}, "min_valid_fraction"),
        ({"max_iterations": 0}, "max_iterations"),
    ],
)
def test_settings_are_validated(kw, word):
    with pytest.raises(ValueError, match=word):
        dic.Settings(**kw)


def test_settings_are_frozen_and_keyword_only():
    s = dic.Settings()
    with pytest.raises(AttributeError):
        s.subset = 21  # type: ignore[misc]
    with pytest.raises(TypeError):
        dic.Settings(31)  # type: ignore[misc]
    assert dic.Settings.from_dict(s.to_dict()) == s
    with pytest.raises(ValueError, match="unknown"):
        dic.Settings.from_dict({"subsets": 31})


def test_integer_images_prepare_like_their_float_copies(translation_pair):
    """An unscaled 8- or 16-bit image is kept as it is (the float64 data made only on demand) and a scaled one is
    multiplied by its power of two: either way the data, spline coefficients, noise maps and correlation equal
    those of the same values given as float64 (whose scale is found by scanning them)."""
    from dic import uniqueness as uq
    from dic.image import Prepared

    ref, de, _ = translation_pair
    ref, de = np.asarray(ref, np.float64), np.asarray(de, np.float64)
    pts = _points(step=40)
    for dtype, top in ((np.uint8, 255), (np.uint16, 200), (np.uint16, 4000), (np.int16, 3000)):
        r = np.round(ref / ref.max() * top).astype(dtype)
        d = np.round(de / ref.max() * top).astype(dtype)
        as_int, as_float = Prepared(r, 3), Prepared(r.astype(np.float64), 3)
        kept = dtype in (np.uint8, np.uint16) and top >= 128 and top < 256
        assert (as_int._data is None) == kept  # no float64 copy until asked for
        assert as_int.shift == as_float.shift
        np.testing.assert_array_equal(as_int.coef, as_float.coef)
        np.testing.assert_array_equal(as_int.data, as_float.data)
        mi, mf = uq.maps(as_int), uq.maps(as_float)
        assert mi.noise == mf.noise and mi.contrast == mf.contrast
        np.testing.assert_array_equal(mi.residual, mf.residual)
        a = dic.correlate(r, d, pts)
        b = dic.correlate(r.astype(np.float64), d.astype(np.float64), pts)
        np.testing.assert_array_equal(a.status, b.status)
        np.testing.assert_allclose(a.u, b.u, atol=1e-12)
        np.testing.assert_allclose(a.v, b.v, atol=1e-12)


def test_a_reference_reused_for_another_frame_sets_its_subsets_up_once_and_gives_the_same_result(monkeypatch):
    """A sequence correlates one prepared reference with frame after frame: the subsets' IC-GN set-up is
    kept with the reference (dic.correlate._Problem.setup) and the second frame's result is what a fresh
    reference gives, bit for bit, retries and verifications included."""
    from importlib import import_module

    from dic.image import Prepared

    C = import_module("dic.correlate")  # the module (dic.correlate is also the function)

    field1 = sy.Affine(A=((0.01, -0.004), (0.003, -0.008)), t=(0.4, -0.3), center=CENTER)
    field2 = sy.Affine(A=((0.02, -0.008), (0.006, -0.016)), t=(1.3, -0.9), center=CENTER)
    ref, de1, _ = sy.image_pair(SHAPE, field1, noise=NOISE, seed=12)
    _, de2, _ = sy.image_pair(SHAPE, field2, noise=NOISE, seed=12)
    pts = _points(step=15)
    s = dic.Settings()
    calls = []
    setup = C.icgn_setup
    monkeypatch.setattr(C, "icgn_setup", lambda *a: calls.append(len(a[1])) or setup(*a))
    kept = Prepared(ref, s.order)
    init = field2.displacement(pts) * 0.8  # a start off the truth, as the last frame's field would be
    C.correlate_prepared(kept, Prepared(de1, s.order), pts, settings=s, init=field1.displacement(pts))
    again = C.correlate_prepared(kept, Prepared(de2, s.order), pts, settings=s, init=init)
    fresh = C.correlate_prepared(Prepared(ref, s.order), Prepared(de2, s.order), pts, settings=s, init=init)
    assert calls == [len(pts), len(pts)]  # once per reference (the kept one, the fresh one), not per frame
    for name in ("u", "v", "grad", "zncc", "status", "iterations"):
        np.testing.assert_array_equal(getattr(again, name), getattr(fresh, name))
    assert again.converged.mean() > 0.95
    e, _ = _errors(again, field2, pts)
    assert _rms(e) < 0.05
