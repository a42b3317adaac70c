"""A particle's visible edge along the normals of a predicted outline (tracking.edges), on rendered disks."""

from __future__ import annotations

import numpy as np
import pytest

from synthetic.speckle import make_speckle, render
from tracking.edges import edge_offsets

C1, R1 = np.array([60.0, 60.0]), 40.0  # a 20 mm grain at 4 px/mm
C2, R2 = C1 + np.array([R1 + 30.0, 0.0]), 30.0  # its neighbour, touching it at x = 100
THRESHOLD = 90.0  # between the background (10) and the grain (speckle of mean ~175)


def _circle(c, r, m=400):
    t = np.linspace(0.0, 2.0 * np.pi, m, endpoint=False)
    return c + r * np.column_stack([np.cos(t), np.sin(t)])


def _frame(neighbour: bool, *, noise: float = 2.0, dark: bool = False):
    sp = make_speckle((0, 200, 0, 130), density=0.05, radius=(1.0, 1.8), amplitude=(60, 120), background=120.0,
                      seed=3)

    def region(X):
        inside = np.hypot(*(X - C1).T) < R1
        if neighbour:
            inside |= np.hypot(*(X - C2).T) < R2
        return inside

    img = render(sp, (130, 200), region=region, outside=10.0, noise=noise, bits=None, seed=4)
    return 255.0 - img if dark else img


@pytest.mark.parametrize("shift", [-2.0, 0.0, 1.5])
def test_edge_of_a_speckled_disk_is_found_from_an_outline_off_by_pixels(shift):
    img = _frame(False)
    outline = _circle(C1, R1 + shift)
    t = edge_offsets(img, (0.0, 0.0), outline, THRESHOLD)
    assert np.isfinite(t).mean() > 0.97
    err = t[np.isfinite(t)] + shift  # the true edge lies at -shift along the normals
    # the speckle at the edge moves each crossing (the segmentation's contours wander as much); no bias
    assert abs(err.mean()) < 0.03, err.mean()
    assert np.sqrt(np.mean(err**2)) < 0.12, np.sqrt(np.mean(err**2))


def test_no_edge_where_a_neighbour_touches_and_the_same_edge_elsewhere():
    img = _frame(True)
    outline = _circle(C1, R1 + 0.5)
    t = edge_offsets(img, (0.0, 0.0), outline, THRESHOLD)
    angle = np.degrees(np.arctan2(outline[:, 1] - C1[1], outline[:, 0] - C1[0]))
    contact = np.abs(angle) < 8.0  # the neighbour covers the normals there: no background beyond the edge
    assert not np.isfinite(t[contact]).any()
    far = np.abs(angle) > 60.0
    assert np.isfinite(t[far]).mean() > 0.97
    assert abs(np.nanmean(t[far]) + 0.5) < 0.03


def test_window_origin_dark_particles_and_an_outline_outside_the_window():
    img = _frame(False, dark=True)
    outline = _circle(C1, R1 - 1.0)
    x0, y0 = 15, 12
    t = edge_offsets(img[y0:, x0:], (float(x0), float(y0)), outline, 255.0 - THRESHOLD, sign=-1.0)
    ok = np.isfinite(t)
    assert ok.mean() > 0.9  # the normals that leave the window at its top and left have no edge
    assert abs(np.mean(t[ok]) - 1.0) < 0.03
    # nothing to find: a predicted outline far from any edge, and too few vertices
    assert not np.isfinite(edge_offsets(img, (0.0, 0.0), _circle(C1, 15.0), 255.0 - THRESHOLD, sign=-1.0)).any()
    assert np.isnan(edge_offsets(img, (0.0, 0.0), outline[:2], THRESHOLD)).all()
