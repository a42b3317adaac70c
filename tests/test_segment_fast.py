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
from skimage.segmentation import watershed

import tracking.segment  # noqa: F401  (the module, not the function the package exports)
from synthetic.scene import make_scene
from tracking._morphology import deeper_than, h_maxima, reconstruct_by_dilation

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


def test_contour_segments_assembled_are_find_contours():
    rng = np.random.default_rng(5)
    g = ndi.gaussian_filter(rng.random((120, 170)), 4)
    level = float(np.median(g))
    ref = find_contours(g, level)
    got = seg._assemble_contours(seg._get_contour_segments(g, level, False, None))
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
    monkeypatch.setattr(seg, "_chamfer_at", lambda img, r, c, limit: cv2.distanceTransform(img, cv2.DIST_L2, 3)[r, c])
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
