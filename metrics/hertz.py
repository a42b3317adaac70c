"""The strain the DIC points cannot see at a soft grain's contacts: each contact's 2-D Hertz field.

Why
---
The spread of the von Mises measure over a soft grain, the letter's ``sigma_C``, sits where no DIC point is:
under its contacts. On the mechanical demo's κ-list (24 grains, κ 0.5, 4 px/mm) the exact field's outer
2.9 px (the rim the points keep from the edge: 11 % of the grains' area) holds half of its variance at 2.4
and 4.4 kPa (0.43 at 9.5 kPa, 0.21 at 29 kPa), the outermost pixel alone a quarter (3 % of the area), where
the surface under a contact is compressed by ``p0 / E`` (0.04-0.1 in C); the points reach only the tail of it,
smoothed, and the window's field read there gave ``sigma_C`` 24-36 % below the truth from 2.4 to 29 kPa (the
fits of its slope 5.8 sigma apart). The truth's spread is the material's, not its mesh's: a disc between
plates gives the same ``sigma_C`` within 5 % at boundary spacings from 0.5 to 0.1 mm.

What
----
A contact of half-width ``a`` (half its measured length) between a soft grain and a body of effective radius
``R* = R1 R2 / (R1 + R2)`` (a wall: the grain's ``R``) is, for ``a << R``, the plane Hertz problem (Johnson,
*Contact Mechanics*, 1985, sec. 5.2; McEwen 1949): pressure ``p0 sqrt(1 - x^2 / a^2)``, ``p0 = a E* / (2 R*)``,
with ``E*`` the grain's plane modulus against a rigid body or a wall and half of it against another soft grain.
So the field is known up to the modulus, and the strain, the stress over ``E``, not even that: ``p0 / E =
a / (2 R*)`` or ``a / (4 R*)``. Frictionless (the letter's oiled grains), plane stress (free faces) with the
in-plane Poisson ratio ``nu`` (1/2 for the incompressible silicone).

:func:`zone_strain_stats` adds it to a grain's statistics: the grain's area is the points' cells (as
`metrics.fields.cell_areas` weighs them: each point stands for the area nearest it); within ``ZONE_EXTENT``
half-widths of each contact the area is sampled finely, and each sample takes the gradient of its nearest
point plus the Hertz strain at the sample less the Hertz strain that point reads: where it stands, or, given
the strain window (``dic-run`` gives it), as its window reads it, a weighted mean over the points within it
(near a contact a 4 px/mm window of 20 px reads a fraction of the surface's strain: on that demo the
window's spread over all the points is the exact field's there within 2-13 % from 2.4 to 9.5 kPa, less near
the contacts). Given the exact gradients at the points (read where they stand) and the solver's contacts
the zones give the whole grains' statistics: sigma_C 8.66e-3 / 1.62e-2 / 4.23e-2 for the truth's 8.85e-3 /
1.60e-2 / 4.13e-2 at 4.4 / 9.5 / 29 kPa, and <C> - 1 -8.31e-3 / -1.08e-2 / -2.9e-3 for -8.39e-3 / -1.10e-2 /
-4.3e-3 (the points alone: -8.15e-3 / -1.03e-2 / -1.5e-3); given the measured contacts, the same within 3 %.
Only the spread (``sigma_C``) is taken from them: the measured ``<C>`` (the subsets' gradients) is biased at
the points by about as much as the band it misses, the other way (+8.5e-3 and -5.6e-3 in the worst frame of
the 40-grain bench, κ 0.5, 4 px/mm), and the zones' mean alone made it worse in every run (3.5e-3 -> 6.8e-3
there).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.spatial import cKDTree

from dic.rotation import polar_rotation
from dic.strain import right_cauchy_green, von_mises
from metrics.contacts import Contacts
from metrics.fields import StrainStats, valid_points
from metrics.geometry import polygon_centroid

__all__ = ["ContactZone", "hertz_strain", "contact_zones", "zone_strain_stats", "ZONE_EXTENT",
           "ZONE_SAMPLES", "POISSON_RATIO"]

#: in-plane Poisson ratio of the soft grains in plane stress (incompressible silicone: 1/2)
POISSON_RATIO = 0.5
#: half-widths of a contact, along the edge either side and in depth, over which its zone is sampled: the
#: Hertz strain 6 a deep is a sixth of the surface's and varies over a grid cell by ~1e-3 of C at 4 px/mm
ZONE_EXTENT = 6.0
#: samples per half-width where a contact is wider than six of the points' grid steps; a narrower one is
#: sampled at a sixth of its half-width or of the grid step, whichever is less
ZONE_SAMPLES = 8


@dataclass(frozen=True)
class ContactZone:
    """One contact of a soft grain, in the grain's reference frame.

    Attributes
    ----------
    direction : ndarray of shape (2,)
        Unit vector from the grain's reference centre to the contact.
    half_width : float
        ``a``, half the contact's length, px.
    strain_scale : float
        ``p0 / E``: ``a / (2 R*)`` against a rigid body or a wall, ``a / (4 R*)`` against a soft grain.
    """

    direction: np.ndarray
    half_width: float
    strain_scale: float


def hertz_strain(x: np.ndarray, z: np.ndarray, a: float, nu: float = POISSON_RATIO) -> np.ndarray:
    """Plane-stress strain of the 2-D Hertz contact per unit ``p0 / E``: ``(e_tt, e_nn, e_tn)``, shape
    ``x.shape + (3,)``, at tangential offset ``x`` and depth ``z >= 0`` (same unit as ``a``) below the
    contact's centre, ``t`` along the surface, ``n`` into the body. McEwen's closed form of the stresses
    (Johnson 1985, eq. 5.5 / fig. 5.5): with ``m^2, n^2 = (sqrt((a^2 - x^2 + z^2)^2 + 4 x^2 z^2) +- (a^2 - x^2 +
    z^2)) / 2`` (``n`` of the sign of ``x``), ``sigma_x = -(p0/a) [m (1 + (z^2 + n^2)/(m^2 + n^2)) - 2 z]``,
    ``sigma_z = -(p0/a) m (1 - (z^2 + n^2)/(m^2 + n^2))``, ``tau_xz = -(p0/a) n (m^2 - z^2)/(m^2 + n^2)`` (its sign
that of the Flamant integral of the pressure, with which the field is in equilibrium and compatible)."""
    x = np.asarray(x, dtype=np.float64)
    z = np.maximum(np.asarray(z, dtype=np.float64), 0.0)
    if not a > 0:
        raise ValueError(f"hertz_strain: the half-width a={a!r} must be > 0")
    A = a * a - x * x + z * z
    S = np.sqrt(A * A + 4.0 * x * x * z * z)
    m = np.sqrt(np.maximum(0.5 * (S + A), 0.0))
    n = np.copysign(np.sqrt(np.maximum(0.5 * (S - A), 0.0)), x)
    q = m * m + n * n
    q = np.where(q > 0, q, 1.0)  # q = 0 only at the contact's edges on the surface, where m = n = 0
    r = (z * z + n * n) / q
    sx = -(m * (1.0 + r) - 2.0 * z) / a
    sz = -m * (1.0 - r) / a
    txz = -n * (m * m - z * z) / q / a
    return np.stack([sx - nu * sz, sz - nu * sx, (1.0 + nu) * txz], axis=-1)


def contact_zones(index: int, contacts: Contacts, kinds: Sequence[str], diameters: np.ndarray,
                  boundary: np.ndarray, contour: np.ndarray) -> list[ContactZone]:
    """The contact zones of the soft grain ``index`` from a frame's ``contacts`` (their lengths and
    locations): each located on the grain's reference contour at the vertex whose deformed position (the
    ``boundary``, vertex for vertex the ``contour`` moved) is nearest the contact's location. ``kinds`` and
    ``diameters`` (px) of every grain give ``R*`` and ``p0 / E``; contacts of no length are left out."""
    c = polygon_centroid(contour)
    R = 0.5 * float(diameters[index])
    ok = np.all(np.isfinite(boundary), axis=1)
    if not ok.any() or not (np.isfinite(R) and R > 0):
        return []
    tree = cKDTree(boundary[ok])
    ref = contour[ok]

    def zone(loc, length, scale_of_a) -> ContactZone | None:
        if not (np.isfinite(length) and length > 0 and np.all(np.isfinite(loc))):
            return None
        d = ref[tree.query(loc)[1]] - c
        nd = float(np.hypot(*d))
        if not nd > 0:
            return None
        a = 0.5 * float(length)
        return ContactZone(d / nd, a, scale_of_a(a))

    out = []
    for (i, j), length, loc in zip(contacts.pairs, contacts.lengths, contacts.locations, strict=True):
        if index not in (i, j):
            continue
        other = int(j if i == index else i)
        r2 = 0.5 * float(diameters[other])
        if not (np.isfinite(r2) and r2 > 0):
            continue
        rs = R * r2 / (R + r2)
        soft = kinds[other] == "soft"
        z = zone(np.asarray(loc, dtype=np.float64), length,
                 lambda a, rs=rs, soft=soft: a / ((4.0 if soft else 2.0) * rs))
        if z is not None:
            out.append(z)
    for p, length, loc in zip(contacts.wall_particles, contacts.wall_lengths, contacts.wall_locations, strict=True):
        if int(p) == index:
            z = zone(np.asarray(loc, dtype=np.float64), length, lambda a: a / (2.0 * R))
            if z is not None:
                out.append(z)
    return out


def _zone_tensor(Y: np.ndarray, centre: np.ndarray, R: float, zones: Sequence[ContactZone], nu: float,
                 offsets: np.ndarray | None = None) -> np.ndarray:
    """Sum of the zones' Hertz strain tensors at reference points ``Y`` (K, 2), in the frame's axes (K, 2, 2):
    each zone's at arc offset ``x = R phi`` from it (``offsets[:, q]`` for zone ``q`` where given, as
    :func:`_zone_samples` returns them) and depth ``z = R - |Y - centre|``, in the local axes ``t`` (tangent,
    ``(-e_y, e_x)`` of the radial ``e``) and ``n = -e`` (inward normal)."""
    r = Y - centre
    rho = np.hypot(r[:, 0], r[:, 1])
    ex, ey = (r / np.where(rho > 0, rho, 1.0)[:, None]).T
    z = R - rho
    e = np.zeros((len(Y), 3))
    for q, zn in enumerate(zones):  # every zone's strain in the same local axes: sum them, then turn once
        x = _zone_coordinates(Y, centre, R, zn) if offsets is None else offsets[:, q]
        e += hertz_strain(x, z, zn.half_width, nu) * zn.strain_scale
    tt, nn, tn = e.T
    T = np.empty((len(Y), 2, 2))
    T[:, 0, 0] = tt * ey * ey + nn * ex * ex + 2.0 * tn * ex * ey
    T[:, 1, 1] = tt * ex * ex + nn * ey * ey - 2.0 * tn * ex * ey
    T[:, 0, 1] = T[:, 1, 0] = (nn - tt) * ex * ey + tn * (ey * ey - ex * ex)
    return T


def _zone_coordinates(Y: np.ndarray, centre: np.ndarray, R: float, zn: ContactZone) -> np.ndarray:
    """Arc offset ``x = R phi`` of points ``Y`` from the zone's contact."""
    r = Y - centre
    d = zn.direction
    return R * np.arctan2(d[0] * r[:, 1] - d[1] * r[:, 0], d[0] * r[:, 0] + d[1] * r[:, 1])


def _zone_samples(centre: np.ndarray, R: float, zones: Sequence[ContactZone], spacing: float):
    """Samples of the union of the zones' regions (each within ``ZONE_EXTENT`` half-widths of its contact, in
    arc and depth, inside the grain's disc) and the area each stands for. Where regions overlap, a place
    belongs to the zone in whose region it lies deepest (the least of ``max(|x| / X, z / Z)`` over the
    zones, ``X`` and ``Z`` a region's half-length and depth) and is sampled on that zone's grid only: no
    place is counted twice or left out, whatever the order of the zones. Returns the samples (K, 2), their
    areas (K,) and their arc offsets from every zone (K, n_zones), for :func:`_zone_tensor`."""
    ext = [(min(ZONE_EXTENT * zn.half_width, R), min(ZONE_EXTENT * zn.half_width, R)) for zn in zones]
    Ys, As, Os = [], [], []
    for q, zn in enumerate(zones):
        a = zn.half_width
        h = max(a / ZONE_SAMPLES, min(a, spacing) / 6.0)
        xs = np.arange(-ext[q][0] + 0.5 * h, ext[q][0], h)
        zs = np.arange(0.5 * h, ext[q][1], h)
        if not (len(xs) and len(zs)):
            continue
        X, Z = (v.ravel() for v in np.meshgrid(xs, zs))
        ang = np.arctan2(zn.direction[1], zn.direction[0]) + X / R
        rho = R - Z
        Y = centre + rho[:, None] * np.column_stack([np.cos(ang), np.sin(ang)])
        keep = np.ones(len(Y), dtype=bool)
        own = np.maximum(np.abs(X) / ext[q][0], Z / ext[q][1])
        off = np.empty((len(Y), len(zones)))
        for p, other in enumerate(zones):
            if p == q:
                off[:, p] = X
                continue
            off[:, p] = _zone_coordinates(Y, centre, R, other)
            dp = np.maximum(np.abs(off[:, p]) / ext[p][0], Z / ext[p][1])
            keep &= (own < dp) | ((own == dp) & (q < p))
        Ys.append(Y[keep])
        As.append(h * h * rho[keep] / R)
        Os.append(off[keep])
    if not Ys:
        return np.zeros((0, 2)), np.zeros(0), np.zeros((0, len(zones)))
    return np.vstack(Ys), np.concatenate(As), np.vstack(Os)


def zone_strain_stats(points: np.ndarray, grad: np.ndarray, weights: np.ndarray, contour: np.ndarray,
                      diameter: float, zones: Sequence[ContactZone], *, status: np.ndarray | None = None,
                      nu: float = POISSON_RATIO, window: float | None = None) -> StrainStats:
    """The von Mises measure's mean and deviation over a soft grain with its contacts' Hertz fields (module
    docstring).

    Parameters
    ----------
    points : ndarray of shape (P, 2)
        Reference positions of its points, px.
    grad : ndarray of shape (P, 2, 2)
        Displacement gradients there (the strain window's).
    weights : ndarray of shape (P,)
        The area each point stands for (`metrics.fields.cell_areas`).
    contour : ndarray of shape (M, 2)
        Reference contour (its centroid is the disc's centre).
    diameter : float
        Reference equivalent diameter, px.
    zones : sequence of ContactZone
        :func:`contact_zones`; none: the points' statistics as `metrics.fields.particle_strain` gives them.
    status : ndarray of shape (P,), optional
        Points not converged are left out.
    nu : float
        In-plane Poisson ratio.
    window : float, optional
        Radius of the strain window that gave ``grad``, px: each point is taken to read the zones' strain as
        its window does, the mean of it over the valid points within the window weighted by ``W^2 - r^2``
        (the least-squares plane's weight on a gradient), not the strain where it stands; None: the latter.
        Near a contact a 20 px window (4 px/mm) reads a fraction of the Hertz strain at its centre; on the
        κ-list demo (κ 0.5) the grains' sigma_C went 8.4e-3 / 1.40e-2 / 3.32e-2 -> 9.3e-3 / 1.51e-2 / 3.58e-2
        for the truth's 8.8e-3 / 1.60e-2 / 4.13e-2 at 4.4 / 9.5 / 29 kPa.

    Returns
    -------
    StrainStats
    """
    g = np.asarray(grad, dtype=np.float64)
    X = np.asarray(points, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64).ravel()
    if g.shape != (len(X), 2, 2) or w.shape != (len(X),):
        raise ValueError(f"points {X.shape}, grad {g.shape} and weights {w.shape} must agree")
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ValueError("weights must be finite and >= 0")
    ok = valid_points(g, status)
    n = int(ok.sum())
    if n == 0:
        return StrainStats(float("nan"), float("nan"), 0, len(X))
    v = von_mises(right_cauchy_green(g[ok])) - 1.0
    wk = w[ok] if w[ok].sum() > 0 else np.ones(n)
    s0, s1, s2 = float(wk.sum()), float(np.sum(wk * v)), float(np.sum(wk * v * v))
    R = 0.5 * float(diameter)
    # the zones only where the weights are the cells' areas (a grain of one or two points, or weights of 0,
    # has none to add the zones' areas to)
    if zones and n >= 3 and R > 0 and s0 > 0.5 * np.pi * R * R:
        centre = polygon_centroid(contour)
        Xo, go = X[ok], g[ok]
        tree = cKDTree(Xo)
        spacing = float(np.median(tree.query(Xo, k=2)[0][:, 1]))
        Y, area, offsets = _zone_samples(centre, R, zones, spacing)
        near = tree.query(Y)[1]
        Tp = _zone_tensor(Xo, centre, R, zones, nu)
        if window is not None and window > 0:
            read = np.unique(near)  # the points some sample takes: their window's mean of the zones' strain
            pairs = cKDTree(Xo[read]).sparse_distance_matrix(tree, float(window), output_type="ndarray")
            M = coo_matrix((window * window - pairs["v"] ** 2, (pairs["i"], pairs["j"])),
                           shape=(len(read), n)).tocsr()  # each row holds its own point: no zero sum
            Tp[read] = (M @ Tp.reshape(n, 4) / M.sum(axis=1).A).reshape(-1, 2, 2)
        dT = _zone_tensor(Y, centre, R, zones, nu, offsets) - Tp[near]
        # the strain is the material's: it turns with the grain, F' = F + Q dT (Q the polar rotation of F)
        Q = polar_rotation(go[near] + np.eye(2))
        v0 = von_mises(right_cauchy_green(go[near])) - 1.0
        v1 = von_mises(right_cauchy_green(go[near] + Q @ dT)) - 1.0
        s1 += float(np.sum(area * (v1 - v0)))
        s2 += float(np.sum(area * (v1 * v1 - v0 * v0)))
    mean = s1 / s0
    var = max(s2 / s0 - mean * mean, 0.0)
    return StrainStats(1.0 + mean, float(np.sqrt(var)), n, len(X) - n, s0)
