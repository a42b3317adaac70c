"""Per-particle ROIs: ROI <-> frame maps, pixels, masks and the DIC starting guess, against the truth."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest
from scipy import ndimage as ndi

from dic.rotation import polar_rotation
from synthetic.scene import make_scene
from tracking import extract_roi, extract_rois, segment, track
from tracking.motion import ParticleMotion

STEP = 6


@lru_cache(maxsize=1)
def _setup():
    scene = make_scene(px_per_mm=4.0, box_mm=(130.0, 90.0), n_steps=STEP, seed=4)
    f0, fk = scene.render(0), scene.render(STEP)
    table = segment(f0)
    tracks = track([f0, fk], table)
    d = np.hypot(*(table.centroids[:, None] - scene.centers[None]).transpose(2, 0, 1))
    return scene, f0, fk, table, tracks, d.argmin(axis=1)


def _pick(kind: str) -> int:
    scene, _, _, table, tracks, _ = _setup()
    for i, p in enumerate(table):
        if p.kind == kind and not p.on_border and tracks.ok[1, i]:
            return i
    raise AssertionError(f"no {kind} particle")


def _zncc(a: np.ndarray, b: np.ndarray) -> float:
    a = a - a.mean()
    b = b - b.mean()
    return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))


@pytest.mark.parametrize("correct", ["none", "translation", "rigid"])
@pytest.mark.parametrize("kind", ["rigid", "soft"])
def test_roi_maps_pixels_and_mask(correct, kind):
    scene, f0, fk, table, tracks, j = _setup()
    i = _pick(kind)
    p = table[i]
    motion = tracks.motion(1, i)
    roi = extract_roi(fk, p, motion, correct=correct, margin=12)
    h, w = roi.image.shape
    assert roi.mask.shape == (h, w) and roi.valid.shape == (h, w) and roi.mask.dtype == bool
    # maps round-trip
    rng = np.random.default_rng(0)
    pts = rng.uniform([0, 0], [w - 1, h - 1], (200, 2))
    np.testing.assert_allclose(roi.frame_to_roi(roi.roi_to_frame(pts)), pts, atol=1e-9)
    # pixels: exact copies, or the cubic B-spline resampling of the frame at the mapped points
    ii, jj = np.nonzero(roi.valid)
    if correct == "rigid":
        assert roi.image.dtype == np.float32
        x = roi.roi_to_frame(np.column_stack([jj, ii]))
        coef = ndi.spline_filter(fk.astype(np.float64), order=3, mode="mirror")
        ref = ndi.map_coordinates(coef, [x[:, 1], x[:, 0]], order=3, prefilter=False, mode="mirror")
        inner = (x[:, 0] > 4) & (x[:, 1] > 4) & (x[:, 0] < fk.shape[1] - 5) & (x[:, 1] < fk.shape[0] - 5)
        np.testing.assert_allclose(roi.image[ii, jj][inner], ref[inner], atol=1e-3)
    else:
        assert roi.image.dtype == fk.dtype
        ox, oy = (int(v) for v in roi.origin)
        np.testing.assert_array_equal(roi.to_frame[:2, :2], np.eye(2))
        np.testing.assert_array_equal(roi.image[ii, jj], fk[ii + oy, jj + ox])
    # mask: the true particle region (pixel centres mapping back inside the reference disk)
    x = roi.roi_to_frame(np.column_stack([jj, ii]))
    X = scene.field(j[i], STEP).inverse(x)
    rho = np.hypot(*(X - scene.centers[j[i]]).T)
    truth = rho < scene.radii[j[i]]
    edge = np.abs(rho - scene.radii[j[i]]) < 1.5
    agree = roi.mask[ii, jj] == truth
    assert agree[~edge].all()


@pytest.mark.parametrize("kind", ["rigid", "soft"])
def test_init_displacement_matches_truth(kind):
    scene, f0, fk, table, tracks, j = _setup()
    i = _pick(kind)
    p = table[i]
    ref_roi = extract_roi(f0, p, margin=12)
    assert isinstance(ref_roi.motion, ParticleMotion) and np.allclose(
        ref_roi.init_displacement(p.centroid), 0
    )
    field = scene.field(j[i], STEP)
    # reference points inside the particle, in frame coordinates
    yy, xx = np.nonzero(p.mask)
    X = np.column_stack([xx, yy])[::25] + np.array(p.bbox[:2], dtype=np.float64)
    u_true = field.displacement(X)
    for correct in ("none", "translation", "rigid"):
        roi = extract_roi(fk, p, tracks.motion(1, i), correct=correct, margin=12)
        u = roi.init_displacement(X)
        assert np.abs(u - u_true).max() < 0.06
        # in ROI coordinates: reference-ROI point + u lands on the same material point in this ROI
        P = ref_roi.frame_to_roi(X)
        u_roi = roi.init_displacement(P, reference_roi=ref_roi)
        np.testing.assert_allclose(roi.roi_to_frame(P + u_roi), field.forward(X), atol=0.06)
        G = roi.init_gradient(len(P), reference_roi=ref_roi)
        assert G.shape == (len(P), 2, 2)
        if correct == "rigid":
            # corrected ROI: the particle sits as in the reference ROI up to its deformation, i.e. what is
            # left is the stretch U of the true F = R U about the centroid (none for a rigid particle)
            F = scene.pose(STEP).F[j[i]]
            U = polar_rotation(F).T @ F
            c = ref_roi.frame_to_roi(np.asarray(p.centroid)[None])[0]
            stretch = (P - c) @ (U - np.eye(2)).T
            assert np.abs(u_roi - stretch).max() < 0.06
            assert kind == "rigid" or np.abs(stretch).max() > 0.5  # the soft grain's stretch is not negligible
            both = ref_roi.mask & roi.mask
            both = ndi.binary_erosion(both, iterations=3)
            assert _zncc(ref_roi.image[both].astype(float), roi.image[both].astype(float)) > (
                0.95 if kind == "rigid" else 0.5
            )
    if kind == "rigid":
        np.testing.assert_allclose(G, 0.0, atol=2e-3)


def test_extract_rois_iterates_tracked_particles():
    scene, f0, fk, table, tracks, j = _setup()
    motions = [tracks.motion(1, i) for i in range(len(table))]
    motions[0] = ParticleMotion(motions[0].center, np.full(2, np.nan), np.eye(2))  # a lost one is skipped
    rois = list(extract_rois(fk, table, motions, correct="translation"))
    assert len(rois) == len(table) - 1
    assert [r.particle for r in rois] == list(table.ids[1:])
    assert all(r.mask.any() for r in rois)
    ref = list(extract_rois(f0, table))
    assert len(ref) == len(table)
    with pytest.raises(ValueError):
        extract_roi(fk, table[0], motions[0])
    with pytest.raises(ValueError):
        extract_roi(fk, table[1], motions[1], correct="affine")


def test_dic_points_are_the_grid_nodes_inside_the_eroded_mask():
    """`dic_points`: every node of the frame's grid (any origin, any step) whose pixel is farther than `rim`
    from the background and the ROI's border, in row-major order, and that eroded mask."""
    from tracking import dic_points

    rng = np.random.default_rng(1)
    for _ in range(100):
        h, w = (int(x) for x in rng.integers(5, 100, 2))
        mask = rng.random((h, w)) < 0.9
        origin = (float(rng.integers(-50, 50)), float(rng.integers(-50, 50)))
        step, rim = int(rng.integers(1, 9)), float(rng.choice([0.0, 1.0, 2.5, 3.0]))
        pts, inner = dic_points(mask, origin, step, rim)
        # the eroded mask, by brute force: no background (or outside) pixel within rim
        pad = np.pad(mask, 4)
        yy, xx = np.mgrid[-4:5, -4:5]
        disk = (yy**2 + xx**2) <= rim * rim
        want = np.ones((h, w), bool)
        for dy, dx in zip(yy[disk], xx[disk], strict=True):
            want &= pad[4 + dy:4 + dy + h, 4 + dx:4 + dx + w]
        assert np.array_equal(inner, want)
        ys, xs = np.nonzero(want & ((np.arange(h)[:, None] + int(origin[1])) % step == 0)
                            & ((np.arange(w)[None, :] + int(origin[0])) % step == 0))
        assert np.array_equal(pts, np.column_stack([xs, ys]) + np.asarray(origin))
