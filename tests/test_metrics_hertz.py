"""metrics.hertz: the 2-D Hertz field of a soft grain's contacts (closed forms, force balance) and the spread
of the von Mises measure it adds to a grain's points."""

from __future__ import annotations

import numpy as np
import pytest

from dic.strain import right_cauchy_green, von_mises
from metrics import Contacts
from metrics.fields import cell_areas, particle_strain
from metrics.hertz import ContactZone, contact_zones, hertz_strain, zone_strain_stats

NU = 0.5


def _stress(e: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Plane-stress Hooke's law back from the strains per unit p0/E: stresses per unit p0."""
    sx = (e[..., 0] + NU * e[..., 1]) / (1 - NU**2)
    sz = (e[..., 1] + NU * e[..., 0]) / (1 - NU**2)
    return sx, sz, e[..., 2] / (1 + NU)


def test_hertz_strain_matches_the_closed_forms_on_the_surface_and_the_axis():
    a = 2.0
    x = np.linspace(-1.9, 1.9, 39)
    sx, sz, t = _stress(hertz_strain(x, np.zeros_like(x), a, NU))
    p = np.sqrt(1 - (x / a) ** 2)  # the pressure under the contact, per unit p0
    np.testing.assert_allclose(sz, -p, atol=1e-12)
    np.testing.assert_allclose(sx, -p, atol=1e-12)  # frictionless: sigma_x = -p on the surface
    np.testing.assert_allclose(t, 0.0, atol=1e-12)
    out = np.array([-5.0, -2.5, 2.5, 5.0])  # beyond the contact the free surface carries nothing
    np.testing.assert_allclose(np.stack(_stress(hertz_strain(out, np.zeros(4), a, NU))), 0.0, atol=1e-12)
    z = np.linspace(0.0, 10.0, 21)
    sx, sz, t = _stress(hertz_strain(np.zeros_like(z), z, a, NU))
    np.testing.assert_allclose(sz, -a / np.sqrt(a * a + z * z), rtol=1e-12)
    np.testing.assert_allclose(sx, -((a * a + 2 * z * z) / np.sqrt(a * a + z * z) - 2 * z) / a, rtol=1e-9,
                               atol=1e-12)
    np.testing.assert_allclose(t, 0.0, atol=1e-12)
    # the shear is odd in x, the normal strains even
    e1, e2 = hertz_strain(np.array([0.7, 3.0]), np.array([1.1, 0.4]), a), hertz_strain(np.array([-0.7, -3.0]),
                                                                                      np.array([1.1, 0.4]), a)
    np.testing.assert_allclose(e1[:, :2], e2[:, :2], rtol=1e-12)
    np.testing.assert_allclose(e1[:, 2], -e2[:, 2], rtol=1e-12)
    with pytest.raises(ValueError, match="half-width"):
        hertz_strain(x, x, 0.0)


def test_hertz_stresses_are_the_flamant_integral_of_the_pressure_and_in_equilibrium():
    """Off the axis: the stresses equal the Flamant (line-load) integral of the pressure (Johnson 1985, eq.
    2.15-2.17, z into the body), shear sign included, satisfy equilibrium and the strains compatibility."""
    a = 1.0
    s = np.linspace(-a, a, 400_001)
    p = np.sqrt(np.clip(1 - (s / a) ** 2, 0, None))
    for x, z in [(0.5, 0.3), (-0.5, 0.3), (1.5, 0.5), (0.2, 1.0), (-3.0, 0.7)]:
        d = x - s
        D = (d * d + z * z) ** 2
        want = (-2 * z / np.pi * np.trapezoid(p * d * d / D, s), -2 * z**3 / np.pi * np.trapezoid(p / D, s),
                -2 * z * z / np.pi * np.trapezoid(p * d / D, s))
        np.testing.assert_allclose(_stress(hertz_strain(np.array(x), np.array(z), a)), want, atol=2e-6)

    def f(x, z):
        return np.array(_stress(hertz_strain(np.array(x), np.array(z), a)), dtype=float)

    h = 1e-5
    for x, z in [(0.5, 0.3), (1.5, 0.5), (-0.7, 1.2)]:
        dx, dz = (f(x + h, z) - f(x - h, z)) / (2 * h), (f(x, z + h) - f(x, z - h)) / (2 * h)
        assert abs(dx[0] + dz[2]) < 1e-8 and abs(dx[2] + dz[1]) < 1e-8
        h2 = 1e-3
        e = [hertz_strain(np.array(x + i * h2), np.array(z + j * h2), a) for i in (-1, 0, 1) for j in (-1, 0, 1)]
        exx_zz = (e[5][0] - 2 * e[4][0] + e[3][0]) / h2**2
        ezz_xx = (e[7][1] - 2 * e[4][1] + e[1][1]) / h2**2
        exz_xz = (e[8][2] - e[6][2] - e[2][2] + e[0][2]) / (4 * h2 * h2)
        assert abs(exx_zz + ezz_xx - 2 * exz_xz) < 1e-5


@pytest.mark.parametrize("depth", [0.3, 1.0, 3.0])
def test_hertz_stresses_carry_the_contact_force_at_every_depth(depth):
    """The load pi a p0 / 2 crosses every plane z = const: int sigma_z dx = -pi a / 2 (per unit p0), and
    the shear integrates to 0."""
    a = 1.5
    x = np.linspace(-3000.0, 3000.0, 1_200_001)
    _, sz, t = _stress(hertz_strain(x, np.full_like(x, depth * a), a, NU))
    assert np.trapezoid(sz, x) == pytest.approx(-np.pi * a / 2, rel=2e-4)
    assert abs(np.trapezoid(t, x)) < 1e-9


def _contacts(pairs, lengths, locations, walls=(), wall_particles=(), wall_lengths=(), wall_locations=()):
    k, w = len(pairs), len(wall_particles)
    return Contacts(pairs=np.array(pairs, dtype=np.int64).reshape(k, 2), lengths=np.array(lengths, float),
                    relative_lengths=np.zeros(k), locations=np.array(locations, float).reshape(k, 2),
                    wall_particles=np.array(wall_particles, dtype=np.int64), walls=tuple(walls),
                    wall_lengths=np.array(wall_lengths, float), wall_relative_lengths=np.zeros(w),
                    wall_locations=np.array(wall_locations, float).reshape(w, 2), arcs=(), tolerance=0.0,
                    n_particles=4)


def test_contact_zones_place_each_contact_and_scale_it_by_what_it_presses_on():
    t = np.linspace(0, 2 * np.pi, 360, endpoint=False)
    contour = 20.0 * np.column_stack([np.cos(t), np.sin(t)]) + [100.0, 100.0]
    boundary = contour + [3.0, -1.0]  # the grain moved by (3, -1): locations are found on the moved contour
    kinds = ("soft", "soft", "rigid", "soft")
    diameters = np.array([40.0, 60.0, 60.0, 40.0])
    c = _contacts([(0, 1), (0, 2), (0, 3), (1, 2)], [6.0, 4.0, 0.0, 5.0],
                  [[123.0, 99.0], [103.0, 119.0], [83.0, 99.0], [200.0, 200.0]],
                  walls=("y_min",), wall_particles=(0,), wall_lengths=(8.0,), wall_locations=[[103.0, 79.0]])
    zones = contact_zones(0, c, kinds, diameters, boundary, contour)
    assert len(zones) == 3  # the pair of no length and the pair without the grain are left out
    soft, rigid, wall = zones
    np.testing.assert_allclose(soft.direction, [1.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(rigid.direction, [0.0, 1.0], atol=1e-9)
    np.testing.assert_allclose(wall.direction, [0.0, -1.0], atol=1e-9)
    rs = 20.0 * 30.0 / 50.0
    assert (soft.half_width, rigid.half_width, wall.half_width) == (3.0, 2.0, 4.0)
    assert soft.strain_scale == pytest.approx(3.0 / (4 * rs))  # E* = E / 2 against another soft grain
    assert rigid.strain_scale == pytest.approx(2.0 / (2 * rs))
    assert wall.strain_scale == pytest.approx(4.0 / (2 * 20.0))
    assert contact_zones(0, c, kinds, diameters, np.full_like(boundary, np.nan), contour) == []


def _zone_tensor_exact(Y, centre, R, zones):
    """The zones' strain at ``Y`` in the frame's axes, assembled here on its own: ``Q e Q^T`` with ``Q`` the
    columns ``t`` (counter-clockwise tangent) and ``n`` (inward normal), ``x`` the arc from each contact."""
    out = np.zeros((len(Y), 2, 2))
    for k, y in enumerate(Y):
        r = y - centre
        rho = np.hypot(*r)
        er = r / rho
        Q = np.column_stack([[-er[1], er[0]], -er])
        for zn in zones:
            phi = np.arctan2(zn.direction[0] * r[1] - zn.direction[1] * r[0], zn.direction @ r)
            tt, nn, tn = hertz_strain(np.array(R * phi), np.array(R - rho), zn.half_width, NU) * zn.strain_scale
            out[k] += Q @ np.array([[tt, tn], [tn, nn]]) @ Q.T
    return out


def test_zone_tensor_is_the_local_strain_turned_into_the_frame():
    from metrics.hertz import _zone_tensor

    rng = np.random.default_rng(1)
    zones = [ContactZone(np.array([1.0, 0.0]), 5.0, 0.06), ContactZone(np.array([-0.6, -0.8]), 3.0, 0.05)]
    Y = rng.uniform(-38, 38, (200, 2))
    Y = Y[np.hypot(*Y.T) < 39.5]
    np.testing.assert_allclose(_zone_tensor(Y, np.zeros(2), 40.0, zones, NU), _zone_tensor_exact(Y, np.zeros(2), 40.0,
                                                                                                  zones), atol=1e-15)


def test_zone_samples_cover_the_union_of_overlapping_zones_once_in_any_order():
    """A wide contact with a narrow one beside it (and one on top of it): the samples stand for the union of
    the regions (6 half-widths of arc either side and of depth), counted once, whatever the zones' order."""
    from metrics.hertz import _zone_samples

    R, centre = 40.0, np.zeros(2)
    big = ContactZone(np.array([1.0, 0.0]), 5.0, 0.06)
    for small in (ContactZone(np.array([np.cos(0.2), np.sin(0.2)]), 0.5, 0.01),
                  ContactZone(np.array([1.0, 0.0]), 0.3, 0.01), ContactZone(np.array([0.0, 1.0]), 2.0, 0.02)):
        h = 0.1
        g = np.arange(-R + h / 2, R, h)
        P = np.column_stack([v.ravel() for v in np.meshgrid(g, g)])
        P = P[np.hypot(*P.T) < R]
        inside = np.zeros(len(P), dtype=bool)
        for zn in (big, small):
            r = P
            phi = np.arctan2(zn.direction[0] * r[:, 1] - zn.direction[1] * r[:, 0], r @ zn.direction)
            ext = min(6 * zn.half_width, R)
            inside |= (np.abs(R * phi) < ext) & (R - np.hypot(*r.T) < ext)
        union = inside.sum() * h * h
        for order in ([big, small], [small, big]):
            _, area, _ = _zone_samples(centre, R, order, 7.0)
            assert area.sum() == pytest.approx(union, rel=0.02)


#: the disc of the zone-statistics tests: radius 40 px, points every 7 px at least 3 px inside its edge, two
#: contacts, a uniform squeeze
DISC_R = 40.0
DISC_ZONES = (ContactZone(np.array([1.0, 0.0]), 5.0, 0.06), ContactZone(np.array([-0.6, -0.8]), 3.0, 0.05))
DISC_BULK = np.array([[-0.01, 0.0], [0.0, 0.004]])


def _disc():
    """Contour, points and the exact von Mises measure over the whole disc (0.2 px samples) of its zones."""
    R, centre = DISC_R, np.zeros(2)
    t = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    contour = R * np.column_stack([np.cos(t), np.sin(t)])
    g = np.arange(-R, R + 1, 7.0)
    P = np.column_stack([a.ravel() for a in np.meshgrid(g, g)])
    P = P[np.hypot(*P.T) < R - 3]
    h = 0.2
    s = np.arange(-R + h / 2, R, h)
    Y = np.column_stack([a.ravel() for a in np.meshgrid(s, s)])
    return contour, P, Y[np.hypot(*Y.T) < R]


@pytest.mark.parametrize("n_zones", [1, 2])
def test_zone_strain_stats_recover_the_spread_of_an_exact_hertz_field(n_zones):
    """A disc whose points (every 7 px, 3 px inside the edge) read the exact field, a uniform squeeze plus
    the Hertz fields of its contacts: the grain's spread, sampled densely over the whole disc, is what the
    zones give from the points, where the points alone fall well short of it; the mean moves little."""
    R, centre = DISC_R, np.zeros(2)
    contour, P, Y = _disc()
    zones = list(DISC_ZONES[:n_zones])
    bulk = DISC_BULK
    grad = bulk + _zone_tensor_exact(P, centre, R, zones)
    v = von_mises(right_cauchy_green(bulk + _zone_tensor_exact(Y, centre, R, zones)))
    w = cell_areas(P, contour)
    got = zone_strain_stats(P, grad, w, contour, 2 * R, zones)
    alone = particle_strain(grad, weights=w)
    assert got.std == pytest.approx(v.std(), rel=0.04)  # 1.6 % and 1.5 % off
    assert alone.std < 0.7 * v.std()  # what the points see without the zones: 62 % and 60 %
    assert abs(got.mean - v.mean()) < 0.05 * abs(v.mean() - 1)
    assert got.n_valid == len(P) and got.weight == pytest.approx(w.sum())
    # no zone: the points' own statistics
    none = zone_strain_stats(P, grad, w, contour, 2 * R, [])
    assert none.mean == pytest.approx(alone.mean, rel=1e-12) and none.std == pytest.approx(alone.std, rel=1e-9)
    # the grain turned by 20 degrees as a whole (F -> Q F): the same statistics (the zones' strain turns with it)
    c, s_ = np.cos(0.35), np.sin(0.35)
    Q = np.array([[c, -s_], [s_, c]])
    turned = zone_strain_stats(P, Q @ (grad + np.eye(2)) - np.eye(2), w, contour, 2 * R, zones)
    assert turned.mean == pytest.approx(got.mean, rel=1e-12) and turned.std == pytest.approx(got.std, rel=1e-9)
    # weights that are not the cells' areas (one or two valid points, or all 0): nothing to add the zones to
    one = np.zeros(len(P), dtype=np.int8) + 3
    one[0] = 0
    assert zone_strain_stats(P, grad, w, contour, 2 * R, zones, status=one).std == 0.0
    flat = zone_strain_stats(P, grad, np.zeros(len(P)), contour, 2 * R, zones)
    assert flat.std == pytest.approx(particle_strain(grad).std, rel=1e-9)
    with pytest.raises(ValueError, match="finite"):
        zone_strain_stats(P, grad, np.full(len(P), np.nan), contour, 2 * R, zones)


def test_a_point_reads_the_zones_strain_as_its_strain_window_does():
    """Points that read the Hertz field through a 20 px strain window (their gradients the window's weighted
    mean of it): given the window, the zones give the grain's spread from them; taken as reading the field
    where they stand, they fall short."""
    R, centre, W = DISC_R, np.zeros(2), 20.0
    contour, P, Y = _disc()
    zones, bulk = list(DISC_ZONES), DISC_BULK
    T = _zone_tensor_exact(P, centre, R, zones)
    d2 = np.sum((P[:, None, :] - P[None, :, :]) ** 2, axis=2)
    wt = np.where(d2 <= W * W, W * W - d2, 0.0)
    grad = bulk + np.einsum("ij,jkl->ikl", wt, T) / wt.sum(1)[:, None, None]
    v = von_mises(right_cauchy_green(bulk + _zone_tensor_exact(Y, centre, R, zones)))
    w = cell_areas(P, contour)
    read = zone_strain_stats(P, grad, w, contour, 2 * R, zones, window=W)
    at = zone_strain_stats(P, grad, w, contour, 2 * R, zones)
    assert read.std == pytest.approx(v.std(), rel=0.05)
    assert at.std < 0.93 * v.std()
    assert zone_strain_stats(P, grad, w, contour, 2 * R, [], window=W).std == pytest.approx(
        particle_strain(grad, weights=w).std, rel=1e-12)
