"""Contacts and coordination against plane geometry."""

from __future__ import annotations

import numpy as np
import pytest

from metrics import Box, contact_length_along, coordination, find_contacts
from metrics.contacts import Contacts, loadable, subset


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


def test_facet_outlines_share_the_lens_of_two_soft_grains_and_follow_a_rigid_one_and_the_walls():
    from metrics import facet_outlines, polygon_area
    from metrics.geometry import signed_distance

    a, b = circle(50.0, (0.0, 0.0), n=2000), circle(50.0, (96.0, 0.0), n=2000)  # overlap 4 px
    ca, cb = facet_outlines([a, b], ["soft", "soft"])
    # equal grains: the common facet is the plane halfway, x = 48, and neither outline enters the other (to
    # 0.08 px at the tips of the lens, where the halfway points of the two arcs part: 2 % of the overlap)
    moved = np.any(ca != a, axis=1)
    assert moved.sum() > 10 and np.allclose(ca[moved, 0], 48.0, atol=0.05)
    assert signed_distance(ca, cb).min() > -0.1 and signed_distance(cb, ca).min() > -0.1
    # the lens (counted twice before) is shared: one grain loses half of it
    lens = polygon_area(a) + polygon_area(b) - 2 * polygon_area(ca)
    assert lens > 0 and abs(polygon_area(ca) - polygon_area(cb)) < 1e-6
    # a small soft grain against a larger one: the facet bows into the larger grain (Hertz, equal materials)
    small, big = circle(30.0, (0.0, 0.0), n=2000), circle(60.0, (88.0, 0.0), n=2000)
    cs, _ = facet_outlines([small, big], ["soft", "soft"])
    facet = cs[np.any(cs != small, axis=1)]
    assert facet[:, 0].max() > facet[np.argmax(np.abs(facet[:, 1])), 0] + 0.1
    # soft against rigid: onto the rigid outline, which stays; against a wall: onto the wall
    r = circle(50.0, (96.0, 0.0), n=2000)
    cs, cr = facet_outlines([a, r], ["soft", "rigid"], Box(-48.0, 200.0, -100.0, 100.0))
    assert np.array_equal(cr, r)
    assert signed_distance(cs, r).min() > -1e-6
    assert cs[:, 0].min() >= -48.0 and np.sum(cs[:, 0] == -48.0) > 10
    # apart: nothing changes; two rigid grains: nothing either; kinds must match the outlines
    far = circle(50.0, (200.0, 0.0))
    assert all(np.array_equal(x, y) for x, y in zip(facet_outlines([a, far], ["soft", "soft"]), [a, far], strict=True))
    assert all(np.array_equal(x, y) for x, y in zip(facet_outlines([a, b], ["rigid", "rigid"]), [a, b], strict=True))
    with pytest.raises(ValueError, match="kinds"):
        facet_outlines([a, b], ["soft"])


def test_lengths_from_outlines_where_they_overlap_else_the_boundaries():
    from metrics import lengths_from_outlines

    a, b, c = circle(50.0, (0.0, 0.0)), circle(50.0, (100.1, 0.0)), circle(50.0, (0.0, 100.1))
    box = Box(-50.0, 300.0, -300.0, 300.0)
    found = find_contacts([a, b, c], box=box, gap=0.2)  # two light contacts (0.1 px gaps), two on a wall
    assert found.pairs.tolist() == [[0, 1], [0, 2]] and found.walls == ("x_min", "x_min")
    # grain 0's outline lies 1 px out towards grain 1 (its bulge): that pair's length is the overlap's
    a_out = a * np.where(a[:, :1] > 25.0, 51.0 / 50.0, 1.0)  # within 60 degrees of the x axis
    got = lengths_from_outlines(found, [a_out, b, c], box=box, diameters=np.full(3, 100.0))
    h = np.sqrt(51.0**2 - ((100.1**2 + 51.0**2 - 50.0**2) / (2 * 100.1)) ** 2)
    assert got.lengths[0] == pytest.approx(2 * h, rel=0.02)  # the chord of the two arcs, radii 51 and 50
    assert got.lengths[1] == found.lengths[1]  # no overlap: the boundaries' length
    np.testing.assert_allclose(got.relative_lengths, got.lengths / 100.0)
    # the wall: grain 0's outline does not cross x = -50, so the wall contact keeps its length
    assert got.wall_lengths.tolist() == found.wall_lengths.tolist()
    assert got.pairs is found.pairs and got.walls == found.walls
    with pytest.raises(ValueError, match="outlines"):
        lengths_from_outlines(found, [a, b])


# ------------------------------------------------------------------------------------------ force balance
def _contacts(pairs, wall_particles, walls, n, locations=None, wall_locations=None) -> Contacts:
    pairs = np.array(pairs, np.int64).reshape(-1, 2)
    k, w = len(pairs), len(wall_particles)
    return Contacts(pairs=pairs, lengths=np.ones(k), relative_lengths=np.ones(k),
                    locations=np.zeros((k, 2)) if locations is None else np.asarray(locations, float),
                    wall_particles=np.array(wall_particles, np.int64), walls=tuple(walls), wall_lengths=np.ones(w),
                    wall_relative_lengths=np.ones(w),
                    wall_locations=np.zeros((w, 2)) if wall_locations is None else np.asarray(wall_locations, float),
                    arcs=(), tolerance=0.0, n_particles=n)


def test_a_contact_counts_where_an_equilibrium_can_load_it():
    """`metrics.contacts.loadable`: a straight chain between two walls holds; without its far wall, or kinked
    (frictionless), nothing in it can press; a disc wedged in a right-angled corner holds from friction 1."""
    row = np.array([[10.0, 0.0], [30.0, 0.0], [50.0, 0.0]])
    chain = _contacts([[0, 1], [1, 2]], [0, 2], ["x_min", "x_max"], 3)
    pairs, walls = loadable(chain, row)
    assert pairs.all() and walls.all()
    # the end grain has one contact: it cannot be pressed, so neither can the rest (the rule cascades)
    pairs, walls = loadable(_contacts([[0, 1], [1, 2]], [0], ["x_min"], 3), row)
    assert not pairs.any() and not walls.any()
    # the middle grain pushed 30 degrees off the line: its two contacts do not face each other
    kinked = row + np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 11.5]])
    assert not loadable(chain, kinked)[0].any()
    # 2 degrees off: within the balance's slack (BALANCE_SLACK, the error of a contact's direction)
    bent = row + np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 20.0 * np.tan(np.deg2rad(2.0))]])
    assert loadable(chain, bent)[0].all()
    # a disc against the left and top walls: the two forces are at 90 degrees, each 45 degrees off the chord
    # between the contact points, so friction must reach tan 45 = 1
    corner = _contacts([], [0, 0], ["x_min", "y_min"], 1, wall_locations=[[0.0, 10.0], [10.0, 0.0]])
    centre = np.array([[10.0, 10.0]])
    assert not loadable(corner, centre, friction=0.0)[1].any()
    assert not loadable(corner, centre, friction=0.9, slack=0.0)[1].any()
    assert loadable(corner, centre, friction=1.1, slack=0.0)[1].all()
    # kept contacts as a Contacts; bad input refused
    kept = subset(chain, np.array([True, False]), np.array([False, True]))
    assert kept.pairs.tolist() == [[0, 1]] and kept.wall_particles.tolist() == [2] and kept.walls == ("x_max",)
    with pytest.raises(ValueError, match="friction"):
        loadable(chain, row, friction=-1.0)
    with pytest.raises(ValueError, match="centers"):
        loadable(chain, row[:2])


def test_support_carries_force_without_being_counted():
    """`loadable(support=)`: a chain whose middle contact the boundaries missed (a fraction of a pixel apart)
    holds when that pair may carry force, which is neither decided nor returned; a support pair cannot make
    an unbalanced grain balance by itself (one that pulls), and the support's size is checked."""
    row = np.array([[10.0, 0.0], [30.0, 0.0], [50.0, 0.0]])
    broken = _contacts([[1, 2]], [0, 2], ["x_min", "x_max"], 3)  # the 0-1 contact missed
    assert not loadable(broken, row)[0].any() and not loadable(broken, row)[1].any()
    near = _contacts([[0, 1]], [], [], 3)
    pairs, walls = loadable(broken, row, support=near)
    assert pairs.tolist() == [True] and walls.tolist() == [True, True]
    # grain 2 pressed by its wall alone, the support on the wrong side of it (between 0 and 1): no balance
    lone = _contacts([], [2], ["x_max"], 3)
    assert not loadable(lone, row, support=near)[1].any()
    # with friction: the disc wedged in a corner, one wall a decided contact, the other support
    left = _contacts([], [0], ["x_min"], 1, wall_locations=[[0.0, 10.0]])
    top = _contacts([], [0], ["y_min"], 1, wall_locations=[[10.0, 0.0]])
    centre = np.array([[10.0, 10.0]])
    assert not loadable(left, centre, friction=1.1, slack=0.0)[1].any()
    assert loadable(left, centre, friction=1.1, slack=0.0, support=top)[1].tolist() == [True]
    assert not loadable(left, centre, friction=0.9, slack=0.0, support=top)[1].any()
    with pytest.raises(ValueError, match="support"):
        loadable(broken, row, support=_contacts([[0, 1]], [], [], 4))


def test_a_pressed_piston_widens_the_balance_support_until_it_loads():
    """`metrics.observables._balanced`: three discs in a row between the left wall and the piston, the middle
    pair 0.45 px apart (missed by the contact rule and beyond the support gap, 0.3 px): the balance alone loads
    nothing (the middle disc is pressed from one side); with the force log showing the piston pressed, the
    support widens to twice the gap and every found contact is kept, the missed pair still not counted; not
    pressed, nothing is kept (no false load from the wider support)."""
    from metrics import MetricsSettings
    from metrics.contacts import contacts_by_rules
    from metrics.observables import _balanced

    t = np.linspace(0, 2 * np.pi, 2000, endpoint=False)
    circle = 20.0 * np.stack([np.cos(t), np.sin(t)], axis=1)
    xs = [19.95, 59.9, 59.9 + 40.45]
    bounds = [circle + (x, 50.0) for x in xs]
    box = Box(0.0, xs[2] + 19.95, 0.0, 100.0)
    settings = MetricsSettings(box=(box.x_min, box.x_max, box.y_min, box.y_max), piston_wall="x_max",
                               force_balance=True, contact_tolerance=0.0, contact_gap=0.2,
                               balance_support_gap=0.3)
    diam = np.full(3, 40.0)
    found, near = contacts_by_rules(bounds, [(0.0, 0.2, 0.0), (0.0, 0.3, 0.0)], box=box, diameters=diam)
    assert found.pairs.tolist() == [[0, 1]] and sorted(found.walls) == ["x_max", "x_min"]
    centers = np.array([[x, 50.0] for x in xs])
    pairs, walls = _balanced(found, near, centers, bounds, box, diam, settings, 0, pressed=False)
    assert not pairs.any() and not walls.any()
    pairs, walls = _balanced(found, near, centers, bounds, box, diam, settings, 0, pressed=True)
    assert pairs.all() and walls.all() and len(pairs) == 1
    # a pair farther than the widest support (0.3 x 4 = 1.2 px): nothing to load, as before
    far = [circle + (x, 50.0) for x in (19.95, 59.9, 59.9 + 41.5)]
    box2 = Box(0.0, 59.9 + 41.5 + 19.95, 0.0, 100.0)
    found2, near2 = contacts_by_rules(far, [(0.0, 0.2, 0.0), (0.0, 0.3, 0.0)], box=box2, diameters=diam)
    pairs, walls = _balanced(found2, near2, np.array([[x, 50.0] for x in (19.95, 59.9, 101.4)]), far, box2, diam,
                             settings, 0, pressed=True)
    assert not pairs.any() and not walls.any()


def test_polygon_kernels_match_their_numpy_definitions():
    """dic.kernels.polygons (the contact search's loops) against whole-array numpy: the near-vertex mask bit
    for bit, the extent's box and longest edge exactly and its disc holding every vertex, the touching length
    to rounding, on jagged random polygons with distances that touch, cross, sit exactly at the tolerance,
    and NaN."""
    from dic.kernels.polygons import extent, near_vertices, touching_length
    from tests import naive

    rng = np.random.default_rng(7)
    for trial in range(20):
        m = int(rng.integers(3, 400))
        t = np.sort(rng.uniform(0, 2 * np.pi, m))
        p = np.stack([np.cos(t), np.sin(t)], axis=1) * rng.uniform(5, 50, (m, 1)) + rng.normal(0, 100, 2)
        x0, y0 = rng.uniform(-60, 60, 2) + p.mean(axis=0)
        x1, y1 = x0 + rng.uniform(0, 80), y0 + rng.uniform(0, 80)
        c, r2 = p.mean(axis=0) + rng.normal(0, 10, 2), rng.uniform(0, 3000) if trial % 4 else np.inf
        want = (np.all((p >= (x0, y0)) & (p <= (x1, y1)), axis=1) & (np.sum((p - c) ** 2, axis=1) <= r2))
        got = near_vertices(p, x0, y0, x1, y1, c[0], c[1], r2).view(bool)
        assert np.array_equal(got, want)

        e = extent(p)
        assert np.array_equal(e[:4], np.concatenate([p.min(axis=0), p.max(axis=0)]))
        np.testing.assert_allclose(e[4:6], p.mean(axis=0), rtol=0, atol=1e-12)
        assert np.all(np.hypot(*(p - e[4:6]).T) <= e[6] * (1 + 1e-12))
        assert e[7] == np.max(np.hypot(*(np.roll(p, -1, axis=0) - p).T))

        d = rng.normal(0, 1, m)
        d[rng.random(m) < 0.2] = 0.3  # exactly at the tolerance below
        for tol in (0.0, 0.3, -0.5):
            want_l = naive.touching_length(p, d, tol)
            assert touching_length(p, d, tol) == pytest.approx(want_l, rel=1e-13, abs=1e-12)
            assert contact_length_along(p, d, tol) == pytest.approx(want_l, rel=1e-13, abs=1e-12)
        d[m // 2] = np.nan
        assert np.isnan(touching_length(p, d, 0.3)) == np.isnan(naive.touching_length(p, d, 0.3))


def test_contacts_by_rules_finds_what_each_rule_finds_alone():
    """One search for several rules (the contacts and the force balance's support gap) gives, rule by rule,
    what find_contacts gives with that rule alone: pairs, walls, lengths, locations and arcs."""
    from metrics.contacts import contacts_by_rules

    rng = np.random.default_rng(3)
    polys, x = [], 0.0
    for g in (-1.0, 0.1, 0.25, -0.3, 0.6, 5.0):  # a row of disks: overlapping, a fraction of a pixel apart, far
        r = rng.uniform(18, 25)
        polys.append(circle(r, (x + r, 30.0), n=700))
        x += 2 * r + g
    box = Box(float(min(p[:, 0].min() for p in polys)) + 0.5, x + 0.05, 4.0, 80.0)
    rules = [(0.0, 0.2, 0.0), (0.0, 0.3, 0.0), (0.5, None, 0.0), (1.0, 0.2, 2.0)]
    together = contacts_by_rules(polys, rules, box=box)
    assert len(together) == len(rules)
    for (tol, gap, min_length), got in zip(rules, together, strict=True):
        alone = find_contacts(polys, box=box, tolerance=tol, gap=gap, min_length=min_length)
        assert np.array_equal(got.pairs, alone.pairs) and got.walls == alone.walls
        assert np.array_equal(got.wall_particles, alone.wall_particles)
        np.testing.assert_array_equal(got.lengths, alone.lengths)
        np.testing.assert_array_equal(got.wall_lengths, alone.wall_lengths)
        np.testing.assert_array_equal(got.locations, alone.locations)
        assert len(got.arcs) == len(alone.arcs) and all(np.array_equal(a, b) for a, b in zip(got.arcs, alone.arcs, strict=True))
    assert len(together[1].pairs) > len(together[0].pairs)  # the wider gap finds more: the rules differ here
