"""Large strain: sequences with fixed / incremental / automatic references, strain from the fields.

Frames are rendered analytically from a frame-0 speckle: a soft disk squeezed to 60 % of its width (40 %
compression) while turning 20 degrees in 20 frames, and a rigid disk turning 30 degrees. To make a fixed
reference lose points, one version lets the speckle decorrelate (blobs fade out and in, a few % a frame).
A changing pattern has no exact "true" displacement at the blob scale, so accuracy is checked on the
sequences without decorrelation.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
import tifffile

import dic
from dic.sequence import SequenceCorrelator, Window, correlate_sequence
from dic.strain import least_squares_gradient, right_cauchy_green, von_mises
from synthetic import speckle as sy

SHAPE = (280, 300)
C = (150.0, 140.0)
R = 120.0
N = 20


def _soft(k):
    return sy.rotation(20.0 * k / N, center=C, scale=(1 - 0.4 * k / N, 1.0), t=(0.3 * k, -0.2 * k))


def _rigid(k):
    return sy.rotation(30.0 * k / N, center=C, t=(1.7 * k, -0.9 * k))


def _frames(field, decorrelation=0.0, seed=5, ramp=4.0):
    """Frames 0..N; a fraction ``decorrelation`` of the blobs fades out (and as many fade in) per frame,
    each over ``ramp`` frames, at random times."""
    rng = np.random.default_rng(seed)
    old = sy.make_speckle((0, SHAPE[1], 0, SHAPE[0]), seed=seed)
    new = sy.make_speckle((0, SHAPE[1], 0, SHAPE[0]), seed=seed + 100)
    span = 1.0 / max(decorrelation, 1e-9)
    death = rng.uniform(0, span, len(old.centers))
    birth = rng.uniform(0, span, len(new.centers))
    frames = []
    for k in range(N + 1):
        fa = np.clip((death - k) / ramp + 1.0, 0.0, 1.0) if decorrelation else np.ones(len(death))
        fb = np.clip((k - birth) / ramp, 0.0, 1.0) if decorrelation else np.zeros(len(birth))
        speckle = sy.Speckle(
            np.vstack([old.centers, new.centers]),
            np.concatenate([old.sigma, new.sigma]),
            np.concatenate([old.amplitude * fa, new.amplitude * fb]),
            old.background,
        )
        speckle = speckle.select(speckle.amplitude > 0)
        f = None if k == 0 else field(k)
        frames.append(sy.render(speckle, SHAPE, f, noise=1.5, seed=rng, region=sy.disk(C, R), quadrature=3))
    return frames


def _setup():
    yy, xx = np.mgrid[: SHAPE[0], : SHAPE[1]]
    mask = np.hypot(xx - C[0], yy - C[1]) < R - 2
    pts = sy.grid_points(SHAPE, step=6, margin=10)
    pts = pts[np.hypot(pts[:, 0] - C[0], pts[:, 1] - C[1]) < R - 14]
    return mask, pts


@pytest.fixture(scope="module")
def soft_frames():
    return _frames(_soft)


@pytest.fixture(scope="module")
def decorrelating_frames():
    return _frames(_soft, decorrelation=0.03)


@pytest.fixture(scope="module")
def rigid_frames():
    return _frames(_rigid, seed=8)


def _vm_error(res, field, pts, window=20.0):
    g = least_squares_gradient(pts, res.displacement, window=window, valid=res.converged)
    vm = von_mises(right_cauchy_green(g))
    truth = von_mises(right_cauchy_green(field.gradient(pts)))
    return vm - truth


def test_soft_disk_auto_reference(soft_frames):
    mask, pts = _setup()
    results = list(correlate_sequence(soft_frames, pts, mask=mask, reference="auto"))
    assert [r.frame for r in results] == list(range(N + 1))
    last = results[-1]
    assert last.converged.mean() >= 0.95
    true = _soft(N).displacement(pts)
    e = np.hypot(last.u - true[:, 0], last.v - true[:, 1])[last.converged]
    assert np.sqrt(np.mean(e**2)) <= 0.05
    dvm = _vm_error(last, _soft(N), pts)
    assert np.nanmax(np.abs(dvm)) <= 2e-3
    assert len(np.unique(last.reference[last.converged])) == 1 and last.reference.max() > 0
    # the reference moved on a few times, not at every frame
    refs = {int(r.reference.max()) for r in results}
    assert 3 <= len(refs) <= N // 2


def test_soft_disk_fixed_reference_flags_what_it_loses(soft_frames, decorrelating_frames):
    mask, pts = _setup()
    # without decorrelation the affine subsets follow the homogeneous squeeze from frame 0 to the end
    steady = list(correlate_sequence(soft_frames, pts, mask=mask, reference="fixed"))[-1]
    assert steady.converged.mean() >= 0.95
    true = _soft(N).displacement(pts)
    e = np.hypot(steady.u - true[:, 0], steady.v - true[:, 1])[steady.converged]
    assert np.sqrt(np.mean(e**2)) <= 0.05
    results = list(correlate_sequence(decorrelating_frames, pts, mask=mask, reference="fixed"))
    frac = np.array([r.converged.mean() for r in results])
    # the pattern decorrelates from frame 0: the points are lost over the sequence (all of them by the end) ...
    # (a match whose residual exceeds what noise and interpolation leave is HIGH_RESIDUAL, dic/uniqueness.py: a
    # few % of the blobs faded out or in is already beyond the noise of these 1.5-grey-level frames, so the points
    # go from frame 2 on, flagged with that reason; the particle pipeline's automatic reference then moves on)
    assert frac[:2].min() >= 0.95 and frac[-1] <= 0.05 and np.all(np.diff(frac) <= 0.01)
    assert all(np.all(r.status[~r.converged] == dic.Status.HIGH_RESIDUAL) for r in results[1:4])
    # ... what is lost is flagged, and what is still reported on the way is no garbage: every converged point
    # of every frame (thousands, among them hundreds in the frames where most are already lost) is within
    # 0.5 px of the truth and measured against frame 0
    fading = 0
    for r in results[1:]:
        lost = ~r.converged
        assert np.all(np.isnan(r.u[lost])) and np.all(np.isnan(r.grad[lost]))
        true_k = _soft(r.frame).displacement(pts)
        e = np.hypot(r.u - true_k[:, 0], r.v - true_k[:, 1])[r.converged]
        assert e.size == 0 or e.max() < 0.5, (r.frame, e.max())
        assert np.all(r.reference[r.converged] == 0)
        fading += int(r.converged.sum()) if r.converged.mean() < 0.6 else 0
    assert fading >= 50, fading  # measured 100 (the residual test keeps fewer than before it, ~200)


def test_soft_disk_incremental_reference(soft_frames):
    mask, pts = _setup()
    last = list(correlate_sequence(soft_frames, pts, mask=mask, reference="incremental"))[-1]
    assert last.converged.mean() >= 0.95
    assert np.all(last.reference[last.converged] == N - 1)
    true = _soft(N).displacement(pts)
    e = np.hypot(last.u - true[:, 0], last.v - true[:, 1])[last.converged]
    assert np.sqrt(np.mean(e**2)) <= 0.05


def test_rigid_disk_has_no_strain(rigid_frames):
    frames = rigid_frames
    mask, pts = _setup()
    last = list(correlate_sequence(frames, pts, mask=mask, reference="fixed"))[-1]
    assert last.converged.mean() >= 0.95
    true = _rigid(N).displacement(pts)
    e = np.hypot(last.u - true[:, 0], last.v - true[:, 1])[last.converged]
    assert np.sqrt(np.mean(e**2)) <= 0.02
    g = least_squares_gradient(pts, last.displacement, window=30.0, valid=last.converged)
    vm = von_mises(right_cauchy_green(g))
    assert np.sqrt(np.nanmean((vm - 1.0) ** 2)) <= 2e-4
    # the rotation itself is measured: F is a 30 degree rotation
    F = np.nanmean(last.grad[last.converged], axis=0) + np.eye(2)
    assert np.degrees(np.arctan2(F[1, 0], F[0, 0])) == pytest.approx(30.0, abs=0.01)


def test_frames_from_files_equal_frames_from_arrays(tmp_path, soft_frames):
    mask, pts = _setup()
    paths = []
    for k, f in enumerate(soft_frames[:4]):
        paths.append(tmp_path / f"frame_{k:02d}.tif")
        tifffile.imwrite(paths[-1], f)
    a = list(correlate_sequence(soft_frames[:4], pts, mask=mask))
    b = list(correlate_sequence(iter(paths), pts, mask=mask))
    for ra, rb in zip(a, b, strict=True):
        np.testing.assert_array_equal(ra.u, rb.u)
        np.testing.assert_array_equal(ra.status, rb.status)


def test_sequence_bad_input():
    mask, pts = _setup()
    f = np.zeros(SHAPE, np.uint8)
    with pytest.raises(ValueError, match=r"frames\[1\]"):
        list(correlate_sequence([f, np.zeros((10, 12), np.uint8)], pts))
    with pytest.raises(ValueError, match="reference"):
        list(correlate_sequence([f, f], pts, reference="sometimes"))
    with pytest.raises(FileNotFoundError, match=r"frames\[0\]"):
        list(correlate_sequence(["/nonexistent/frame.tif"], pts))
    with pytest.raises(ValueError, match="empty"):
        list(correlate_sequence([], pts))


# ------------------------------------------------------------------------------ large motion in one step
@pytest.mark.parametrize(
    "field",
    [
        sy.rotation(0.0, center=(200.0, 170.0), scale=(1.3, 1.0)),
        sy.rotation(170.0, center=(200.0, 170.0), t=(2.5, -1.5)),
    ],
    ids=["stretch 30 %", "rotation 170 deg"],
)
def test_large_motion_in_one_step(field):
    shape = (340, 400)
    ref, de, _ = sy.image_pair(shape, field, noise=1.5, seed=31)
    pts = sy.grid_points(shape, step=10, margin=20)
    pts = pts[np.hypot(pts[:, 0] - 200, (pts[:, 1] - 170)) < 125]
    r = dic.correlate(ref, de, pts)
    true = field.displacement(pts)
    e = np.hypot(r.u - true[:, 0], r.v - true[:, 1])
    assert r.converged.mean() >= 0.9
    assert np.sqrt(np.mean(e[r.converged] ** 2)) <= 0.05
    assert np.all(e[r.converged] < 1.0)


def test_feature_start_can_be_forbidden():
    field = sy.rotation(170.0, center=(200.0, 170.0))
    ref, de, _ = sy.image_pair((340, 400), field, noise=1.5, seed=32)
    pts = sy.grid_points((340, 400), step=25, margin=60)
    r = dic.correlate(ref, de, pts, settings=dic.Settings(feature_start="never"))
    true = field.displacement(pts)
    e = np.hypot(r.u - true[:, 0], r.v - true[:, 1])
    assert r.converged.mean() < 0.2 and np.all(e[r.converged] < 1.0)


def test_windows_that_follow_the_particle_give_the_same_field(soft_frames):
    """ROIs cut around the moving disk (origins change every frame) against whole frames."""
    mask, pts = _setup()
    whole = list(correlate_sequence(soft_frames[:8], pts, mask=mask))
    windows = []
    for k, f in enumerate(soft_frames[:8]):
        ox, oy = 3 * k + 10, 7 - k  # an integer window that follows the drift roughly
        windows.append(Window(f[oy : oy + 262, ox : ox + 270], (float(ox), float(oy))))
    m0 = mask[7 : 7 + 262, 10 : 10 + 270]
    cut = list(correlate_sequence(windows, pts, mask=m0))
    for a, b in zip(whole, cut, strict=True):
        both = a.converged & b.converged
        assert both.mean() > 0.95
        np.testing.assert_allclose(a.displacement[both], b.displacement[both], atol=0.01)


def test_state_restore_continues_exactly(soft_frames):
    mask, pts = _setup()
    full = list(correlate_sequence(soft_frames[:9], pts, mask=mask))
    seq = SequenceCorrelator(soft_frames[0], pts, mask=mask)
    for k in range(1, 5):
        seq.step(soft_frames[k])
    state = seq.state()
    again = SequenceCorrelator(soft_frames[0], pts, mask=mask)
    again.restore(state, window_of=lambda k: soft_frames[k])
    for k in range(5, 9):
        r = again.step(soft_frames[k])
        np.testing.assert_array_equal(r.u, full[k].u)
        np.testing.assert_array_equal(r.grad, full[k].grad)
        np.testing.assert_array_equal(r.reference, full[k].reference)


def test_prediction_replaces_the_search(rigid_frames):
    """A start from outside (the tracker's rigid motion) lets a tiny search follow big steps."""
    frames = rigid_frames
    mask, pts = _setup()
    s = dic.Settings(search_radius=2, feature_start="never")
    seq = SequenceCorrelator(frames[0], pts, mask=mask, reference="fixed", settings=s)
    for k in range(1, 4):
        f = _rigid(k)
        pred = np.column_stack([f.displacement(pts), f.gradient(pts).reshape(-1, 4)])
        pred[:, :2] += 0.8  # a rough prediction
        r = seq.step(frames[k], predicted=pred)
        assert r.converged.mean() > 0.95
        e = np.hypot(*(r.displacement - f.displacement(pts))[r.converged].T)
        assert e.max() < 0.05


@functools.lru_cache(maxsize=1)  # 31 frames at quadrature 3 take ~15 s to render; two tests read them
def _pressed_frames(n=30, seed=4):
    """A disk pressed at its left and right poles (a local Gaussian indentation growing to 12 px, 0.12 R wide,
    as between two neighbours), drifting: affine subsets cannot follow the indentation, the rest is a drift."""
    from dataclasses import dataclass

    @dataclass(frozen=True)
    class Press(sy.Field):
        A: float
        t: tuple

        def displacement(self, X):
            d = X - np.asarray(C)
            w = 0.12 * R
            bump = np.exp(-(((R - np.abs(d[:, 0])) / w) ** 2)) * np.exp(-((d[:, 1] / w) ** 2))
            return np.column_stack([-self.A * np.sign(d[:, 0]) * bump + self.t[0], np.full(len(X), self.t[1])])

        def gradient(self, X, h=None):  # analytic (the rendering's Newton inverse calls it every iteration)
            d = X - np.asarray(C)
            w = 0.12 * R
            a = (R - np.abs(d[:, 0])) / w
            bump = np.exp(-(a**2)) * np.exp(-((d[:, 1] / w) ** 2))
            g = np.zeros((len(X), 2, 2))
            g[:, 0, 0] = -self.A * bump * 2.0 * a / w
            g[:, 0, 1] = 2.0 * self.A * np.sign(d[:, 0]) * bump * d[:, 1] / w**2
            return g

    rng = np.random.default_rng(seed)
    sp = sy.make_speckle((0, SHAPE[1], 0, SHAPE[0]), seed=seed)
    fields = [Press(0.4 * k, (0.3 * k, -0.2 * k)) for k in range(n + 1)]
    frames = [sy.render(sp, SHAPE, None if k == 0 else fields[k], noise=1.5, seed=rng, region=sy.disk(C, R),
                        quadrature=3) for k in range(n + 1)]
    return frames, fields


def test_mixed_reference_keeps_each_point_on_the_oldest_reference_it_correlates_with():
    """``"mixed"``: where a grain is pressed, its points go on from later frames; the rest of it stays on
    frame 0 (no chain of increments), where "auto" moves every point with the worst few. The result is as
    good or better everywhere, nothing is lost, and a run restored halfway (with a second reference in use)
    continues exactly."""
    frames, fields = _pressed_frames()
    mask, pts = _setup()
    n = len(frames) - 1
    true = fields[n].displacement(pts)
    far = np.abs(pts[:, 0] - C[0]) < 0.7 * R  # beyond the indentations
    res = {}
    runs = {}
    for mode in ("auto", "mixed"):
        runs[mode] = list(correlate_sequence(frames, pts, mask=mask, reference=mode))
        last = runs[mode][-1]
        assert last.converged.all(), mode
        e = np.hypot(last.u - true[:, 0], last.v - true[:, 1])
        res[mode] = (last, np.sqrt(np.mean(e**2)), np.sqrt(np.mean(e[far] ** 2)))
    auto, mixed = res["auto"][0], res["mixed"][0]
    assert np.all(auto.reference > 0)  # auto: every point on a late frame
    assert np.all(mixed.reference[far] == 0) and np.any(mixed.reference[~far] > 0)
    assert res["mixed"][2] <= res["auto"][2] and res["mixed"][1] <= res["auto"][1] * 1.01
    assert res["mixed"][2] <= 0.012
    full = runs["mixed"]
    seq = SequenceCorrelator(frames[0], pts, mask=mask, reference="mixed")
    for k in range(1, 21):
        seq.step(frames[k])
    state = seq.state()
    assert state["has_alt"]
    again = SequenceCorrelator(frames[0], pts, mask=mask, reference="mixed")
    again.restore(state, window_of=lambda k: frames[k])
    for k in range(21, n + 1):
        r = again.step(frames[k])
        np.testing.assert_array_equal(r.u, full[k].u)
        np.testing.assert_array_equal(r.reference, full[k].reference)


def test_adaptive_shape_follows_a_pressed_grain_where_an_affine_subset_cannot(soft_frames):
    """``adaptive_shape``: near the indentations (the strain varies within a subset) the points whose affine
    subset leaves a significant residual, or whose field bends enough to bias an affine centre, take the
    quadratic shape: the error there halves (measured 0.55 -> 0.29 px rms), the rest is no worse; on a
    homogeneous squeeze (nothing to remove) the error is no worse."""
    frames, fields = _pressed_frames()
    mask, pts = _setup()
    n = len(frames) - 1
    true = fields[n].displacement(pts)
    near = np.abs(pts[:, 0] - C[0]) >= 0.7 * R
    err = {}
    for ad in (False, True):
        last = list(correlate_sequence(frames, pts, mask=mask, reference="auto", adaptive_shape=ad))[-1]
        assert last.converged.all()
        e = np.hypot(last.u - true[:, 0], last.v - true[:, 1])
        err[ad] = (np.sqrt(np.mean(e[near] ** 2)), np.sqrt(np.mean(e[~near] ** 2)))
    assert err[True][0] <= 0.65 * err[False][0], err
    assert err[True][1] <= err[False][1] * 1.05, err
    plain = list(correlate_sequence(soft_frames, pts, mask=mask, reference="auto"))[-1]
    adapt = list(correlate_sequence(soft_frames, pts, mask=mask, reference="auto", adaptive_shape=True))[-1]
    tr = _soft(N).displacement(pts)
    e0 = np.hypot(plain.u - tr[:, 0], plain.v - tr[:, 1])
    e1 = np.hypot(adapt.u - tr[:, 0], adapt.v - tr[:, 1])
    assert np.sqrt(np.mean(e1**2)) <= 1.05 * np.sqrt(np.mean(e0**2))


def test_measurable_points_count_their_subsets_valid_pixels():
    """`_measurable` sums each point's subset directly: the same decision as the fraction of valid pixels in
    the subset about the nearest pixel (pixels outside the image invalid), on random masks, subsets and
    points inside, on the edge of and outside the image."""
    from scipy import ndimage

    from dic.sequence import _measurable

    rng = np.random.default_rng(2)
    for t in range(60):
        h, w = (int(x) for x in rng.integers(10, 120, 2))
        mask = ndimage.binary_opening(rng.random((h, w)) < 0.7) if t % 3 else None
        s = dic.Settings(subset=int(rng.choice([7, 11, 21])), min_valid_fraction=float(rng.choice([0.3, 0.5, 1.0])))
        local = rng.uniform(-20, max(h, w) + 20, (150, 2))
        valid = np.ones((h, w)) if mask is None else mask.astype(float)
        frac = ndimage.uniform_filter(valid, s.subset, mode="constant")
        c = np.rint(local).astype(int)
        inside = (c[:, 0] >= 0) & (c[:, 0] < w) & (c[:, 1] >= 0) & (c[:, 1] < h)
        want = np.zeros(len(c), bool)
        want[inside] = frac[c[inside, 1], c[inside, 0]] >= s.min_valid_fraction - 1e-12
        assert np.array_equal(_measurable(mask, (h, w), local, s), want)


def _bent_frames(n=12, B=0.3, seed=6):
    """A disk whose x displacement bends as a paraboloid, ``u = B_k |X - C|^2 / (2 R)`` (Laplacian 2 B_k / R, the
    same everywhere), ``B_k`` growing to ``B``, drifting: an affine subset's centre is biased by
    ``h^2 / 6`` times the Laplacian (0.083 px at the end for 21 px subsets), which no residual shows."""
    from dataclasses import dataclass

    @dataclass(frozen=True)
    class Bend(sy.Field):
        B: float
        t: tuple

        def displacement(self, X):
            d = X - np.asarray(C)
            return np.column_stack([self.B * np.sum(d * d, axis=1) / (2 * R) + self.t[0], np.full(len(X), self.t[1])])

        def gradient(self, X, h=None):
            d = X - np.asarray(C)
            g = np.zeros((len(X), 2, 2))
            g[:, 0, 0], g[:, 0, 1] = self.B * d[:, 0] / R, self.B * d[:, 1] / R
            return g

    rng = np.random.default_rng(seed)
    sp = sy.make_speckle((0, SHAPE[1], 0, SHAPE[0]), seed=seed)
    fields = [Bend(B * k / n, (0.3 * k, -0.2 * k)) for k in range(n + 1)]
    frames = [sy.render(sp, SHAPE, None if k == 0 else fields[k], noise=1.5, seed=rng, region=sy.disk(C, R),
                        quadrature=3) for k in range(n + 1)]
    return frames, fields


def test_switch_shape_takes_a_bending_grain_quadratic_and_leaves_an_affine_one_as_it_is(soft_frames):
    """``switch_shape``: a grain whose field bends (the median point's affine subset biased by more than
    `SWITCH_BIAS_PX`) goes over to the quadratic shape, and with "mixed" its points, still on frame 0, are
    measured from there without the affine bias: the affine error grows with the bend (0.044 px rms at frame
    6, 0.090 at 12), the switch comes at frame 7 and the last frame's error is 0.017 px; a grain moved affinely (nothing bends) never switches and gives the same numbers
    bit for bit; a run restored after the switch goes on quadratic, exactly."""
    frames, fields = _bent_frames()
    mask, pts = _setup()
    n = len(frames) - 1
    s = dic.Settings(subset=21)
    true = fields[n].displacement(pts)
    err, runs = {}, {}
    for sw in (False, True):
        seq = SequenceCorrelator(frames[0], pts, settings=s, mask=mask, reference="mixed", switch_shape=sw)
        runs[sw] = [seq.first_result()] + [seq.step(f) for f in frames[1:]]
        last = runs[sw][-1]
        assert last.converged.mean() > 0.98
        ok = last.converged
        err[sw] = np.sqrt(np.mean(np.hypot(last.u - true[:, 0], last.v - true[:, 1])[ok] ** 2))
        if sw:
            assert 5 <= seq.quadratic_from <= 9 and seq.settings.shape == "quadratic"
            switched_at = seq.quadratic_from
        else:
            assert seq.quadratic_from == -1 and seq.settings.shape == "affine"
    assert err[True] <= 0.35 * err[False], err
    # restored after the switch: quadratic, the same numbers
    seq = SequenceCorrelator(frames[0], pts, settings=s, mask=mask, reference="mixed", switch_shape=True)
    for k in range(1, switched_at + 1):
        seq.step(frames[k])
    again = SequenceCorrelator(frames[0], pts, settings=s, mask=mask, reference="mixed", switch_shape=True)
    again.restore(seq.state(), window_of=lambda k: frames[k])
    assert again.settings.shape == "quadratic" and again.quadratic_from == switched_at
    for k in range(switched_at + 1, n + 1):
        r = again.step(frames[k])
        np.testing.assert_array_equal(r.u, runs[True][k].u)
        np.testing.assert_array_equal(r.grad, runs[True][k].grad)
    # an affine motion (rotation, squeeze, drift): no curvature, no switch, the same result
    mask, pts = _setup()
    plain = list(correlate_sequence(soft_frames[:8], pts, mask=mask, reference="mixed"))
    seq = SequenceCorrelator(soft_frames[0], pts, mask=mask, reference="mixed", switch_shape=True)
    for k in range(1, 8):
        r = seq.step(soft_frames[k])
        np.testing.assert_array_equal(r.u, plain[k].u)
    assert seq.quadratic_from == -1
