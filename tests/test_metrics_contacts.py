"""Contacts and coordination against plane geometry."""

from __future__ import annotations

import numpy as np
import pytest

from metrics import Box, contact_length_along, coordination, find_contacts


def circle(radius, centre=(0.0, 0.0), n=3000):
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return np.asarray(centre) + radius * np.stack([np.cos(t), np.sin(t)], axis=1)


def flattened_disk(radius, cut, *, n=3000, mirror=False, centre=(0.0, 0.0)):
    """A disk of radius R cut flat by the chord x = cut (0 < cut < R), densely sampled along arc and chord."""
    beta = np.arccos(cut / radius)
    t = np.linspace(beta, 2.0 * np.pi - beta, n)
    arc = radius * np.stack([np.cos(t), np.sin(t)], axis=1)
    h = radius * np.sin(beta)
    spacing = radius * (2.0 * np.pi - 2.0 * beta) / n
    nf = max(int(2 * h / spacing), 2)
    y = np.linspace(-h, h, nf + 2)[1:-1]
    chord = np.stack([np.full(nf, cut), y], axis=1)
    p = np.vstack([arc, chord])
    if mirror:
        p = p * np.array([-1.0, 1.0])
    return p + np.asarray(centre)


@pytest.mark.parametrize("overlap", [2.0, 10.0, 40.0])  # px by which the two disks are pressed together
@pytest.mark.parametrize("tol", [0.25, 1.0])
def test_contact_length_of_two_flattened_disks_matches_geometry(overlap, tol):
    R = 950.0  # px, a 20 mm grain
    D = 2.0 * R - overlap  # centre distance; each disk is flattened by overlap / 2
    a = flattened_disk(R, D / 2)
    b = flattened_disk(R, D / 2, mirror=True, centre=(D, 0.0))
    c = find_contacts([a, b], tolerance=tol)
    assert c.n_contacts == 1 and tuple(c.pairs[0]) == (0, 1)
    # geometry: the flat contact is the chord 2 R sin(beta), cos(beta) = D / 2R. Beyond each chord end the
    # arc of a at angle theta > beta lies |P(theta) - c_b| - R from b (its nearest point is on b's arc), which
    # reaches tol at cos(theta*) = (D^2 - 2 R tol - tol^2) / (2 R D): R (theta* - beta) more at each end
    beta = np.arccos(D / (2 * R))
    theta = np.arccos((D**2 - 2 * R * tol - tol**2) / (2 * R * D))
    want = 2.0 * R * np.sin(beta) + 2.0 * R * (theta - beta)
    assert c.lengths[0] == pytest.approx(want, rel=1e-3)
    # relative length over the mean (equivalent-area) diameter, or over the diameters given
    assert c.relative_lengths[0] == pytest.approx(c.lengths[0] / (2.0 * R), rel=2e-2)
    c2 = find_contacts([a, b], tolerance=tol, diameters=np.array([1900.0, 2900.0]))
    assert c2.relative_lengths[0] == pytest.approx(c2.lengths[0] / 2400.0, rel=1e-12)
    np.testing.assert_allclose(c.locations[0], [D / 2, 0.0], atol=1.0)


def test_tangent_and_separated_disks():
    R, tol = 500.0, 2.0
    a = circle(R)
    # tangent disks (D = 2R): same geometry as above with beta = 0, cos(theta*) = (4R^2 - 2R tol - tol^2) / 4R^2
    c = find_contacts([a, circle(R, (2 * R, 0.0))], tolerance=tol)
    theta = np.arccos((4 * R**2 - 2 * R * tol - tol**2) / (4 * R**2))
    assert c.lengths == pytest.approx([2.0 * R * theta], rel=1e-3)
    assert 2.0 * R * theta == pytest.approx(2.0 * np.sqrt(R * tol), rel=1e-2)  # the docstring's estimate
    # a gap wider than the tolerance: no contact; a gap just inside: a contact
    assert find_contacts([a, circle(R, (2 * R + 1.05 * tol, 0.0))], tolerance=tol).n_contacts == 0
    assert find_contacts([a, circle(R, (2 * R + 0.95 * tol, 0.0))], tolerance=tol).n_contacts == 1


def test_overlapping_boundaries_count_as_contact():
    R = 400.0
    # interpenetrating circles (boundary error): the boundary inside the other particle counts
    D = 2 * R - 20.0
    c = find_contacts([circle(R), circle(R, (D, 0.0))], tolerance=0.0)
    # each circle's arc inside the other subtends 2 arcsin(h / R), h the half chord: length 2 R arcsin(h / R)
    h = np.sqrt(R**2 - (D / 2) ** 2)
    assert c.lengths[0] == pytest.approx(2.0 * R * np.arcsin(h / R), rel=1e-3)


def test_a_gap_within_the_boundaries_error_is_a_contact_of_the_length_they_show():
    """``gap``: two boundaries that come within it are in contact even where they do not overlap (their
    length, within ``tolerance`` 0, is then 0); overlapping ones keep their overlap's length; a wider gap, or
    gap 0, is no contact. Likewise at a wall."""
    R = 400.0
    a = circle(R)
    near = [a, circle(R, (2 * R + 0.1, 0.0))]
    assert find_contacts(near, tolerance=0.0).n_contacts == 0
    c = find_contacts(near, tolerance=0.0, gap=0.2)
    assert c.n_contacts == 1 and c.lengths[0] == 0.0
    assert c.locations[0] == pytest.approx([R + 0.05, 0.0], abs=0.05)
    assert find_contacts(near, tolerance=0.0, gap=0.05).n_contacts == 0
    D = 2 * R - 20.0
    over = [a, circle(R, (D, 0.0))]
    assert find_contacts(over, tolerance=0.0, gap=0.2).lengths == pytest.approx(
        find_contacts(over, tolerance=0.0).lengths, rel=1e-12)
    box = Box(-R - 0.1, 10 * R, -5 * R, 5 * R)  # the x_min wall 0.1 from the disk
    assert find_contacts([a], box=box, tolerance=0.0).walls == ()
    w = find_contacts([a], box=box, tolerance=0.0, gap=0.2)
    assert w.walls == ("x_min",) and w.wall_lengths[0] == 0.0
    with pytest.raises(ValueError, match="gap"):
        find_contacts(near, gap=-1.0)


def test_wall_contact_of_a_disk_flattened_against_the_piston():
    R, cut = 900.0, 880.0
    p = flattened_disk(R, cut, centre=(1000.0, 1200.0))  # flat face at x = 1880
    box = Box(0.0, 1880.0, 0.0, 5000.0)
    c = find_contacts([p], box=box, tolerance=0.5)
    assert c.walls == ("x_max",)
    # chord 2 R sin(beta), cos(beta) = cut / R; the arc is within tol of the wall while R cos(theta) >= cut - tol
    beta, theta = np.arccos(cut / R), np.arccos((cut - 0.5) / R)
    want = 2.0 * R * np.sin(beta) + 2.0 * R * (theta - beta)
    assert c.wall_lengths[0] == pytest.approx(want, rel=1e-3)
    assert c.wall_relative_lengths[0] == pytest.approx(c.wall_lengths[0] / (2 * R), rel=2e-2)
    assert find_contacts([p], box=box.with_piston(1890.0), tolerance=0.5).walls == ()


def test_contact_length_along_interpolates_the_ends():
    sq = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    # distance below the tolerance (1) only at vertex 0, rising linearly along both incident edges
    d = np.array([0.0, 2.0, 5.0, 2.0])
    assert contact_length_along(sq, d, 1.0) == pytest.approx(5.0 + 5.0)


def test_coordination_with_rattlers_removed_iteratively():
    R = 100.0
    # a triangle of three mutually touching disks (0, 1, 2), disk 3 touching 2 only, disk 4 touching 3 only,
    # disk 5 far away: 4 has one contact and goes first, then 3 is left with one contact and goes too
    h = np.sqrt(3.0) * R
    centres = [(0.0, 0.0), (2 * R, 0.0), (R, h), (R, h + 2 * R), (R, h + 4 * R), (5000.0, 0.0)]
    boundaries = [circle(R, c, n=1500) for c in centres]
    c = find_contacts(boundaries, tolerance=1.0)
    assert sorted(map(tuple, c.pairs.tolist())) == [(0, 1), (0, 2), (1, 2), (2, 3), (3, 4)]
    co = coordination(c)
    assert co.z == pytest.approx(2 * 5 / 6)
    np.testing.assert_array_equal(co.rattlers, [False, False, False, True, True, True])
    assert co.z_no_rattlers == pytest.approx(2 * 3 / 3)
    assert co.n_contacts_no_rattlers == 3
    # with a wall holding disk 4 and 3 - 4 - wall forms a chain: 4 has 2 contacts (walls count in the rule)
    box = Box(-5000.0, 10000.0, -5000.0, h + 5 * R)
    cw = find_contacts(boundaries, box=box, tolerance=1.0)
    assert cw.walls == ("y_max",) and cw.wall_particles.tolist() == [4]
    cow = coordination(cw)
    np.testing.assert_array_equal(cow.rattlers, [False, False, False, False, False, True])
    assert cow.z_no_rattlers == pytest.approx(2 * 5 / 5)
    assert coordination(cw, include_walls=True).z_no_rattlers == pytest.approx((2 * 5 + 1) / 5)
