"""Contacts from the proximity of deformed boundaries, contact lengths and the coordination number.

Contact rule
------------
A boundary point of particle ``i`` touches particle ``j`` when its signed distance to ``j``'s boundary is at
most ``tolerance``; points inside ``j`` (negative distance) touch. Likewise a point touches a wall when it
lies within ``tolerance`` of it or beyond it. The contact length seen from ``i`` is the length of ``i``'s
boundary that touches, with the ends located by linear interpolation of the distance along each edge; the
contact length ``l_ij`` is the mean of the lengths seen from ``i`` and from ``j``. Two particles are in
contact when ``l_ij > min_length``, or (``min_length`` 0) when their boundaries come within ``gap``: a
contact that the boundaries' error hides (they do not overlap) is counted, with the length they show.

The pipeline's gap, `metrics.config.CONTACT_GAP_PX` = 0.2 px, is the measured boundaries' error at a
contact. On the mechanical demo's frames (``synthetic.compaction``, exact contact status from the solver),
two grains in contact show between their measured boundaries a gap of up to ~0.2 px at 4 and 10 px/mm:
the segmentation places a contour 0.04-0.05 px inside the true boundary along a bridged contact (0.015-0.03
px on a free edge), and each boundary is good to ~0.05 px. With gap 0 a light contact is missed (mean ΔZ
-0.67 over the loaded frames of a 40-grain κ = 0.5 run at 4 px/mm, -0.29 on 24 grains at 10 px/mm); with
0.2 px -0.08 and +0.05. It is a distance in px because the boundaries' error is: at 2400 dpi it is 2 µm
(at 4 px/mm 50 µm), as the boundaries are that much better.

The default tolerance, `metrics.config.CONTACT_TOLERANCE_PX` = 0, counts a contact where the measured
boundaries *overlap*, over the length of the overlap. The deformed boundaries are the reference contours
moved by the DIC field, extrapolated from interior points whose subsets are millimetres wide: they follow a
grain's motion and its smooth strain but not the local flattening of a contact, so two grains pressed
together show as shapes that interpenetrate by about the indentation, over about the flattened length,
while two grains that merely touch show a gap or overlap within the boundary error (on the demo's frames at
4 and 10 px/mm, with `tracking.segment` bridging the contours along contacts: a gap of +0.03 to +0.08 px,
spread 0.04 px, -0.03 to +0.16 px at most). The rule needs no
distance in pixels, so it means the same contacts at any resolution. A positive tolerance lengthens every
contact: two boundaries that meet at an angle ``2β`` gain ``t / sin(2β)`` at each end, and two tangent disks
of radius ``R`` touch over ``2 sqrt(R t)``; in px, it is a different distance at each resolution (2 px is
0.5 mm at 4 px/mm and 21 µm at 2400 dpi).

What images cannot tell: two grains touching without force from two pressed by a force too small to
indent them by the boundary error (rigid grains, whose point contacts stay below a pixel at any load, or
soft grains near jamming); a contact length below the DIC's resolution of the flattening (a few px at the
demo's subsets).

Relative contact length
-----------------------
``l_ij / d_ij`` with ``d_ij = (d_i + d_j) / 2`` the mean of the two particles' diameters (``l / d_i`` for a
wall contact). Diameters default to the equivalent diameters ``2 sqrt(s / π)`` of the boundaries given;
pass the reference (undeformed) diameters to keep the normalisation fixed during a compression.
(Diameter rather than perimeter: the letter's ``<l>`` reaches a few tenths, which only a diameter
normalisation allows with four to six contacts per particle.)

Coordination and rattlers
-------------------------
``Z = 2 N_c / N`` over particle-particle contacts (wall contacts added as ``N_w / N`` when
``include_walls=True``). Rattlers: particles with fewer than ``min_contacts`` contacts (default 2, walls
counted) are removed, their contacts dropped, and the rule applied again until no particle is removed;
``Z`` without rattlers is computed over the remaining particles.

Lengths are in the unit of the boundaries (px inside the package).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial import cKDTree

from dic.kernels.polygons import extent, near_vertices, touching_length
from metrics.config import CONTACT_TOLERANCE_PX, RATTLER_MIN_CONTACTS
from metrics.geometry import (
    Box,
    as_polygon,
    closest_points,
    equivalent_diameter,
    polygon_area,
    signed_distance,
)

logger = logging.getLogger(__name__)

__all__ = ["Contacts", "find_contacts", "contacts_by_rules", "no_contacts", "Coordination", "coordination",
           "contact_length_along", "facet_outlines", "lengths_from_outlines", "loadable", "subset"]


@dataclass(frozen=True)
class Contacts:
    """Contacts of one frame.

    Attributes
    ----------
    pairs : ndarray of shape (K, 2), int
        Particle indices ``(i, j)`` with ``i < j``.
    lengths : ndarray of shape (K,)
        Contact lengths ``l_ij``, unit of the boundaries.
    relative_lengths : ndarray of shape (K,)
        ``l_ij / ((d_i + d_j) / 2)``, dimensionless.
    locations : ndarray of shape (K, 2)
        Mean position of the touching boundary points of both particles.
    wall_particles : ndarray of shape (W,), int
        Particle of each wall contact.
    walls : tuple of str, length W
        Wall of each wall contact (``"x_min"``, ``"x_max"``, ``"y_min"``, ``"y_max"``).
    wall_lengths, wall_relative_lengths : ndarray of shape (W,)
        Length along the particle boundary and that length over the particle's diameter.
    wall_locations : ndarray of shape (W, 2)
    arcs : tuple of ndarray of shape (m, 2)
        Touching vertices of particle ``i`` for each particle pair, then of the particle for each wall
        contact (K + W entries), for drawing.
    tolerance : float
        The proximity tolerance used.
    n_particles : int
    """

    pairs: np.ndarray
    lengths: np.ndarray
    relative_lengths: np.ndarray
    locations: np.ndarray
    wall_particles: np.ndarray
    walls: tuple[str, ...]
    wall_lengths: np.ndarray
    wall_relative_lengths: np.ndarray
    wall_locations: np.ndarray
    arcs: tuple[np.ndarray, ...]
    tolerance: float
    n_particles: int

    @property
    def n_contacts(self) -> int:
        """Particle-particle contacts."""
        return len(self.pairs)

    def mean_relative_length(self) -> float:
        """Mean relative length of the particle-particle contacts (the letter's ``<l>``); NaN if none."""
        return float(self.relative_lengths.mean()) if len(self.relative_lengths) else float("nan")

    def degree(self, *, include_walls: bool = True) -> np.ndarray:
        """Contacts of each particle, ndarray of shape (n_particles,), int."""
        deg = np.bincount(self.pairs.ravel(), minlength=self.n_particles)
        if include_walls:
            deg = deg + np.bincount(self.wall_particles, minlength=self.n_particles)
        return deg


def _kept(length: float, closest: float, min_length: float, gap: float) -> bool:
    """The contact rule of :func:`find_contacts`: a length above ``min_length``, or, when no length is
    asked for (``min_length`` 0), boundaries that come within ``gap`` px (``closest``) of each other."""
    return length > min_length or (min_length == 0 and closest <= gap)


def contact_length_along(polygon: np.ndarray, distance: np.ndarray, tolerance: float) -> float:
    """Length of a closed polygon's boundary where ``distance <= tolerance``.

    Parameters
    ----------
    polygon : ndarray of shape (M, 2)
    distance : ndarray of shape (M,)
        A signed distance at each vertex (e.g. to another particle); varies linearly along each edge.
    tolerance : float

    Returns
    -------
    float
        In the unit of the vertices; an edge crossing the threshold contributes the part on the touching
        side, located by linear interpolation.
    """
    p = as_polygon(polygon)
    d = np.ascontiguousarray(distance, dtype=np.float64)
    if d.shape != (len(p),):
        raise ValueError(f"distance must have shape ({len(p)},), got {d.shape}")
    return _length(p, d, tolerance)


def _length(p: np.ndarray, d: np.ndarray, tolerance: float) -> float:
    """:func:`contact_length_along` of a valid polygon (float64) and distances (float64, one per vertex)."""
    return float(touching_length(p, d, float(tolerance)))


def _arc(p: np.ndarray, touching: np.ndarray) -> np.ndarray:
    """Touching vertices in boundary order, starting after a non-touching one (no jump across index 0)."""
    if np.all(touching):
        return p.copy()
    start = int(np.argmin(touching))  # first non-touching vertex
    return np.roll(p, -start, axis=0)[np.roll(touching, -start)]


def _extent(p: np.ndarray) -> tuple[np.ndarray, tuple[np.ndarray, float], float]:
    """The polygon's bounding box ``(x_min, y_min, x_max, y_max)``, a disc holding it (its vertices' mean and
    their largest distance to it) and its longest edge (one pass, :func:`dic.kernels.polygons.extent`)."""
    e = extent(p)
    return e[:4], (e[4:6], float(e[6])), float(e[7])


def _near(p_i: np.ndarray, bbox_j: np.ndarray, disc_j: tuple[np.ndarray, float] | None, cap: float) -> np.ndarray:
    """The vertices of p_i within ``cap`` of poly_j's bounding box and of the disc holding it: the only ones
    that can lie within ``cap`` of poly_j (the bounding box alone lets through the corners of a neighbour's
    box, a sizeable part of a 2400-dpi contour; the disc cut find_contacts from 1.1 to 0.57 s a 500 Mpx frame)."""
    c, r2 = ((0.0, 0.0), np.inf) if disc_j is None else (disc_j[0], (disc_j[1] + cap) ** 2)
    lo, hi = bbox_j[:2] - cap, bbox_j[2:] + cap
    return near_vertices(p_i, lo[0], lo[1], hi[0], hi[1], float(c[0]), float(c[1]), float(r2)).view(bool)


def _distance_to(p_i: np.ndarray, poly_j: np.ndarray, tree_j: cKDTree, bbox_j: np.ndarray, cap: float,
                 disc_j: tuple[np.ndarray, float] | None = None):
    """Signed distance of p_i's vertices to poly_j, capped at ``cap`` far from poly_j's bounding box (and from
    the disc ``disc_j`` holding it, when given)."""
    near = _near(p_i, bbox_j, disc_j, cap)
    d = np.full(len(p_i), cap)
    if np.any(near):
        d[near] = np.minimum(signed_distance(p_i[near], poly_j, tree=tree_j), cap)
    return d


def find_contacts(
    boundaries: Sequence[np.ndarray],
    *,
    box: Box | None = None,
    tolerance: float = CONTACT_TOLERANCE_PX,
    gap: float | None = None,
    diameters: np.ndarray | None = None,
    min_length: float = 0.0,
) -> Contacts:
    """Find the contacts between deformed boundaries, and with the box walls.

    Parameters
    ----------
    boundaries : sequence of ndarray of shape (M_i, 2)
        Deformed boundaries of the N particles of a frame, densely sampled (edges much shorter than the
        particle radius), px.
    box : Box, optional
        Walls to test; no wall contacts when omitted.
    tolerance : float, default `metrics.config.CONTACT_TOLERANCE_PX`
        Proximity tolerance of the contact length, px (module docstring).
    gap : float or None
        Two boundaries (a boundary and a wall) that come within this are in contact, px, even where they
        do not overlap (their length within ``tolerance`` may then be 0); None: ``tolerance`` (module
        docstring, and `metrics.config.CONTACT_GAP_PX`).
    diameters : ndarray of shape (N,), optional
        Normalisation of the relative contact length, px; default the equivalent diameters of ``boundaries``.
    min_length : float, default 0
        A contact needs ``l > min_length``, px.

    Returns
    -------
    Contacts
    """
    return contacts_by_rules(boundaries, [(tolerance, gap, min_length)], box=box, diameters=diameters)[0]


def contacts_by_rules(boundaries: Sequence[np.ndarray], rules: Sequence[tuple[float, float | None, float]], *,
                      box: Box | None = None, diameters: np.ndarray | None = None) -> list[Contacts]:
    """:func:`find_contacts` under each rule ``(tolerance, gap, min_length)`` of ``rules``, from one search: the
    distances between two boundaries (the costly part) are measured once, within the largest rule's reach,
    and each rule then finds what :func:`find_contacts` with it alone finds (a distance beyond a rule's
    reach only ever counts as beyond it)."""
    polys = [as_polygon(b) for b in boundaries]
    n = len(polys)
    checked = []
    for tolerance, gap, min_length in rules:
        if tolerance < 0:
            raise ValueError(f"tolerance must be >= 0, got {tolerance}")
        gap = float(tolerance) if gap is None else float(gap)
        if not gap >= 0:
            raise ValueError(f"gap must be >= 0, got {gap}")
        # the touching arcs: within the gap or the tolerance
        checked.append((float(tolerance), gap, float(min_length), max(float(tolerance), gap)))
    reach = max(r[3] for r in checked)
    if diameters is None:
        diam = equivalent_diameter(np.array([polygon_area(p) for p in polys]))
    else:
        diam = np.asarray(diameters, dtype=np.float64).ravel()
        if diam.shape != (n,):
            raise ValueError(f"diameters must have shape ({n},), got {diam.shape}")
    ext = [_extent(p) for p in polys]
    bboxes = np.array([e[0] for e in ext]).reshape(n, 4)
    discs = [e[1] for e in ext]
    spacing = np.array([e[2] for e in ext])
    trees: dict[int, cKDTree] = {}  # made for the grains that have a candidate neighbour, once

    def tree(i: int) -> cKDTree:
        if i not in trees:
            trees[i] = cKDTree(polys[i])
        return trees[i]
    # a vertex within tolerance + one edge of another boundary lies within this margin of its bounding box
    cap = reach + 2.0 * (float(spacing.max()) if n else 0.0)

    found = [{"pairs": [], "lengths": [], "rel": [], "locs": [], "arcs": [], "w_part": [], "w_name": [],
              "w_len": [], "w_rel": [], "w_loc": []} for _ in checked]
    if n > 1:
        lo, hi = bboxes[:, :2], bboxes[:, 2:]
        overlap = np.all(
            (lo[:, None, :] <= hi[None, :, :] + reach) & (lo[None, :, :] <= hi[:, None, :] + reach),
            axis=2,
        )
        cand_i, cand_j = np.nonzero(np.triu(overlap, k=1))
        for i, j in zip(cand_i.tolist(), cand_j.tolist(), strict=True):
            d_ij = _distance_to(polys[i], polys[j], tree(j), bboxes[j], cap, discs[j])
            d_ji = _distance_to(polys[j], polys[i], tree(i), bboxes[i], cap, discs[i])
            closest = min(d_ij.min(), d_ji.min())
            by_tol: dict[float, float] = {}  # the rules share a tolerance (0 by default): one length each
            for (tol, gap, min_length, r), out in zip(checked, found, strict=True):
                if tol not in by_tol:
                    by_tol[tol] = 0.5 * (_length(polys[i], d_ij, tol) + _length(polys[j], d_ji, tol))
                l_ij = by_tol[tol]
                if not _kept(l_ij, closest, min_length, gap):
                    continue
                touch_i, touch_j = _arc(polys[i], d_ij <= r), polys[j][d_ji <= r]
                out["pairs"].append((i, j))
                out["lengths"].append(l_ij)
                out["rel"].append(l_ij / (0.5 * (diam[i] + diam[j])))
                touching = np.concatenate([touch_i, touch_j])
                out["locs"].append(touching.mean(axis=0))  # not empty: l_ij > 0 or a vertex within the gap
                out["arcs"].append(touch_i)

    if box is not None:
        for i, p in enumerate(polys):
            for wall in Box.wall_names:
                d = box.inward_distance(p, wall)
                d_min = float(d.min())
                if d_min > reach:
                    continue
                w_tol: dict[float, float] = {}
                for (tol, gap, min_length, r), out in zip(checked, found, strict=True):
                    if d_min > r:
                        continue
                    if tol not in w_tol:
                        w_tol[tol] = _length(p, d, tol)
                    length = w_tol[tol]
                    if not _kept(length, d_min, min_length, gap):
                        continue
                    touch = _arc(p, d <= r)
                    out["w_part"].append(i)
                    out["w_name"].append(wall)
                    out["w_len"].append(length)
                    out["w_rel"].append(length / diam[i])
                    out["w_loc"].append(touch.mean(axis=0))  # not empty, as for a pair
                    out["arcs"].append(touch)

    result = []
    for (tol, _, _, _), out in zip(checked, found, strict=True):
        logger.debug("find_contacts: %d particles, %d contacts, %d wall contacts", n, len(out["pairs"]),
                     len(out["w_part"]))
        result.append(Contacts(
            pairs=np.array(out["pairs"], dtype=np.int64).reshape(-1, 2),
            lengths=np.array(out["lengths"], dtype=np.float64),
            relative_lengths=np.array(out["rel"], dtype=np.float64),
            locations=np.array(out["locs"], dtype=np.float64).reshape(-1, 2),
            wall_particles=np.array(out["w_part"], dtype=np.int64),
            walls=tuple(out["w_name"]),
            wall_lengths=np.array(out["w_len"], dtype=np.float64),
            wall_relative_lengths=np.array(out["w_rel"], dtype=np.float64),
            wall_locations=np.array(out["w_loc"], dtype=np.float64).reshape(-1, 2),
            arcs=tuple(out["arcs"]),
            tolerance=tol,
            n_particles=n,
        ))
    return result


def facet_outlines(outlines: Sequence[np.ndarray], kinds: Sequence[str], box: Box | None = None) -> list[np.ndarray]:
    """Soft outlines that overlap a neighbour (or a wall) cut to the contact's facet.

    Two grains cannot overlap; measured outlines do where each was found without the other (a contact hides
    the edge between two grains, so there the outline is the DIC field's extrapolation, which does not
    flatten). The facet a contact makes is put where elastic contact puts it. Two soft grains of one material
    pressed together share the surface halfway between their undeformed ones (Hertz: with equal compliance
    each yields the same displacement at every point of the contact, so the common surface is the mean of the
    two profiles; curved towards the larger grain for unequal radii, straight for equal ones): each vertex of
    one inside the other moves halfway to the other's outline, and the lens of the overlap is shared. A
    rigid grain keeps its shape: a soft vertex inside it moves onto its outline. A wall: onto the wall.
    Rigid outlines are not changed.

    Parameters
    ----------
    outlines : sequence of ndarray of shape (M_i, 2)
        Every grain's outline (NaN outlines are left as they are), px.
    kinds : sequence of str
        ``"soft"`` or ``"rigid"`` per grain.
    box : Box, optional
        The walls.

    Returns
    -------
    list of ndarray of shape (M_i, 2)
    """
    polys = [np.array(b, dtype=np.float64) for b in outlines]
    if len(kinds) != len(polys):
        raise ValueError(f"{len(polys)} outlines and {len(kinds)} kinds")
    out = [p.copy() for p in polys]
    good = [len(p) >= 3 and bool(np.all(np.isfinite(p))) for p in polys]
    idx = [i for i in range(len(polys)) if good[i]]
    if not idx:
        return out
    trees: dict[int, cKDTree] = {}  # made for the grains that overlap another, once
    ext = {i: _extent(polys[i]) for i in idx}
    bb = {i: e[0] for i, e in ext.items()}
    discs = {i: e[1] for i, e in ext.items()}
    for a_, i in enumerate(idx):
        for j in idx[a_ + 1:]:
            if kinds[i] != "soft" and kinds[j] != "soft":
                continue
            lo = np.maximum(bb[i][:2], bb[j][:2])
            hi = np.minimum(bb[i][2:], bb[j][2:])
            if np.any(lo > hi):
                continue
            for me, other in ((i, j), (j, i)):
                if kinds[me] != "soft":
                    continue
                p = polys[me]
                # p lies in its own bounding box: in the two boxes' overlap is in the other's box
                near = np.flatnonzero(_near(p, bb[other], discs[other], 0.0))
                if not len(near):
                    continue
                if other not in trees:
                    trees[other] = cKDTree(polys[other])
                inside = near[signed_distance(p[near], polys[other], tree=trees[other]) < 0]
                if not len(inside):
                    continue
                q = closest_points(p[inside], polys[other], tree=trees[other])
                out[me][inside] = q if kinds[other] != "soft" else 0.5 * (p[inside] + q)
    if box is not None:
        for i in idx:
            if kinds[i] == "soft":
                out[i][:, 0] = np.clip(out[i][:, 0], box.x_min, box.x_max)
                out[i][:, 1] = np.clip(out[i][:, 1], box.y_min, box.y_max)
    return out


def lengths_from_outlines(contacts: Contacts, outlines: Sequence[np.ndarray], *, box: Box | None = None,
                          diameters: np.ndarray | None = None) -> Contacts:
    """The contacts with their lengths measured where the grains' outlines (not their boundaries) overlap.

    A soft grain's outline is its boundary moved to the visible edge (`metrics.fields.edge_outline`): on both
    sides of a contact it follows the grain's bulge, which the boundary (the field's extrapolation) misses,
    so the two overlap over about the flattened length, where the boundaries overlap over a length set by how
    far the field reaches. A contact whose outlines do not overlap (a light one, within the boundaries'
    error) keeps the length its boundaries show. The pairs, the walls and the touching arcs are unchanged
    (found on the boundaries). ``diameters``: the relative lengths' normalisation (default: the equivalent
    diameters of the outlines)."""
    polys = [as_polygon(o) for o in outlines]
    if len(polys) != contacts.n_particles:
        raise ValueError(f"{len(polys)} outlines for the {contacts.n_particles} particles of the contacts")
    diam = (equivalent_diameter(np.array([polygon_area(p) for p in polys])) if diameters is None
            else np.asarray(diameters, dtype=np.float64).ravel())
    lengths = contacts.lengths.copy()
    trees, boxes = {}, {}

    def near(i):  # a KD-tree, the bounding box, the disc and the longest edge of outline i, made once
        if i not in trees:
            p = polys[i]
            trees[i] = cKDTree(p)
            boxes[i] = _extent(p)
        return trees[i], boxes[i]

    for q, (i, j) in enumerate(contacts.pairs):
        pi, pj = polys[i], polys[j]
        (ti, (bi, di, si)), (tj, (bj, dj, sj)) = near(i), near(j)
        # only the vertices near the other's bounding box can lie inside it (the rest: capped, outside)
        cap = 2.0 * max(si, sj)
        l_ij = 0.5 * (_length(pi, _distance_to(pi, pj, tj, bj, cap, dj), 0.0)
                      + _length(pj, _distance_to(pj, pi, ti, bi, cap, di), 0.0))
        if l_ij > 0:
            lengths[q] = l_ij
    wall_lengths = contacts.wall_lengths.copy()
    if box is not None:
        for q, (i, wall) in enumerate(zip(contacts.wall_particles, contacts.walls, strict=True)):
            length = _length(polys[i], box.inward_distance(polys[i], wall), 0.0)
            if length > 0:
                wall_lengths[q] = length
    pairs = contacts.pairs
    rel = lengths / (0.5 * (diam[pairs[:, 0]] + diam[pairs[:, 1]])) if len(pairs) else lengths.copy()
    wrel = wall_lengths / diam[contacts.wall_particles] if len(wall_lengths) else wall_lengths.copy()
    return replace(contacts, lengths=lengths, relative_lengths=rel, wall_lengths=wall_lengths,
                   wall_relative_lengths=wrel)


#: the force balance's slack: each particle's net contact force may be this fraction of the sum of its
#: contact forces (`loadable`): the error of a contact's direction (the line between the two centroids,
#: which a flattened soft grain's facet tilts off) and of the forces near jamming, where a few mN are
#: resolved to the simulation's tolerance. On the 40-grain mechanical bench at 4 px/mm (frictionless), the
#: worst |ΔZ| past 200 Pa went 0.30 -> 0.10 (kappa 1) and 0.25 -> 0.20 (kappa 0.5) at 0.15 and at 0.2; at 0.05
#: and 0.1 frames just past jamming (27-60 Pa) lost every contact (a near-isostatic network: one grain that
#: cannot balance unloads its neighbours in turn); at 0.3 false contacts stayed (0.15 past 200 Pa, kappa 1)
BALANCE_SLACK = 0.15


def loadable(contacts: Contacts, centers: np.ndarray, *, friction: float = 0.0,
             slack: float = BALANCE_SLACK, support: Contacts | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Which contacts some static equilibrium of the contact network can load (the walls fixed).

    Every particle's contact forces must balance (no in-plane body force: the letter's grains lie on oiled
    glass): a contact carries a force ``f n + t τ`` with ``f >= 0``, ``|t| <= friction f``, ``n`` along the line
    from the other particle's centre (from the wall, along its inward normal), and the sum over a particle's
    contacts of the forces, and (with friction) of their moments about its centre, is at most ``slack`` of
    the sum of its normal forces. A contact that every such equilibrium leaves at ``f = 0`` cannot carry
    force: a particle held by one contact, two contacts that do not face each other (frictionless), three
    that all push one way. It is what an image cannot tell by itself (``Contact rule``): grains that
    touch within the boundaries' error without pressing.

    The equilibria form a cone, so one linear programme decides every contact at once: maximise
    ``sum min(f_c, 1)``; its optimum loads, to 1, every contact that some equilibrium loads (the sum of
    those equilibria, scaled up, is one).

    ``support``: pairs and walls that may carry force in the equilibria without being decided or counted
    (boundaries that come near without touching: a loaded contact whose boundaries the measurement left a
    fraction of a pixel apart). Without them such a miss unbalances its particles, and near jamming, where
    the network is nearly isostatic, the particles around them in turn.

    Parameters
    ----------
    contacts : Contacts
    centers : ndarray of shape (n_particles, 2)
        Each particle's centroid (the unit of the contacts' locations).
    friction : float
        Coulomb coefficient of the particle contacts (0: frictionless, the moments are not balanced: every
        normal passes through the centre).
    slack : float

    Returns
    -------
    pairs, walls : ndarray of bool, shapes (K,) and (W,)
    """
    from scipy.optimize import linprog
    from scipy.sparse import coo_matrix

    if not friction >= 0 or not slack >= 0:
        raise ValueError(f"loadable: friction={friction!r} and slack={slack!r} must be >= 0")
    c = np.asarray(centers, dtype=np.float64)
    K0, W0 = len(contacts.pairs), len(contacts.wall_particles)
    if K0 + W0 == 0:
        return np.zeros(0, bool), np.zeros(0, bool)
    if c.shape != (contacts.n_particles, 2) or not np.all(np.isfinite(c)):
        raise ValueError(f"loadable: centers must be {contacts.n_particles} finite points (shape "
                         f"{(contacts.n_particles, 2)}), got shape {c.shape}")
    sets = [contacts]
    if support is not None:
        if support.n_particles != contacts.n_particles:
            raise ValueError(f"loadable: support has {support.n_particles} particles, the contacts "
                             f"{contacts.n_particles}")
        sets.append(support)
    # decided contacts first (pairs, then walls), then the support's: a variable f each
    pairs = np.concatenate([np.asarray(x.pairs, dtype=np.int64).reshape(-1, 2) for x in sets])
    ploc = np.concatenate([np.asarray(x.locations, dtype=np.float64).reshape(-1, 2) for x in sets])
    wpart = np.concatenate([np.asarray(x.wall_particles, dtype=np.int64).ravel() for x in sets])
    wloc = np.concatenate([np.asarray(x.wall_locations, dtype=np.float64).reshape(-1, 2) for x in sets])
    wnames = [w for x in sets for w in x.walls]
    K, W = len(pairs), len(wpart)
    m = K + W
    # the variables: pairs of the contacts, then of the support, walls of the contacts, then of the support
    order = np.concatenate([np.arange(K0), K + np.arange(W0), K0 + np.arange(K - K0), K + W0 + np.arange(W - W0)])
    var = np.empty(m, np.int64)
    var[order] = np.arange(m)
    decided = K0 + W0
    # each contact as (particle, normal on it, contact point) entries: a pair gives two, a wall one
    a, b = pairs[:, 0], pairs[:, 1]
    d = c[b] - c[a]
    length = np.hypot(d[:, 0], d[:, 1])
    n_ab = d / np.where(length > 0, length, 1.0)[:, None]
    wn = np.array([Box.wall_normals[w] for w in wnames], dtype=np.float64).reshape(-1, 2)
    part = np.concatenate([a, b, wpart]).astype(np.int64)
    con = var[np.concatenate([np.arange(K), np.arange(K), K + np.arange(W)])]
    normal = np.concatenate([-n_ab, n_ab, wn])  # the force's direction on the particle
    loc = np.concatenate([ploc, ploc, wloc]).reshape(-1, 2)
    # the tangential direction turns with the normal, so one t gives opposite forces on a pair's particles
    tang = np.stack([-normal[:, 1], normal[:, 0]], axis=1)
    n_par = contacts.n_particles
    fric = friction > 0
    nv = m * (2 if fric else 1) + decided  # f (m), t (m, with friction), s = min(f, 1) (the decided ones)
    rows, cols, vals = [], [], []
    eq = 0

    def add(r, col, v):
        rows.append(r)
        cols.append(col)
        vals.append(v)

    # |sum of forces| <= slack sum f, per particle and axis, as two inequalities each
    for axis in range(2):
        for sign in (1.0, -1.0):
            r = eq + part
            add(r, con, sign * normal[:, axis] - slack)
            if fric:
                add(r, m + con, sign * tang[:, axis])
            eq += n_par
    if fric:  # |sum of moments| <= slack R sum f, R the particle's reach to its contacts
        arm = loc - c[part]
        reach = np.zeros(n_par)
        np.maximum.at(reach, part, np.hypot(arm[:, 0], arm[:, 1]))
        cross_n = arm[:, 0] * normal[:, 1] - arm[:, 1] * normal[:, 0]
        cross_t = arm[:, 0] * tang[:, 1] - arm[:, 1] * tang[:, 0]
        for sign in (1.0, -1.0):
            r = eq + part
            add(r, con, sign * cross_n - slack * reach[part])
            add(r, m + con, sign * cross_t)
            eq += n_par
        # |t| <= friction f
        for sign in (1.0, -1.0):
            add(eq + np.arange(m), m + np.arange(m), np.full(m, sign))
            add(eq + np.arange(m), np.arange(m), np.full(m, -friction))
            eq += m
    s0 = nv - decided
    add(eq + np.arange(decided), s0 + np.arange(decided), np.ones(decided))  # s <= f
    add(eq + np.arange(decided), np.arange(decided), -np.ones(decided))
    eq += decided
    A = coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(eq, nv)).tocsr()
    cost = np.zeros(nv)
    cost[s0:] = -1.0
    bounds = [(0, None)] * m + ([(None, None)] * m if fric else []) + [(0, 1)] * decided
    res = linprog(cost, A_ub=A, b_ub=np.zeros(eq), bounds=bounds, method="highs")
    if res.status != 0:  # the zero forces are always feasible: only a solver failure gets here
        logger.warning("loadable: the force balance was not solved (%s): every contact kept", res.message)
        return np.ones(K0, bool), np.ones(W0, bool)
    ok = res.x[s0:] > 0.5
    return ok[:K0], ok[K0:]


def subset(contacts: Contacts, pairs: np.ndarray, walls: np.ndarray) -> Contacts:
    """The contacts where ``pairs`` (K,) and ``walls`` (W,) are True (the arcs follow them)."""
    pairs, walls = np.asarray(pairs, bool), np.asarray(walls, bool)
    arcs = tuple(x for x, k in zip(contacts.arcs, np.concatenate([pairs, walls]), strict=True) if k) \
        if len(contacts.arcs) else contacts.arcs
    return replace(contacts, pairs=contacts.pairs[pairs], lengths=contacts.lengths[pairs],
                   relative_lengths=contacts.relative_lengths[pairs], locations=contacts.locations[pairs],
                   wall_particles=contacts.wall_particles[walls],
                   walls=tuple(w for w, k in zip(contacts.walls, walls, strict=True) if k),
                   wall_lengths=contacts.wall_lengths[walls], wall_relative_lengths=contacts.wall_relative_lengths[walls],
                   wall_locations=contacts.wall_locations[walls], arcs=arcs)


def no_contacts(n_particles: int, tolerance: float = CONTACT_TOLERANCE_PX) -> Contacts:
    """No contact among ``n_particles`` (particle pairs and walls): a frame that carries no force."""
    z = np.zeros(0, dtype=np.float64)
    return Contacts(pairs=np.zeros((0, 2), dtype=np.int64), lengths=z, relative_lengths=z.copy(),
                    locations=np.zeros((0, 2)), wall_particles=np.zeros(0, dtype=np.int64), walls=(),
                    wall_lengths=z.copy(), wall_relative_lengths=z.copy(), wall_locations=np.zeros((0, 2)),
                    arcs=(), tolerance=float(tolerance), n_particles=int(n_particles))


@dataclass(frozen=True)
class Coordination:
    """Coordination numbers of one frame.

    Attributes
    ----------
    z : float
        ``2 N_c / N`` over all particles (plus ``N_w / N`` if walls were included).
    z_no_rattlers : float
        The same over the particles left after removing rattlers; NaN if none is left.
    rattlers : ndarray of shape (N,), bool
    n_contacts, n_contacts_no_rattlers : int
        Particle-particle contacts counted.
    """

    z: float
    z_no_rattlers: float
    rattlers: np.ndarray
    n_contacts: int
    n_contacts_no_rattlers: int


def coordination(
    contacts: Contacts, *, include_walls: bool = False, min_contacts: int = RATTLER_MIN_CONTACTS
) -> Coordination:
    """Coordination number with and without rattlers.

    Parameters
    ----------
    contacts : Contacts
    include_walls : bool, default False
        Count wall contacts in ``Z`` (they always count in the rattler rule).
    min_contacts : int, default `metrics.config.RATTLER_MIN_CONTACTS`
        Particles with fewer contacts are rattlers, removed iteratively (module docstring).

    Returns
    -------
    Coordination
    """
    n = contacts.n_particles
    if n == 0:
        raise ValueError("coordination of an empty frame")
    pairs, wallp = contacts.pairs, contacts.wall_particles

    def z_of(keep: np.ndarray) -> tuple[float, int]:
        kp = keep[pairs[:, 0]] & keep[pairs[:, 1]] if len(pairs) else np.zeros(0, bool)
        n_keep = int(keep.sum())
        if n_keep == 0:
            return float("nan"), 0
        total = 2.0 * kp.sum() + (keep[wallp].sum() if include_walls and len(wallp) else 0.0)
        return float(total / n_keep), int(kp.sum())

    keep = np.ones(n, dtype=bool)
    while True:
        kp = keep[pairs[:, 0]] & keep[pairs[:, 1]] if len(pairs) else np.zeros(0, bool)
        deg = np.bincount(pairs[kp].ravel(), minlength=n)
        if len(wallp):
            deg = deg + np.bincount(wallp[keep[wallp]], minlength=n)
        drop = keep & (deg < min_contacts)
        if not np.any(drop):
            break
        keep &= ~drop
    z, nc = z_of(np.ones(n, dtype=bool))
    z_nr, nc_nr = z_of(keep)
    return Coordination(z=z, z_no_rattlers=z_nr, rattlers=~keep, n_contacts=nc, n_contacts_no_rattlers=nc_nr)
