"""The segmentation's fast primitives (issue 11) give the pixels of the public functions they replace, and a
segmentation through them is the one through those functions, bit for bit.

Each primitive is compared with its public counterpart on random inputs with ties and plateaus (skimage's
watershed, h-maxima and grey reconstruction, OpenCV's whole-window erosion/dilation and distance transform,
ndimage's rank filters, find_contours, the exact distance transform's threshold); one test segments a rendered scene at the block level 1/3 once
with the primitives and once with the counterparts patched in, and asks for the same table."""

from __future__ import annotations

import sys

import cv2
import numpy as np
import pytest
import skimage.morphology as skm
from scipy import ndimage as ndi
from skimage.measure import find_contours
from skimage.measure._find_contours_cy import _get_contour_segments
from skimage.segmentation import watershed

import tracking.segment  # noqa: F401  (the module, not the function the package exports)
from synthetic.scene import make_scene
from tracking._morphology import (
    block_morphology,
    deeper_than,
    edge_segments,
    fill_holes,
    h_maxima,
    keep_largest,
    reconstruct_by_dilation,
)

seg = sys.modules["tracking.segment"]


def _blobs(rng, shape, sigma=3.0, fraction=0.5) -> np.ndarray:
    return ndi.gaussian_filter(rng.random(shape), sigma) > np.quantile(ndi.gaussian_filter(rng.random(shape),
                                                                                         sigma), 1 - fraction)


@pytest.mark.parametrize("seed", range(6))
def test_flood_is_skimage_watershed(seed):
    rng = np.random.default_rng(seed)
    shape = (int(rng.integers(20, 160)), int(rng.integers(20, 160)))
    fg = _blobs(rng, shape, fraction=0.6)
    dist = cv2.distanceTransform(fg.astype(np.uint8), cv2.DIST_L2, 5)  # float32 with many equal values
    region = fg & (rng.random(shape) < 0.97)
    first = region & (rng.random(shape) < 0.02)
    second = region & ~first & (rng.random(shape) < 0.02)
    second[0, :] = True  # markers outside the region are dropped, as watershed's markers * mask
    markers = np.zeros(shape, np.int32)
    markers[first], markers[second] = 1, 2
    ref = watershed(-dist, markers, mask=region)
    assert np.array_equal(seg._flood(dist, region, ((1, first), (2, second))), ref)
    assert np.array_equal(seg._flood(dist.astype(np.float64), region, markers), ref)


@pytest.mark.parametrize("seed", range(8))
def test_h_maxima_and_reconstruction_are_skimages(seed):
    rng = np.random.default_rng(seed)
    shape = (int(rng.integers(3, 90)), int(rng.integers(3, 90)))
    if seed % 2:
        img = ndi.distance_transform_edt(_blobs(rng, shape))
    else:
        img = np.round(rng.random(shape) * 6) / 2  # plateaus and ties
    if seed % 4 == 2:
        img = img.astype(np.float32)
    for h in (0.5, 1.0, 2.7):
        got = h_maxima(img, h)
        assert got.dtype == np.uint8 and np.array_equal(got, skm.h_maxima(img, h))
    seed_img = img - rng.random(shape) * 3
    rec = reconstruct_by_dilation(seed_img, img)
    assert rec.dtype == img.dtype and np.array_equal(rec, skm.reconstruction(seed_img, img, method="dilation"))
    with pytest.raises(ValueError, match="h = 0"):
        h_maxima(img, 0.0)
    with pytest.raises(TypeError, match="float"):
        h_maxima(img.astype(np.int32), 1.0)
    with pytest.raises(ValueError, match="one shape"):
        reconstruct_by_dilation(seed_img[1:], img)


@pytest.mark.parametrize(("f", "reach"), [(13, 14), (3, 4), (5, 3), (2, 7)])
def test_block_morphology_is_the_whole_window_call(f, reach):
    rng = np.random.default_rng(f * 100 + reach)
    blocks = _blobs(rng, (int(rng.integers(10, 60)), int(rng.integers(10, 60))), sigma=2.0)
    img = np.repeat(np.repeat(blocks, f, axis=0), f, axis=1)
    img = np.ascontiguousarray(img[: img.shape[0] - int(rng.integers(0, f)), : img.shape[1] - 1]).view(np.uint8)
    k = seg._disk(reach)
    for op in (cv2.erode, cv2.dilate):
        assert np.array_equal(seg._morph_blocks(op, img, k, blocks, f), op(img, k))


@pytest.mark.parametrize("seed", range(4))
def test_clearance_distance_is_exact_below_its_limit(seed):
    rng = np.random.default_rng(seed)
    shape = (int(rng.integers(70, 300)), int(rng.integers(70, 300)))
    img = (~_blobs(rng, shape, fraction=0.3)).view(np.uint8)  # 0: the sources
    full = cv2.distanceTransform(img, cv2.DIST_L2, 3)
    rows, cols = rng.integers(0, shape[0], 500), rng.integers(0, shape[1], 500)
    for limit in (seg.BRIDGE_CLEARANCE_PX, 1.2, 6.0):
        got = seg._chamfer_at(img, rows, cols, limit)
        ref = full[rows, cols]
        assert np.array_equal(got[ref < limit], ref[ref < limit]) and (got[ref >= limit] >= limit).all()


@pytest.mark.parametrize("seed", range(4))
def test_label_filters_are_ndimages(seed):
    rng = np.random.default_rng(seed)
    labels = ndi.label(_blobs(rng, (int(rng.integers(5, 120)), int(rng.integers(5, 120)))))[0]
    for size in (3, 7):
        assert np.array_equal(seg._label_filter(cv2.dilate, labels, size), ndi.maximum_filter(labels, size))
        assert np.array_equal(seg._label_filter(cv2.erode, labels, size), ndi.minimum_filter(labels, size))


def _clamped_segments(mask, grey, level, eps, sign=1.0):
    """The segments _subpixel_contour once drew: marching squares (skimage) over the padded window with the
    level +- eps inside / outside and the float32 grey (negated for dark particles) clamped to its side on
    the mask's edge pixels."""
    if sign < 0:
        grey = -np.asarray(grey, dtype=np.float32)
    m = np.ascontiguousarray(mask, dtype=bool)
    mp = np.pad(m, 1)
    g = np.where(mp, level + eps, level - eps)
    inner = g[1:-1, 1:-1]
    k3 = np.ones((3, 3), np.uint8)
    edge = (cv2.dilate(mp.view(np.uint8), k3) != cv2.erode(mp.view(np.uint8), k3))[1:-1, 1:-1].nonzero()
    v = np.asarray(grey[edge], dtype=np.float32)
    inner[edge] = np.where(m[edge], np.maximum(v, level + eps), np.minimum(v, level - eps))
    return _get_contour_segments(g, float(level), False, None)


def _largest_by_cv2(mask):
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask.view(np.uint8), connectivity=4)
    if n <= 2:
        return mask.copy()
    sizes = stats[:, cv2.CC_STAT_AREA].copy()
    sizes[0] = 0
    return lab == int(np.argmax(sizes))


@pytest.mark.parametrize("seed", range(8))
def test_edge_segments_are_marching_squares_on_the_clamped_window(seed):
    """Every dtype the contour is drawn on, with NaN, ties at the level, 16-bit levels where level + eps
    rounds to the level in float32, masks touching the window's edge, thin and 1-pixel windows."""
    rng = np.random.default_rng(seed)
    for trial in range(30):
        shape = (int(rng.integers(1, 120)), int(rng.integers(1, 120)))
        smooth = ndi.gaussian_filter(rng.random(shape), 1 + 2 * rng.random()) > 0.45 + 0.1 * rng.random()
        mask = smooth if trial % 3 else rng.random(shape) > 0.5
        kind = (seed + trial) % 4
        if kind == 0:
            grey, level = rng.integers(0, 256, shape).astype(np.uint8), 127.5
        elif kind == 1:
            grey, level = rng.integers(34990, 35010, shape).astype(np.uint16), 35000.5
        else:
            grey, level = (rng.random(shape) * 2).astype(np.float32 if kind == 2 else np.float64), 1.0
            grey[rng.random(shape) < 0.03] = np.nan
            grey[rng.random(shape) < 0.03] = 1.0
        assert edge_segments(mask, grey, level, 1e-3) == _clamped_segments(mask, grey, level, 1e-3)
        negated = -np.asarray(grey, dtype=np.float32)  # dark particles: the negated float32 window
        assert edge_segments(mask, grey, -level, 1e-3, -1.0) == _clamped_segments(mask, negated, -level, 1e-3)


@pytest.mark.parametrize("seed", range(6))
def test_row_run_hole_filling_and_largest_component_are_scipy_and_opencv(seed):
    rng = np.random.default_rng(seed)
    for trial in range(40):
        shape = (int(rng.integers(1, 90)), int(rng.integers(1, 90)))
        m = (ndi.gaussian_filter(rng.random(shape), 3 * rng.random()) > 0.3 + 0.4 * rng.random()) if trial % 2 \
            else rng.random(shape) > rng.random()
        filled = fill_holes(m)
        assert np.array_equal(filled, ndi.binary_fill_holes(m))
        assert np.array_equal(keep_largest(filled), _largest_by_cv2(filled))
    assert fill_holes(np.ones((4, 5), bool)).all() and not keep_largest(np.zeros((4, 5), bool)).any()


@pytest.mark.parametrize("seed", range(4))
def test_block_morphology_with_rectangles_and_flat_ellipses(seed):
    rng = np.random.default_rng(seed)
    for trial in range(25):
        f, r = int(rng.integers(1, 15)), int(rng.integers(0, 20))
        blocks = rng.random((int(rng.integers(1, 30)), int(rng.integers(1, 30)))) > 0.5
        img = np.repeat(np.repeat(blocks, f, axis=0), f, axis=1)
        img = np.ascontiguousarray(img[: img.shape[0] - int(rng.integers(0, f)),
                                       : img.shape[1] - int(rng.integers(0, f))]).view(np.uint8)
        shape = (2 * r + 1, 2 * int(rng.integers(0, 10)) + 1) if trial % 2 else (2 * r + 1, 2 * r + 1)
        k = cv2.getStructuringElement(cv2.MORPH_RECT if trial % 3 == 0 else cv2.MORPH_ELLIPSE, shape[::-1])
        for op in (cv2.erode, cv2.dilate):
            assert np.array_equal(block_morphology(blocks, f, img.shape, k, op is cv2.dilate), op(img, k))
    cross = cv2.getStructuringElement(cv2.MORPH_CROSS, (5, 5))
    assert block_morphology(np.ones((2, 2), bool), 3, (6, 6), cross, True) is not None  # rows centred: fine
    assert block_morphology(np.ones((2, 2), bool), 3, (6, 6), np.tri(5, dtype=np.uint8), True) is None


def test_contact_split_near_the_contacts_is_the_whole_windows():
    """A disk pressed by four neighbours in a window of several contact tiles: the split worked out in the
    tiles around the contacts gives the whole window's mask (joined with the particle's interior, as
    _refine joins them)."""
    rng = np.random.default_rng(2)
    h, w = 1400, 1300
    yy, xx = np.mgrid[:h, :w]
    lab = np.zeros((h, w), np.int32)
    lab[(yy - 700) ** 2 + (xx - 650) ** 2 <= 420**2] = 1
    # neighbours whose disks reach 4-16 px into the big one (drawn under it: the overlap stays its pixels)
    for i, (cy, cx, r) in enumerate([(700, 1075, 9), (130, 650, 160), (1240, 420, 175), (700, 190, 45)], start=2):
        reach = 420 + r - np.hypot(cy - 700, cx - 650)
        assert 4 <= reach <= 16
        lab[((yy - cy) ** 2 + (xx - cx) ** 2 <= r * r) & (lab == 0)] = i
    fg = (lab > 0) & (rng.random((h, w)) > 0.002)
    k = seg._disk(9)
    mine, other = (lab == 1).view(np.uint8), (lab > 1).astype(np.uint8)
    in_mine, in_other = cv2.erode(mine, k), cv2.erode(other, k)
    near = cv2.dilate(mine, k).view(bool) & ~in_other.view(bool) & fg
    zone = near & cv2.dilate(other, k).view(bool)
    whole = seg._split_contacts(fg, near.copy(), in_mine, in_other)
    tiled = seg._split_contacts_near(fg, near.copy(), in_mine, in_other, zone)
    inside = in_mine.view(bool)
    assert zone.any() and not np.array_equal(whole | inside, near | inside)  # the split gave pixels away
    assert np.array_equal(tiled | inside, whole | inside)  # the mask _refine makes of them


def _old_half_level(grey, own, sign, threshold, background):
    """The whole-window half level (before tracking._band): a float32 copy, a distance transform, masks."""
    g = grey.astype(np.float32)
    if sign < 0:
        np.negative(g, out=g)
    depth = cv2.distanceTransform(np.pad(own.view(np.uint8), 1), cv2.DIST_L2, 3)[1:-1, 1:-1]
    near, far = (depth > 1.0) & (depth <= 2.0), (depth > 2.0) & (depth <= 3.0)
    if near.any() and far.any():
        inside = float(1.75 * np.mean(g[near].astype(np.float64)) - 0.75 * np.mean(g[far].astype(np.float64)))
    else:
        inside = float(np.mean(g[own].astype(np.float64)))
    dilated = cv2.dilate(own.view(np.uint8), seg._disk(2)).view(bool)
    bg = g[~dilated & (g < threshold)]
    local = float(np.median(bg.astype(np.float64))) if bg.size >= 16 else background
    return 0.5 * (inside + local), g, depth


def _old_mask_at_level(g, own, level, threshold, depth):
    band = own & ~(depth > 2)
    m = own & ~(band & (g <= level))
    if level < threshold:
        ring = cv2.dilate(own.view(np.uint8), np.ones((3, 3), np.uint8)).view(bool) & ~own
        m |= ring & (g > level) & (g < threshold)
    return _fill_holes_and_keep_largest_by_scipy(m)


def _fill_holes_and_keep_largest_by_scipy(m):
    return _largest_by_cv2(ndi.binary_fill_holes(m))


@pytest.mark.parametrize("seed", range(8))
def test_edge_band_half_level_and_mask_are_the_whole_window_ones(seed):
    """Bright and dark particles, uint8 / uint16 / float32 / float64 windows, masks reaching the window's
    edge, with and without background pixels; the level's mask with the level above and below the
    threshold."""
    rng = np.random.default_rng(seed)
    for trial in range(12):
        shape = (int(rng.integers(5, 140)), int(rng.integers(5, 140)))
        own = seg._fill_and_keep_largest(ndi.gaussian_filter(rng.random(shape), 2 + 3 * rng.random()) > 0.5)
        if trial % 5 == 4:
            own[:] = True  # no background at all: the frame's
        kind = (seed + trial) % 4
        dtype = (np.uint8, np.uint16, np.float32, np.float64)[kind]
        top = 255 if kind == 0 else 60000
        grey = np.where(own, 0.7 * top, 0.3 * top) + rng.normal(0, 0.1 * top, shape)
        grey = np.clip(grey, 0, top).astype(dtype) if kind < 2 else (grey / top).astype(dtype)
        sign = -1.0 if trial % 2 else 1.0
        if sign < 0:
            grey = (top if kind < 2 else 1.0) - grey  # dark particles
        scale = top if kind < 2 else 1.0
        threshold, background = sign * 0.5 * scale, sign * 0.3 * scale
        want, g, depth = _old_half_level(grey, own, sign, threshold, background)
        assert seg._half_level(grey, own, sign, threshold, background) == want
        for level in (want, threshold + 0.05 * scale * sign, threshold - 0.05 * scale * sign):
            assert np.array_equal(seg._mask_at_level(grey, own, level, sign, threshold),
                                  _old_mask_at_level(g, own, level, threshold, depth))


def test_contour_segments_assembled_are_find_contours():
    rng = np.random.default_rng(5)
    g = ndi.gaussian_filter(rng.random((120, 170)), 4)
    level = float(np.median(g))
    ref = find_contours(g, level)
    got = seg._assemble_contours(_get_contour_segments(g, level, False, None))
    assert len(got) == len(ref) > 1 and all(np.array_equal(a, b) for a, b in zip(got, ref, strict=True))


def test_segmentation_through_the_fast_primitives_is_the_public_functions_one(monkeypatch):
    """Block level 1/3 (every primitive of the coarse split and of the refinement runs), touching grains."""
    scene = make_scene(px_per_mm=14.0, box_mm=(90.0, 60.0), n_steps=1, seed=4)
    frame = scene.render(0)
    fast = seg.segment(frame, coarse_factor=3, threads=1)

    def flood(dist, region, seeds):
        markers = seeds
        if not isinstance(seeds, np.ndarray):
            markers = np.zeros(region.shape, np.int32)
            for label, where in seeds:
                markers[where] = label
        return watershed(-dist, markers, mask=region)

    monkeypatch.setattr(seg, "_flood", flood)
    monkeypatch.setattr(seg, "_morph_blocks", lambda op, img, k, blocks, f: op(img, k))
    monkeypatch.setattr(seg, "h_maxima", skm.h_maxima)
    monkeypatch.setattr(seg, "_label_filter",
                        lambda op, lab, size: (ndi.maximum_filter if op is cv2.dilate else ndi.minimum_filter)(lab, size))
    monkeypatch.setattr(seg, "_chamfer_at", lambda img, r, c, limit: cv2.distanceTransform(
        np.ascontiguousarray(img[0 : img.shape[0], 0 : img.shape[1]]), cv2.DIST_L2, 3)[r, c])
    monkeypatch.setattr(seg, "edge_segments", _clamped_segments)
    monkeypatch.setattr(seg, "fill_holes", ndi.binary_fill_holes)
    monkeypatch.setattr(seg, "keep_largest", _largest_by_cv2)
    monkeypatch.setattr(seg, "block_morphology", lambda *a: None)
    monkeypatch.setattr(seg, "CONTACT_TILE_PX", 10**9)  # the whole window's split
    monkeypatch.setattr(seg, "_half_level", lambda grey, band, sign, thr, bg: _old_half_level(grey, band.own, sign,
                                                                                             thr, bg)[0])

    def mask_at_level(grey, band, level, sign, threshold):
        _, g, depth = _old_half_level(grey, band.own, sign, threshold, 0.0)
        return _old_mask_at_level(g, band.own, level, threshold, depth)

    monkeypatch.setattr(seg, "_mask_at_level", mask_at_level)
    monkeypatch.setattr(seg, "deeper_than", lambda m, r: cv2.distanceTransform(
        np.pad(m.astype(np.uint8), 1), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1] > r)
    slow = seg.segment(frame, coarse_factor=3, threads=1)
    assert len(fast) == len(slow) == scene.n_particles
    for a, b in zip(fast, slow, strict=True):
        assert a.bbox == b.bbox and a.kind == b.kind and a.area == b.area and a.grey_mean == b.grey_mean
        assert np.array_equal(a.centroid, b.centroid) and np.array_equal(a.mask_bits, b.mask_bits)
        assert np.array_equal(a.contour, b.contour)


@pytest.mark.parametrize("seed", range(6))
def test_deeper_than_is_the_exact_distance_transform_threshold(seed):
    rng = np.random.default_rng(seed)
    shape = (int(rng.integers(1, 140)), int(rng.integers(1, 140)))
    m = ndi.gaussian_filter(rng.random(shape), 1 + 3 * rng.random()) > 0.4 + 0.2 * rng.random()
    dist = cv2.distanceTransform(np.pad(m.astype(np.uint8), 1), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]
    for r in (0, 1, 3, 7, 30):
        assert np.array_equal(deeper_than(m, r), dist > r)
    with pytest.raises(ValueError, match="radius"):
        deeper_than(m, 1.5)
