"""Segmentation, classification and tracking on the synthetic compressed packing (exact truth).

Requirements of issue 4: >= 30 touching particles, every one found and classified right, centroid error
<= 0.1 px and rotation error <= 0.05 deg in every frame through >= 10 steps.
"""

from __future__ import annotations

import importlib
import logging
from functools import lru_cache

import numpy as np
import pytest

from synthetic.scene import make_scene
from tracking import KindRule, TrackSettings, TrackStatus, classify, segment, track
from tracking.motion import polar_angle

PX_PER_MM = 5.0
BOX_MM = (180.0, 125.0)
SEED = 1


@lru_cache(maxsize=1)
def _scene():
    return make_scene(px_per_mm=PX_PER_MM, box_mm=BOX_MM, n_steps=10, seed=SEED)


@lru_cache(maxsize=1)
def _frames() -> tuple[np.ndarray, ...]:
    scene = _scene()
    return tuple(scene.render(k) for k in range(scene.n_steps + 1))


@lru_cache(maxsize=1)
def _table():
    return segment(_frames()[0])


def _match(centroids: np.ndarray, truth: np.ndarray) -> np.ndarray:
    d = np.hypot(*(centroids[:, None, :] - truth[None, :, :]).transpose(2, 0, 1))
    return d.argmin(axis=1)


def test_scene_is_a_touching_bidisperse_packing():
    scene = _scene()
    n = scene.n_particles
    assert n >= 30
    assert 0.2 < scene.rigid.mean() < 0.4
    c, r = scene.centers, scene.radii
    for k in (0, scene.n_steps):
        # non-overlap at every step: soft particles are ellipses S_k(disk); check on boundary samples
        pose = scene.pose(k)
        t = np.linspace(0, 2 * np.pi, 180, endpoint=False)
        ring = np.stack([np.cos(t), np.sin(t)], 1)
        for i in range(n):
            pts = pose.centroid[i] + (r[i] * ring) @ pose.F[i].T
            for j in range(n):
                if i == j:
                    continue
                X = scene.field(j, k).inverse(pts)
                assert np.all(np.hypot(*(X - c[j]).T) >= r[j] - 1e-6), (k, i, j)
    d = np.hypot(*(c[:, None] - c[None]).transpose(2, 0, 1))
    np.fill_diagonal(d, np.inf)
    touching = (d - (r[:, None] + r[None]) < 0.5).any(axis=1)
    assert touching.sum() >= 30
    # soft particles: polar rotation of F equals the prescribed angle; rigid: F is a rotation
    pose = scene.pose(7)
    np.testing.assert_allclose(polar_angle(pose.F), scene.angles[7], atol=1e-9)
    F_rigid = pose.F[scene.rigid]
    np.testing.assert_allclose(
        np.einsum("nji,njk->nik", F_rigid, F_rigid), np.broadcast_to(np.eye(2), F_rigid.shape), atol=1e-12
    )


def test_every_particle_found_and_classified():
    scene, table = _scene(), _table()
    assert len(table) == scene.n_particles
    j = _match(table.centroids, scene.centers)
    assert len(set(j.tolist())) == scene.n_particles
    assert [table.kinds[i] for i in range(len(table))] == [scene.kinds[k] for k in j]
    err = np.hypot(*(table.centroids - scene.centers[j]).T)
    assert err.max() <= 0.1
    np.testing.assert_allclose(table.radii, scene.radii[j], rtol=0.02)
    p = table[0]
    assert p.mask.shape == (p.bbox[3] - p.bbox[1], p.bbox[2] - p.bbox[0])
    assert p.mask.sum() == p.area
    assert p.contour.shape[1] == 2 and len(p.contour) > 50
    # the sub-pixel contour lies on the particle edge
    rho = np.hypot(*(p.contour - scene.centers[j[0]]).T)
    assert np.abs(np.median(rho) - scene.radii[j[0]]) < 1.0
    # ... and is smooth: the asphericity of the (round) reference disks is 1 within 0.5 %, their contour
    # area within 1 % of the true disk's
    from metrics import shape_descriptors

    areas, _, asph = shape_descriptors([q.contour for q in table])
    assert np.all(np.abs(asph - 1.0) < 5e-3), asph.max()
    np.testing.assert_allclose(areas, np.pi * scene.radii[j] ** 2, rtol=0.01)
    labels = table.label_image()
    assert labels.shape == scene.shape and labels.max() == len(table)


def test_tracking_ten_steps_meets_accuracy():
    scene, frames, table = _scene(), _frames(), _table()
    tracks = track(frames, table)
    assert tracks.translation.shape == (len(frames), len(table), 2)
    assert np.all(tracks.status == TrackStatus.OK)
    j = _match(table.centroids, scene.centers)
    for k in range(len(frames)):
        pose = scene.pose(k)
        c_err = np.hypot(*(tracks.centroid[k] - pose.centroid[j]).T)
        a_err = np.abs(tracks.angle[k] - pose.angle[j])
        assert c_err.max() <= 0.1, (k, c_err.max())
        assert a_err.max() <= 0.05, (k, a_err.max())
    assert np.nanmin(tracks.zncc[1:]) > 0.95
    # soft particles: the affine model recovers the squeeze
    soft = np.array([kd == "soft" for kd in table.kinds])
    F_true = scene.pose(10).F[j]
    assert np.abs(tracks.matrix[10][soft] - F_true[soft]).max() < 2e-3


def test_prediction_alone_from_the_third_frame(caplog, monkeypatch):
    """From the third frame on a steadily moving particle is tracked by the final IC-GN from its prediction
    alone (no search, ``predicted_points`` pixels), with the same result as the searches give, within the
    accuracy bounds; each particle's reference side of that IC-GN is prepared once, not once per frame."""
    scene, frames, table = _scene(), _frames()[:5], _table()
    track_module = importlib.import_module("tracking.track")
    made = []

    class Counted(track_module.WindowReference):
        def __init__(self, *args, **kwargs):
            made.append(1)
            super().__init__(*args, **kwargs)

    monkeypatch.setattr(track_module, "WindowReference", Counted)
    with caplog.at_level(logging.INFO, logger="tracking.track"):
        fast = track(frames, table)
    assert len(made) == len(table)  # 4 frames registered, one reference per particle
    monkeypatch.undo()
    lines = [r.getMessage() for r in caplog.records if "searched" in r.getMessage()]
    n = len(table)
    assert f" {n} searched" in lines[0], lines  # frame 1: only the reference to extrapolate from
    assert len(lines) == 4 and all(" 0 searched" in ln for ln in lines[1:]), lines
    one = track(frames, table, settings=TrackSettings(threads=1))  # particles one after the other
    for name in ("translation", "matrix", "zncc", "status"):
        np.testing.assert_array_equal(getattr(one, name), getattr(fast, name))
    slow = track(frames, table, settings=TrackSettings(predicted_zncc=1.0))
    assert np.all(fast.ok) and np.all(slow.ok)
    assert np.abs(fast.centroid - slow.centroid).max() < 0.02
    assert np.abs(fast.angle - slow.angle).max() < 0.01
    j = _match(table.centroids, scene.centers)
    for k in range(len(frames)):
        assert np.hypot(*(fast.centroid[k] - scene.pose(k).centroid[j]).T).max() <= 0.1
        assert np.abs(fast.angle[k] - scene.pose(k).angle[j]).max() <= 0.05
    with pytest.raises(ValueError, match="predicted_zncc"):
        TrackSettings(predicted_zncc=1.5)
    with pytest.raises(ValueError, match="predicted_points"):
        TrackSettings(predicted_points=0)


def test_coarse_level_path_matches_truth():
    """Frames 'too large' for the default level: segmentation and tracking go through the block-mean level."""
    scene, frames = _scene(), _frames()
    table = segment(frames[0], coarse_max_side=400)
    assert table.coarse_factor == 3 and len(table) == scene.n_particles
    j = _match(table.centroids, scene.centers)
    assert [table.kinds[i] for i in range(len(table))] == [scene.kinds[k] for k in j]
    sub = (0, 3, 6, 9)  # larger steps between frames
    tracks = track([frames[k] for k in sub], table, settings=TrackSettings(coarse_max_side=400))
    assert np.all(tracks.ok)
    for i, k in enumerate(sub):
        pose = scene.pose(k)
        assert np.hypot(*(tracks.centroid[i] - pose.centroid[j]).T).max() <= 0.1
        assert np.abs(tracks.angle[i] - pose.angle[j]).max() <= 0.05


def test_reference_in_the_middle_tracks_both_ways():
    scene, frames = _scene(), _frames()
    table = segment(frames[4])
    j = _match(table.centroids, scene.pose(4).centroid)
    tracks = track(frames[2:7], table, reference=2)
    assert np.all(tracks.ok)
    np.testing.assert_array_equal(tracks.translation[2], 0.0)
    for i, k in enumerate(range(2, 7)):
        # truth of the reference-4 centroid in frame k
        true = np.array(
            [
                scene.field(q, k).forward(scene.field(q, 4).inverse(table.centroids[n : n + 1]))[0]
                for n, q in enumerate(j)
            ]
        )
        assert np.hypot(*(tracks.centroid[i] - true).T).max() <= 0.1


def test_lost_particle_is_flagged_and_others_go_on():
    scene, frames, table = _scene(), _frames(), _table()
    seq = [f.copy() for f in frames[:4]]
    victim = 7
    x0, y0, x1, y1 = table[victim].bbox
    rng = np.random.default_rng(0)
    patch = seq[2][y0 - 3 : y1 + 3, x0 - 3 : x1 + 3]
    patch[:] = np.clip(10 + 2 * rng.standard_normal(patch.shape), 0, 255).astype(np.uint8)
    tracks = track(seq, table)
    assert tracks.status[2, victim] != TrackStatus.OK
    assert np.isnan(tracks.translation[2, victim]).all()
    others = np.arange(len(table)) != victim
    # the neighbours partly painted over may be flagged too; the rest is tracked
    assert tracks.ok[2, others].mean() > 0.8
    assert np.all(tracks.ok[3])  # the lost particle is found again in the next frame
    j = _match(table.centroids, scene.centers)
    assert np.hypot(*(tracks.centroid[3] - scene.pose(3).centroid[j]).T).max() <= 0.1


def test_particle_leaving_the_frame_is_flagged():
    scene, frames = _scene(), _frames()
    width = 700
    starts = [60 + 8 * k for k in range(5)]  # the view slides right: particles move 8 px/frame to the left
    seq = [frames[k][:, s : s + width] for k, s in enumerate(starts)]
    table = segment(seq[0])
    tracks = track(seq, table)
    flagged = tracks.status == TrackStatus.OUT_OF_FRAME
    assert flagged.any()
    j = _match(table.centroids + [starts[0], 0], scene.centers)
    for k in range(1, len(seq)):
        pose = scene.pose(k)
        for i, p in enumerate(table):
            # true fraction of the particle's own edge (not where the view cuts it) still inside the view
            own = (p.contour[:, 0] > 0.5) & (p.contour[:, 0] < width - 1.5)
            X = p.contour[own][::4] + [starts[0], 0]
            x = scene.field(j[i], k).forward(X) - [starts[k], 0]
            inside = ((x[:, 0] >= 0) & (x[:, 0] <= width - 1)).mean()
            if inside < 0.85:
                # flagged: OUT_OF_FRAME when the prediction sees it go, or a failed registration otherwise
                assert tracks.status[k, i] != TrackStatus.OK, (k, i, inside)
            elif inside > 0.97 and not p.on_border:
                assert tracks.status[k, i] == TrackStatus.OK, (k, i, inside)
                truth = pose.centroid[j[i]] - [starts[k], 0]
                assert np.hypot(*(tracks.centroid[k, i] - truth)) <= 0.1


def test_kind_rule_and_user_table():
    table = _table()
    means = np.array([p.grey_mean for p in table])
    kinds, split = classify(means)
    assert split is not None and list(kinds) == list(table.kinds)
    flipped, _ = classify(means, KindRule(rigid="higher"))
    assert all(a != b for a, b in zip(flipped, kinds, strict=True))
    # one population only -> every particle gets `single`
    one, split1 = classify(140.0 + np.linspace(-2.0, 2.0, 12))
    assert split1 is None and set(one) == {"soft"}
    fixed, split2 = classify(means, KindRule(threshold=10.0))
    assert split2 == 10.0 and set(fixed) == {"soft"}
    # user tables override the rule
    user = table.with_kinds({0: "rigid", 1: "soft"})
    assert user.kinds[0] == "rigid" and user.kinds[1] == "soft" and user.kinds[2:] == table.kinds[2:]
    assert set(table.with_kinds(lambda p: "soft").kinds) == {"soft"}
    with pytest.raises(ValueError):
        table.with_kinds(["hard"] * len(table))
    forced = segment(_frames()[0], kinds=["rigid"] * len(table))
    assert set(forced.kinds) == {"rigid"}


def test_strongly_reduced_coarse_level_keeps_every_particle():
    """A 500 Mpx frame is first registered at 1/13, where a fine speckle is averaged away and only the
    silhouettes remain (which show a round particle's translation, not its rotation). Here a 1/13 coarse
    level of a small frame: every particle is still tracked, to the accuracy of the full-resolution fit."""
    scene = make_scene(px_per_mm=60.0, box_mm=(100.0, 70.0), n_steps=2, seed=1)  # 30 Mpx; fails without the fix
    frames = [scene.render(k) for k in (0, 2)]
    table = segment(frames[0])
    s = TrackSettings(coarse_max_side=max(scene.shape) // 13)
    tracks = track(frames, table, settings=s)
    assert tracks.ok.all(), tracks.status
    j = _match(table.centroids, scene.centers)
    err = np.hypot(*(tracks.centroid[1] - scene.pose(2).centroid[j]).T)
    assert err.max() <= 0.1, err
    assert np.abs(tracks.angle[1] - scene.pose(2).angle[j]).max() <= 0.05


def _two_disks(c1, r1, c2, r2, *, grey=(185.0, 135.0), shape=(160, 220), seed=0) -> np.ndarray:
    """Two disks rendered with 8 x 8 samples a pixel (an integrating sensor) on a background of 10, plus noise."""
    q = (np.arange(8) + 0.5) / 8 - 0.5
    yy, xx = np.mgrid[0 : shape[0], 0 : shape[1]].astype(np.float64)
    img = np.zeros(shape)
    for dy in q:
        for dx in q:
            x, y = xx + dx, yy + dy
            in1 = (x - c1[0]) ** 2 + (y - c1[1]) ** 2 < r1**2
            in2 = (x - c2[0]) ** 2 + (y - c2[1]) ** 2 < r2**2
            img += np.where(in1, grey[0], np.where(in2, grey[1], 10.0))
    img /= len(q) ** 2
    return img + 2.0 * np.random.default_rng(seed).standard_normal(shape)


def test_contours_lie_on_the_edges_of_bright_and_dark_grains_and_meet_at_their_contact():
    # a bright (soft-like) and a darker (rigid-like) disk, tangent: each contour at its own half level lies on
    # its edge (the frame's threshold put them +0.16 and -0.08 px off), and along the contact, where no edge
    # is seen, the bridged contours meet to the boundary error (the split between their pixels, followed, made
    # them overlap by ~0.8-1 px)
    from metrics.geometry import signed_distance

    c1, r1, r2 = np.array([70.3, 80.4]), 40.2, 55.7
    c2 = c1 + (r1 + r2) * np.array([np.cos(0.3), np.sin(0.3)])
    img = _two_disks(c1, r1, c2, r2)
    t = segment(img)
    assert len(t) == 2
    j = _match(t.centroids, np.array([c1, c2]))
    a, b = (t[int(np.flatnonzero(j == i)[0])].contour for i in (0, 1))
    touch = c1 + r1 * (c2 - c1) / (r1 + r2)
    for contour, c, r in ((a, c1, r1), (b, c2, r2)):
        free = np.hypot(*(contour - touch).T) > 15
        err = np.median(np.hypot(*(contour[free] - c).T) - r)
        assert abs(err) < 0.03, err
    gap = min(signed_distance(a, b).min(), signed_distance(b, a).min())
    assert abs(gap) < 0.25, gap



def test_particles_beyond_the_searches_are_recovered_by_their_features():
    """A jump of a whole radius between two frames (the view moves 50 px at once, as grains do in an avalanche)
    is beyond the prediction's searches (``search_margin``, ``max_jump``): the particles are found again by
    their features within ``recover_reach`` radii, to the same accuracy, and the next frame goes on from there.
    Without the recovery they are all flagged."""
    scene, frames = _scene(), _frames()
    width = 600
    starts = [60, 68, 76, 126, 134]
    seq = [frames[k][:, s : s + width] for k, s in enumerate(starts)]
    table = segment(seq[0])
    j = _match(table.centroids + [starts[0], 0], scene.centers)
    # the particles that stay inside the view (it moves 74 px to the right over the sequence)
    inside = np.array([p.contour[:, 0].min() > starts[-1] - starts[0] + 20 and not p.on_border for p in table])
    assert inside.sum() >= 8
    tracks = track(seq, table)
    for k in (3, 4):
        assert np.all(tracks.status[k, inside] == TrackStatus.OK), (k, tracks.status[k])
        truth = scene.pose(k).centroid[j] - [starts[k], 0]
        err = np.hypot(*(tracks.centroid[k] - truth).T)[inside]
        assert err.max() <= 0.1, (k, err.max())
        a_err = np.abs(tracks.angle[k] - scene.pose(k).angle[j])[inside]
        assert a_err.max() <= 0.05, (k, a_err.max())
    off = track(seq[:4], table, settings=TrackSettings(recover_reach=0.0))
    assert not np.any(off.status[3, inside] == TrackStatus.OK)


def test_a_squeezed_soft_grain_is_tracked_on_its_core():
    """A soft grain pressed at two opposite sides (a non-affine squeeze of its rim, up to 40 px, as between
    two neighbours under load) no longer fits one affine map over its whole mask: the searches flag it
    (correlation ~0.59). Its core (``core_erode``) still moves with the grain's translation, and tracks it to
    0.01 px; without the fallback the same frames are flagged."""
    from dataclasses import dataclass

    from synthetic.speckle import Field, make_speckle, render

    @dataclass(frozen=True)
    class Squeeze(Field):
        c: tuple
        R: float
        A: float
        t: tuple

        def displacement(self, X):
            d = X - np.asarray(self.c)
            w = 0.2 * self.R
            bump = np.exp(-(((self.R - np.abs(d[:, 0])) / w) ** 2)) * np.exp(-((d[:, 1] / (0.5 * self.R)) ** 2))
            return np.column_stack([-self.A * np.sign(d[:, 0]) * bump + self.t[0],
                                    0.5 * self.A * np.sign(d[:, 0]) * bump + self.t[1]])

    R, c = 60.0, (100.0, 100.0)
    sp = make_speckle((30, 170, 30, 170), seed=3, background=120)
    t = [(0.4 * k, 0.2 * k) for k in range(6)]
    region = lambda X: np.hypot(X[:, 0] - c[0], X[:, 1] - c[1]) <= R  # noqa: E731
    frames = [render(sp, (200, 200), Squeeze(c, R, A, t[k]), region=region, noise=2.0, seed=k)
              for k, A in enumerate([0, 8, 16, 24, 32, 40])]
    table = segment(frames[0], kinds=["soft"])
    off = track(frames, table, settings=TrackSettings(core_erode=0.0))
    assert np.all(off.status[4:, 0] != TrackStatus.OK)
    on = track(frames, table)
    assert np.all(on.status[:, 0] == TrackStatus.OK)
    assert np.abs(on.translation[4:, 0] - np.array(t[4:])).max() <= 0.01
    assert np.all(on.zncc[4:, 0] > 0.99)
