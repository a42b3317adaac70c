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
    from metrics.hertz import _zone_tensor

    return _zone_tensor(Y, centre, R, zones, NU)


@pytest.mark.parametrize("n_zones", [1, 2])
def test_zone_strain_stats_recover_the_spread_of_an_exact_hertz_field(n_zones):
    """A disc whose points (every 7 px, 3 px inside the edge) read the exact field, a uniform squeeze plus
    the Hertz fields of its contacts: the grain's spread, sampled densely over the whole disc, is what the
    zones give from the points, where the points alone fall well short of it; the mean moves little."""
    R, centre = 40.0, np.array([0.0, 0.0])
    t = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    contour = R * np.column_stack([np.cos(t), np.sin(t)])
    g = np.arange(-R, R + 1, 7.0)
    P = np.column_stack([a.ravel() for a in np.meshgrid(g, g)])
    P = P[np.hypot(*P.T) < R - 3]
    zones = [ContactZone(np.array([1.0, 0.0]), 5.0, 0.06), ContactZone(np.array([-0.6, -0.8]), 3.0, 0.05)][:n_zones]
    bulk = np.array([[-0.01, 0.0], [0.0, 0.004]])
    grad = bulk + _zone_tensor_exact(P, centre, R, zones)
    # dense truth over the disc (0.2 px), each sample's area its cell's
    h = 0.2
    s = np.arange(-R + h / 2, R, h)
    Y = np.column_stack([a.ravel() for a in np.meshgrid(s, s)])
    Y = Y[np.hypot(*Y.T) < R]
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
