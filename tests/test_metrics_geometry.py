"""Polygons, asphericity, the box and the packing fraction, against closed-form geometry."""

from __future__ import annotations

import numpy as np
import pytest

from metrics import (
    Box,
    asphericity,
    packing_fraction,
    polygon_area,
    polygon_centroid,
    polygon_perimeter,
    shape_descriptors,
    signed_distance,
)


def ellipse(a, b, m, *, phase=0.0, angle=0.0, centre=(0.0, 0.0)):
    t = phase + np.linspace(0.0, 2.0 * np.pi, m, endpoint=False)
    p = np.stack([a * np.cos(t), b * np.sin(t)], axis=1)
    c, s = np.cos(angle), np.sin(angle)
    return p @ np.array([[c, s], [-s, c]]) + np.asarray(centre)


def ramanujan_perimeter(a, b):
    """Ramanujan's second approximation of the perimeter of an ellipse."""
    h = ((a - b) / (a + b)) ** 2
    return np.pi * (a + b) * (1.0 + 3.0 * h / (10.0 + np.sqrt(4.0 - 3.0 * h)))


@pytest.mark.parametrize("aspect", [1.0, 1.1, 1.5, 2.0, 3.0])
def test_asphericity_of_sampled_ellipses_matches_ramanujan(aspect):
    rng = np.random.default_rng(12)
    b = 900.0  # px, a 20 mm grain at 2400 dpi
    a = aspect * b
    expected = ramanujan_perimeter(a, b) ** 2 / (4.0 * np.pi * np.pi * a * b)
    for _ in range(5):
        p = ellipse(a, b, 200, phase=rng.uniform(0, 2 * np.pi), angle=rng.uniform(0, np.pi),
                    centre=rng.uniform(0, 20000, 2))  # fmt: skip
        assert abs(asphericity(p) / expected - 1.0) <= 1e-3
    # and it does not simply return ~1: an ellipse of aspect 2 is clearly aspherical
    if aspect >= 2.0:
        assert asphericity(ellipse(a, b, 200)) > 1.15


def test_circle_polygon_asphericity_closed_form():
    m = 200
    p = ellipse(50.0, 50.0, m)
    assert asphericity(p) == pytest.approx(m / np.pi * np.tan(np.pi / m), rel=1e-12)


def test_area_perimeter_centroid_of_a_rectangle_any_orientation():
    rect = np.array([[1.0, 2.0], [5.0, 2.0], [5.0, 4.0], [1.0, 4.0]])
    for p in (rect, rect[::-1], np.vstack([rect, rect[:1]])):  # both orientations, repeated closing vertex
        assert polygon_area(p) == pytest.approx(8.0)
        assert polygon_perimeter(p) == pytest.approx(12.0)
        np.testing.assert_allclose(polygon_centroid(p), [3.0, 3.0])
    area, perim, asph = shape_descriptors([rect, ellipse(3.0, 3.0, 400)])
    np.testing.assert_allclose(area[0], 8.0)
    np.testing.assert_allclose(perim[1], 6.0 * np.pi, rtol=1e-4)
    np.testing.assert_allclose(asph[0], 144.0 / (32.0 * np.pi))


def test_bad_polygons_are_refused():
    with pytest.raises(ValueError):
        polygon_area(np.zeros((2, 2)))
    with pytest.raises(ValueError):
        polygon_area(np.array([[0, 0], [1, 0], [np.nan, 1]]))
    with pytest.raises(ValueError):
        polygon_area(np.zeros((4, 3)))


def test_signed_distance_to_a_square():
    sq = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    # densify the edges so the nearest-vertex search sees short edges
    t = np.linspace(0, 1, 20, endpoint=False)[:, None]
    dense = np.concatenate([a + t * (b - a) for a, b in zip(sq, np.roll(sq, -1, axis=0), strict=True)])
    pts = np.array([[5.0, 5.0], [5.0, -2.0], [12.0, 5.0], [13.0, 14.0], [9.0, 5.0], [-1.0, -1.0]])
    want = np.array([-5.0, 2.0, 2.0, 5.0, -1.0, np.sqrt(2.0)])
    for poly in (dense, dense[::-1]):
        np.testing.assert_allclose(signed_distance(pts, poly), want, atol=1e-12)


def test_packing_fraction_of_a_square_lattice_and_a_bidisperse_arrangement():
    # 5 x 4 disks of radius r on a square lattice of pitch 2r fill a 10r x 8r box: phi = pi / 4
    r = 150.0
    centres = [(r + 2 * r * i, r + 2 * r * j) for i in range(5) for j in range(4)]
    disks = [ellipse(r, r, 720, centre=c) for c in centres]
    box = Box(0.0, 10 * r, 0.0, 8 * r)
    area, _, _ = shape_descriptors(disks)
    assert packing_fraction(area, box) == pytest.approx(np.pi / 4, rel=1e-4)
    # bidisperse (the letter's 20 / 30 mm grains in px), analytic areas: phi = sum(pi r_i^2) / (W H)
    radii = np.array([945.0, 1417.5, 945.0, 1417.5, 945.0, 1417.5])
    box = Box(100.0, 100.0 + 25510.0, 50.0, 50.0 + 19087.0)
    want = np.pi * np.sum(radii**2) / (25510.0 * 19087.0)
    assert packing_fraction(np.pi * radii**2, box) == pytest.approx(want, rel=1e-12)
    # moving the piston inward by 10 % of the length raises phi by 1 / 0.9
    moved = box.with_piston(box.x_max - 0.1 * box.width, wall="x_max")
    assert packing_fraction(np.pi * radii**2, moved) == pytest.approx(want / 0.9, rel=1e-12)
    assert packing_fraction(np.pi * radii**2, moved.area) == pytest.approx(want / 0.9, rel=1e-12)


def test_packing_fraction_with_a_failed_particle_is_nan_and_box_is_validated():
    assert np.isnan(packing_fraction([1.0, np.nan], 10.0))
    with pytest.raises(ValueError):
        Box(0.0, 0.0, 0.0, 1.0)
    with pytest.raises(ValueError):
        Box(0.0, 1.0, 0.0, 1.0).with_piston(0.5, wall="left")
    b = Box(0.0, 10.0, 0.0, 5.0)
    assert b.length("x") == 10.0 and b.length("y") == 5.0
    np.testing.assert_allclose(b.inward_distance(np.array([[9.0, 1.0], [11.0, 1.0]]), "x_max"), [1.0, -1.0])
