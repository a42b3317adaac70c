"""Segmentation's full-resolution work split over threads, with cheaper primitives: the same particles as
the ones they replaced (scipy's hole filling and labelling, the whole clamped window for the contour), with
any thread count."""

from __future__ import annotations

import sys

import cv2
import numpy as np
import pytest
from scipy import ndimage as ndi
from skimage.measure import find_contours

import tracking.segment  # noqa: F401  (the module, not the function the package exports)
from synthetic.scene import make_scene
from tests.naive import subpixel_contour_levels

seg = sys.modules["tracking.segment"]


def _blobby_mask(rng, shape) -> np.ndarray:
    """Disks of several sizes with speckle holes and specks: edges, holes, several components."""
    img = np.zeros(shape, np.uint8)
    for _ in range(6):
        c = (int(rng.integers(0, shape[1])), int(rng.integers(0, shape[0])))
        cv2.circle(img, c, int(rng.integers(20, min(shape) // 3)), 1, -1)
    flip = rng.random(shape) < 0.002
    img[flip] ^= 1
    return img


@pytest.mark.parametrize("seed", range(4))
def test_hole_filling_and_largest_component_are_scipys(seed):
    rng = np.random.default_rng(seed)
    m = rng.random((int(rng.integers(50, 400)), int(rng.integers(50, 400)))) < 0.62
    assert np.array_equal(seg._fill_holes(m), ndi.binary_fill_holes(m))
    filled = ndi.binary_fill_holes(m)
    lab, n = ndi.label(filled)
    size = np.bincount(lab.ravel())
    size[0] = 0
    assert np.array_equal(seg._fill_and_keep_largest(m), lab == np.argmax(size))
    assert not seg._fill_holes(np.zeros((5, 7), bool)).any()


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.float32])
def test_contour_and_grey_statistics_from_the_edge_pixels_only(dtype):
    rng = np.random.default_rng(3)
    shape = (230, 310)
    mask = seg._fill_and_keep_largest(_blobby_mask(rng, shape).astype(bool))
    scale = 257 if dtype == np.uint16 else 1
    grey = (rng.integers(60, 200, shape) * scale).astype(dtype)
    level = 127.3 * scale
    new = seg._subpixel_contour(grey, mask, level, (0.0, 0.0))
    # the contour of the whole clamped window (before smoothing), smoothed the same way
    old = max(find_contours(subpixel_contour_levels(grey, mask, level), level), key=len)
    old = seg.smooth_contour(np.column_stack([old[:, 1] - 1, old[:, 0] - 1]), seg.CONTOUR_SMOOTHING_PX)
    assert np.array_equal(new, old)
    mean, std = seg._grey_stats(grey, mask)
    v = grey[mask].astype(np.float64)
    assert mean == pytest.approx(v.mean(), rel=1e-12) and std == pytest.approx(v.std(), rel=1e-10)


def test_segmentation_is_the_same_with_any_thread_count(monkeypatch, caplog):
    """Refined at full resolution (block level 1/3), one thread, three, or as many as the memory allows."""
    scene = make_scene(px_per_mm=14.0, box_mm=(90.0, 60.0), n_steps=1, seed=4)
    frame = scene.render(0)
    one = seg.segment(frame, coarse_factor=3, threads=1)
    three = seg.segment(frame, coarse_factor=3, threads=3)
    assert one.coarse_factor == 3 and len(one) == scene.n_particles == len(three)
    monkeypatch.setattr(seg, "REFINE_MEMORY_BYTES", 2.5 * seg._BYTES_PER_WINDOW_PX * 420**2)  # two windows
    with caplog.at_level("INFO", logger="tracking.segment"):
        capped = seg.segment(frame, coarse_factor=3, threads=3)
    assert "2 windows refined at once (of 3 threads)" in caplog.text
    assert all(np.array_equal(a.mask_bits, b.mask_bits) for a, b in zip(capped, three, strict=True))
    for a, b in zip(one, three, strict=True):
        assert a.bbox == b.bbox and a.kind == b.kind and a.area == b.area
        assert np.array_equal(a.centroid, b.centroid) and np.array_equal(a.mask_bits, b.mask_bits)
        assert np.array_equal(a.contour, b.contour) and a.grey_mean == b.grey_mean
    d = np.hypot(*(one.centroids[:, None, :] - scene.centers[None, :, :]).transpose(2, 0, 1)).min(axis=1)
    assert d.max() < 0.5  # and they are the scene's particles
    with pytest.raises(ValueError, match="threads"):
        seg.segment(frame, threads=0)
