"""The observables of one frame, from every grain's displacement field: one function, one typed result.

:func:`frame_observables` is what ``dic-run`` computes per frame, callable from a notebook on any fields:

1. per grain: the least-squares displacement gradient over a strain window (:mod:`dic.strain`), the
   right Cauchy-Green tensor C and its von Mises measure at every point, the deformed boundary (the
   reference contour moved by the field; a rigid grain's by the rigid motion of its whole field), its
   outline (below) with its area, perimeter and asphericity, and the mean and standard deviation of the von
   Mises measure (the mean from the subsets' own gradients where they are given: see below);
2. per frame: the box (with the piston where the frame's step put it), the packing fraction, the contacts
   between deformed boundaries and with the walls (with ``force_balance``, only those an equilibrium of
   the contact network can load: `metrics.contacts.loadable`), the coordination with and without rattlers, the mean
   relative contact length, and the soft grains' pooled von Mises statistics and mean asphericity.

**Which outline for which figure.** The contacts are found between the deformed boundaries (the field's
extrapolation, on which the contact gap was measured: `metrics.contacts`); their lengths are where the
outlines overlap, before the facets are cut (`metrics.contacts.lengths_from_outlines`; the boundaries'
length where the outlines do not overlap: a light contact). The shapes (area, so phi;
perimeter; asphericity) are those of the *outlines*: given a soft grain's edge offsets (``edge_offsets``, as
``dic-run`` measures them in each frame: :mod:`tracking.edges`), its outline is the field's smooth outline
moved to the visible edge (:func:`metrics.fields.edge_outline`), and every overlap between outlines is cut
to the contact's facet (:func:`metrics.contacts.facet_outlines`). The field alone misses what happens in
the last millimetre of a loaded soft grain (it bulges between its contacts and flattens against its
neighbours): on the 40-grain bench at kappa 0.5, frame 60, the soft grains' mean asphericity was 7.5e-3
above the truth at 4 px/mm and 3.5e-2 at 10 px/mm from the boundaries, 8.4e-4 and 1.1e-3 from the outlines
(phi: -1.3e-3 -> -1.0e-3 and +9e-5 -> -6.1e-4). Without edge offsets (or for a rigid grain) the outline is
the boundary.

**Which gradient for which statistic.** The von Mises measure is, to second order,
``1 + tr E + 3/2 (E11 - E22)^2 + 6 E12^2``: its mean holds the *mean square* of the deviatoric strain, and a
plane fit over a strain window (a smoothing of the gradient) lowers a mean square. Under heavy load the two
terms are large and of opposite sign (tr E = -0.050 and +0.044 for the deviatoric part at the 40-grain
kappa 0.5 bench's last frame), so the window's smoothing alone moved ``<C>`` by -0.013 there. The subset's own
gradient (the IC-GN's shape function, one subset wide) is smoothed far less and is unbiased under noise to
~1e-4: given (``subset_gradients``, as ``dic-run`` gives them), the grains' and the frame's ``<C>`` are the
mean of *its* von Mises measure over the converged points. Both statistics weight each point by the area of
the grain it stands for (`metrics.fields.cell_areas`): the outermost points sit a rim and up to a grid step
inside the edge, and the band they leave is where contacts strain a grain most. The field itself
(``von_mises``, what Fig. 1b draws) and ``sigma_C`` stay the window's: the subsets' noise (~5e-3 in C per point at 4 px/mm) would be
sigma_C's floor at light load, where the true spread is ~1e-3. To ``sigma_C`` each soft grain's counted contacts
add their plane Hertz field where the points do not reach (`metrics.hertz`, ``MetricsSettings.contact_zones``):
half of the exact field's variance lies in the outer 3 px under the contacts at 4 px/mm.

A grain with fewer than 3 converged points has no boundary: its geometry is NaN and so are the frame's
packing fraction and contact figures (leaving it out would bias them), with a warning in the log.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np

from dic.status import Status
from dic.strain import least_squares_gradient, right_cauchy_green, subset_smoothing_correction, von_mises
from metrics.config import MetricsSettings
from metrics.contacts import (
    Contacts,
    contacts_by_rules,
    coordination,
    facet_outlines,
    lengths_from_outlines,
    loadable,
    no_contacts,
    subset,
)
from metrics.fields import (
    StrainStats,
    cell_areas,
    deformed_boundary,
    edge_outline,
    field_outlines,
    frame_strain,
    particle_strain,
    rigid_boundary,
    rigid_outline,
)
from metrics.geometry import Box, packing_fraction, polygon_centroid, shape_descriptors
from metrics.hertz import contact_zones, zone_strain_stats

logger = logging.getLogger(__name__)

__all__ = ["Grain", "GrainObservables", "FrameObservables", "frame_box", "frame_observables"]


@dataclass(frozen=True)
class Grain:
    """One grain's reference geometry.

    Attributes
    ----------
    kind : str
        ``"soft"`` or ``"rigid"``.
    points : ndarray of shape (P, 2)
        Reference positions of its DIC points, px.
    contour : ndarray of shape (M, 2)
        Reference boundary, px.
    diameter : float
        Reference equivalent diameter, px (the scale of its relative contact lengths).
    """

    kind: str
    points: np.ndarray
    contour: np.ndarray
    diameter: float

    @cached_property
    def rigid_contour(self) -> np.ndarray:
        """The outline a rigid grain's boundary is carried from (:func:`metrics.fields.rigid_outline`: its
        contour's circle where the contour is that round), fitted once per grain, not once per frame."""
        return rigid_outline(self.contour)


@dataclass(frozen=True)
class GrainObservables:
    """One grain in one frame (arrays at its reference points).

    Attributes
    ----------
    grad : ndarray of shape (P, 2, 2)
        Displacement gradient ``[[du/dx, du/dy], [dv/dx, dv/dy]]`` from the least-squares window.
    C : ndarray of shape (P, 2, 2)
        Right Cauchy-Green tensor ``F^T F``.
    von_mises : ndarray of shape (P,)
        Its von Mises measure (1 at rest).
    boundary : ndarray of shape (M, 2)
        Deformed boundary, px (NaN when the grain has fewer than 3 converged points): where contacts are found.
    outline : ndarray of shape (M, 2)
        Deformed outline, px: the boundary at the visible edge with the contact facets cut (module docstring);
        the boundary when no edge was measured.
    area, perimeter, asphericity : float
        Of the outline (px², px, ``p² / (4 pi s)``).
    vm_mean, vm_std : float
        Mean and standard deviation of the von Mises measure over the grain (the mean from
        :attr:`mean_strain`, the deviation from :attr:`strain`).
    converged_fraction : float
        Fraction of its points whose correlation converged.
    strain : StrainStats
        The statistics of the window's von Mises field (``von_mises``; ``vm_std`` and the counts behind it).
    mean_strain : StrainStats
        The statistics whose mean is ``vm_mean``: of the subsets' own gradients where they were given (module
        docstring), else :attr:`strain`.
    """

    grad: np.ndarray
    C: np.ndarray
    von_mises: np.ndarray
    boundary: np.ndarray
    outline: np.ndarray
    area: float
    perimeter: float
    asphericity: float
    vm_mean: float
    vm_std: float
    converged_fraction: float
    strain: StrainStats
    mean_strain: StrainStats


@dataclass(frozen=True)
class FrameObservables:
    """The observables of one frame.

    Attributes
    ----------
    frame : int
    grains : tuple of GrainObservables
        In the order the grains were given.
    box : Box
        The compression box in this frame, px.
    phi : float
        Packing fraction (NaN when a grain has no boundary).
    Z, Z_no_rattlers : float
        Coordination number with and without rattlers (NaN when a grain has no boundary).
    n_contacts : int
        Grain-grain contacts (-1 when they could not be found).
    rel_contact_length : float
        Mean contact length over the pair's mean diameter (0 without contacts, NaN when not found).
    vm_mean_soft, vm_std_soft : float
        The letter's ``<C>`` and ``sigma_C``: von Mises statistics pooled over every point of the soft grains.
    asphericity_soft : float
        Mean asphericity of the soft grains.
    n_lost : int
        Grains without a boundary in this frame.
    contacts : Contacts or None
        The contacts themselves (None when they could not be found).
    """

    frame: int
    grains: tuple[GrainObservables, ...]
    box: Box
    phi: float
    Z: float
    Z_no_rattlers: float
    n_contacts: int
    rel_contact_length: float
    vm_mean_soft: float
    vm_std_soft: float
    asphericity_soft: float
    n_lost: int
    contacts: Contacts | None

    #: the per-frame scalars, in the order they are reported
    SCALARS = ("phi", "Z", "Z_no_rattlers", "n_contacts", "rel_contact_length", "vm_mean_soft", "vm_std_soft",
               "asphericity_soft", "n_lost")

    @property
    def n_grains(self) -> int:
        return len(self.grains)

    def scalars(self) -> dict[str, float | int]:
        """``{name: value}`` of :attr:`SCALARS`."""
        return {name: getattr(self, name) for name in self.SCALARS}


def frame_box(settings: MetricsSettings, frame: int, boundaries: Sequence[np.ndarray] = ()) -> Box:
    """The compression box in ``frame``: ``settings.box`` with the piston moved by ``piston_step`` per frame,
    or (no box given) the extent of the grains' ``boundaries``."""
    if settings.box is not None:
        box = Box(*(float(v) for v in settings.box))
        if settings.piston_step:
            wall = settings.piston_wall
            inward = -1.0 if wall.endswith("max") else 1.0
            box = box.with_piston(getattr(box, wall) + inward * settings.piston_step * frame, wall=wall)
        return box
    found = [b for b in boundaries if np.all(np.isfinite(b))]
    if not found:
        raise ValueError(f"frame {frame}: no box given (settings.box) and no grain has a boundary to span one")
    pts = np.vstack(found)
    return Box(float(pts[:, 0].min()), float(pts[:, 0].max()), float(pts[:, 1].min()), float(pts[:, 1].max()))


def _grain(grain: Grain, disp: np.ndarray, status: np.ndarray, window: float, frame: int,
           rigid: bool, grad_subset: np.ndarray | None = None, edge: np.ndarray | None = None,
           smoothing: tuple[int, float] | None = None) -> GrainObservables:
    ok = status == Status.CONVERGED
    grad = least_squares_gradient(grain.points, disp, window=window, valid=ok)
    C = right_cauchy_green(grad)
    vm = von_mises(C)
    n_ok = int(ok.sum())
    boundary, outline = np.full((len(grain.contour), 2), np.nan), None
    if n_ok >= 3:
        if rigid and grain.kind == "rigid":
            boundary = rigid_boundary(grain.rigid_contour, grain.points, disp[:, 0], disp[:, 1],
                                      status=status)
        else:
            t = None if edge is None else np.asarray(edge, dtype=np.float64).ravel()
            if t is not None and t.shape != (len(grain.contour),):
                raise ValueError(f"frame {frame}: a grain's edge offsets have shape {t.shape}, its contour "
                                 f"({len(grain.contour)},)")
            if t is not None and grain.kind == "soft" and np.isfinite(t).sum() >= 3:
                boundary, smooth = field_outlines(grain.contour, grain.points, disp[:, 0], disp[:, 1], status=status)
                outline = edge_outline(smooth, t)
            else:
                boundary = deformed_boundary(grain.contour, grain.points, disp[:, 0], disp[:, 1], status=status)
    outline = boundary if outline is None else outline
    if np.all(np.isfinite(boundary)):
        area, perimeter, asph = (float(d[0]) for d in shape_descriptors([outline]))
    else:
        logger.warning("frame %d: a %s grain has %d converged points of %d; no boundary", frame, grain.kind, n_ok,
                       len(ok))
        area = perimeter = asph = float("nan")
    # each point weighted by the area it stands for (`metrics.fields.cell_areas`: the outer ring stands for
    # the rim band the points do not reach), for the window's field and for the subsets' converged points
    finite = np.isfinite(vm)
    w_field = cell_areas(grain.points, grain.contour, finite) if finite.any() else None
    st = particle_strain(grad, status=np.where(finite, Status.CONVERGED, Status.NOT_COMPUTED), weights=w_field)
    mean_st = st
    if grad_subset is not None:
        g = np.asarray(grad_subset, dtype=np.float64)
        if g.shape != (len(ok), 2, 2):
            raise ValueError(f"frame {frame}: a grain's subset gradients have shape {g.shape}, its points "
                             f"{(len(ok), 2, 2)}")
        w_conv = w_field if np.array_equal(ok, finite) else cell_areas(grain.points, grain.contour, ok)
        if smoothing is not None and grain.kind == "soft" and n_ok:
            g = subset_smoothing_correction(grain.points, g, subset=smoothing[0], radius=smoothing[1], valid=ok)[0]
        mean_st = particle_strain(g, status=status, weights=w_conv) if n_ok else st
    return GrainObservables(grad=grad, C=C, von_mises=vm, boundary=boundary, outline=outline, area=area,
                            perimeter=perimeter,
                            asphericity=asph, vm_mean=mean_st.mean, vm_std=st.std,
                            converged_fraction=n_ok / max(len(ok), 1), strain=st, mean_strain=mean_st)


def _support(contacts: Contacts, near: Contacts | None) -> Contacts | None:
    """The pairs and walls of ``near`` (the boundaries within `metrics.MetricsSettings.balance_support_gap`
    px: :func:`metrics.contacts.contacts_by_rules` with the contacts) that are not ``contacts``: the force
    balance's support; None when there are none."""
    if near is None:
        return None
    have = {tuple(p) for p in contacts.pairs.tolist()}
    have_w = set(zip(contacts.wall_particles.tolist(), contacts.walls, strict=True))
    pairs = np.array([tuple(p) not in have for p in near.pairs.tolist()], dtype=bool)
    walls = np.array([w not in have_w for w in zip(near.wall_particles.tolist(), near.walls, strict=True)],
                     dtype=bool)
    if not pairs.any() and not walls.any():
        return None
    return subset(near, pairs, walls)


#: radius of the fit of the subset gradients' second derivatives (`dic.strain.subset_smoothing_correction`),
#: in grid steps: 3 (21 px at the mechanical demo's 4 px/mm, the subset's size) holds ~28 points inside a
#: grain; 2.5 leaves the fit noisier, 4 smooths the curvature (at κ 0.5's last frame on the 40-grain bench
#: the bias left at the points 2.7e-3, 2.9e-3 and 3.8e-3 at 2.5, 3 and 4 steps)
SMOOTHING_WINDOW_STEPS = 3.0


#: the force balance's support gap widened in turn by these factors (`_balanced`) in a frame whose piston the
#: force log shows pressing where the balance loads no contact on it: a near-isostatic network that one
#: loaded contact missed by more than the gap cannot balance at all, and the balance then unloads every
#: contact in turn. On the 40-grain mechanical bench at 10 px/mm (kappa 0.5, frame 8, 7 Pa) one pair 0.3-0.5 px
#: apart left Z at 0 for the truth's 2.85 (58 contacts found, every one dropped); at twice the gap, 2.80
BALANCE_SUPPORT_WIDENING = (2.0, 4.0)


def _on_wall(contacts: Contacts, wall: str, keep: np.ndarray | None = None) -> bool:
    on = np.array([w == wall for w in contacts.walls], dtype=bool)
    return bool((on if keep is None else on & keep).any())


def _balanced(contacts: Contacts, near: Contacts | None, centers: np.ndarray, boundaries, box: Box,
              diameters: np.ndarray, settings: MetricsSettings, frame: int,
              pressed: bool) -> tuple[np.ndarray, np.ndarray]:
    """`metrics.contacts.loadable` of the frame's contacts with the support of the pairs within
    ``settings.balance_support_gap`` (``near``); where the piston is ``pressed`` (the force log says so) and
    touches grains but the balance loads none of them, again with the support widened by
    `BALANCE_SUPPORT_WIDENING` until it does (the support is never counted: only which of the found contacts
    are kept can change). Returns the (pairs, walls) masks."""
    kw = {"friction": settings.contact_friction}
    keep = loadable(contacts, centers, support=_support(contacts, near), **kw)
    wall = settings.piston_wall
    if not pressed or settings.balance_support_gap <= 0 or not _on_wall(contacts, wall) \
            or _on_wall(contacts, wall, keep[1]):
        return keep
    gap = settings.balance_support_gap
    for factor in BALANCE_SUPPORT_WIDENING:
        gap = settings.balance_support_gap * factor
        wide = contacts_by_rules(boundaries, [(0.0, gap, 0.0)], box=box, diameters=diameters)[0]
        wider = loadable(contacts, centers, support=_support(contacts, wide), **kw)
        if _on_wall(contacts, wall, wider[1]):
            logger.info("frame %d: the force balance loads the pressed piston with a support gap of %.2g px "
                        "(%d of %d contacts then, %d before)", frame, gap, int(wider[0].sum() + wider[1].sum()),
                        len(keep[0]) + len(keep[1]), int(keep[0].sum() + keep[1].sum()))
            return wider
    logger.warning("frame %d: the force balance loads no contact on the pressed piston (%s) even with a "
                   "support gap of %.2g px: its contacts are those of that balance", frame, wall, gap)
    return keep


def _with_contact_zones(grains: Sequence[Grain], per: tuple[GrainObservables, ...], contacts: Contacts,
                        settings: MetricsSettings, window: float) -> tuple[GrainObservables, ...]:
    """Each soft grain's ``sigma_C`` (its :attr:`GrainObservables.strain` and ``vm_std``) with its contacts'
    Hertz fields (`metrics.hertz`); ``<C>`` stays the subsets'."""
    kinds = [g.kind for g in grains]
    diameters = np.array([g.diameter for g in grains], dtype=np.float64)
    out = list(per)
    for i, (g, p) in enumerate(zip(grains, per, strict=True)):
        if g.kind != "soft" or not np.all(np.isfinite(p.boundary)):
            continue
        zones = contact_zones(i, contacts, kinds, diameters, p.boundary, g.contour)
        if not zones:
            continue
        finite = np.isfinite(p.von_mises)
        st = zone_strain_stats(g.points, p.grad, cell_areas(g.points, g.contour, finite), g.contour, g.diameter,
                               zones, status=np.where(finite, Status.CONVERGED, Status.NOT_COMPUTED),
                               nu=settings.poisson_ratio, window=window)
        out[i] = replace(p, strain=st, vm_std=st.std)  # mean_strain (so vm_mean) stays what it was
    return tuple(out)


def _reshaped(p: GrainObservables, outline: np.ndarray) -> GrainObservables:
    area, perimeter, asph = (float(d[0]) for d in shape_descriptors([outline]))
    return replace(p, outline=outline, area=area, perimeter=perimeter, asphericity=asph)


def frame_observables(
    grains: Sequence[Grain],
    displacements: Sequence[np.ndarray],
    statuses: Sequence[np.ndarray],
    *,
    strain_window: float,
    settings: MetricsSettings | None = None,
    frame: int = 0,
    unloaded: bool = False,
    subset_gradients: Sequence[np.ndarray] | None = None,
    edge_offsets: Sequence[np.ndarray | None] | None = None,
    pressed: bool = False,
    subset_size: int | None = None,
    grid_step: float | None = None,
) -> FrameObservables:
    """Strain fields of every grain and the observables of one frame (module docstring).

    Parameters
    ----------
    grains : sequence of Grain
        Reference geometry of every grain of the packing.
    displacements : sequence of ndarray of shape (P_i, 2)
        Cumulative displacement ``(u, v)`` from the reference frame at each grain's points, px (NaN where
        not measured).
    statuses : sequence of ndarray of shape (P_i,)
        :class:`dic.Status` of each point; only converged points enter the fits.
    strain_window : float
        Radius of the least-squares strain window, px.
    settings : MetricsSettings, optional
        Box, piston, contact tolerance (default ``MetricsSettings()``).
    frame : int
        Index of the frame (moves the piston by ``frame * settings.piston_step``).
    unloaded : bool
        The packing carries no force (`metrics.MetricsSettings.unloaded_force`): no contact is counted.
    subset_gradients : sequence of ndarray of shape (P_i, 2, 2), optional
        Each grain's displacement gradients from its subsets' shape functions (``dic``'s ``grad``): the mean
        von Mises measure (``<C>``) is taken from them (module docstring); without them, from the window's.
    edge_offsets : sequence of (ndarray of shape (M_i,) or None), optional
        Each grain's :func:`tracking.edges.edge_offsets` along the normals of its smooth field outline
        (:func:`metrics.deformed_boundary` with ``continuous=True``) at its reference contour's vertices (None
        or all NaN: none seen): the soft grains' shapes are taken from their outlines (module docstring).
    pressed : bool
        The force log shows the piston pressing (above `metrics.MetricsSettings.unloaded_force`): with the
        force balance on, a balance that loads no contact on the piston is tried again with a wider
        support (`BALANCE_SUPPORT_WIDENING`).
    subset_size, grid_step : int and float, optional
        The DIC's subset size and grid step, px: with both, and `metrics.MetricsSettings.subset_smoothing`,
        the soft grains' subset gradients are corrected for the subsets' smoothing before ``<C>`` is taken
        from them (:func:`dic.strain.subset_smoothing_correction`, its second derivatives fitted over
        `SMOOTHING_WINDOW_STEPS` grid steps).

    Returns
    -------
    FrameObservables
    """
    if not (len(grains) == len(displacements) == len(statuses)):
        raise ValueError(f"{len(grains)} grains, {len(displacements)} displacement fields and {len(statuses)} "
                         "status arrays: give one of each per grain")
    if len(grains) == 0:
        raise ValueError("frame_observables needs at least one grain")
    if subset_gradients is not None and len(subset_gradients) != len(grains):
        raise ValueError(f"{len(grains)} grains and {len(subset_gradients)} subset gradient fields: give one per grain")
    if edge_offsets is not None and len(edge_offsets) != len(grains):
        raise ValueError(f"{len(grains)} grains and {len(edge_offsets)} edge offset arrays: give one per grain")
    settings = MetricsSettings() if settings is None else settings
    subs = [None] * len(grains) if subset_gradients is None else subset_gradients
    edges = [None] * len(grains) if edge_offsets is None else edge_offsets
    smoothing = None
    if settings.subset_smoothing and subset_size is not None and grid_step is not None:
        smoothing = (int(subset_size), SMOOTHING_WINDOW_STEPS * float(grid_step))
    per = tuple(
        _grain(g, np.asarray(d, dtype=np.float64).reshape(-1, 2), np.asarray(s), strain_window, frame,
               settings.rigid_boundary, gs, e, smoothing)
        for g, d, s, gs, e in zip(grains, displacements, statuses, subs, edges, strict=True)
    )
    boundaries = [p.boundary for p in per]
    n_lost = sum(not np.all(np.isfinite(b)) for b in boundaries)
    box = frame_box(settings, frame, boundaries)
    seen = any(p.outline is not p.boundary for p in per)
    walls = box if settings.box is not None else None
    uncut = [p.outline for p in per]
    if seen:
        # the outlines at the visible edges: every overlap cut to its contact's facet (module docstring)
        # walls only where the settings give the box: the extent of the boundaries (no box given) is not a wall,
        # and the outlines of the outermost grains bulge past it
        cut = facet_outlines(uncut, [g.kind for g in grains], walls)
        per = tuple(_reshaped(p, o) if g.kind == "soft" and np.all(np.isfinite(p.boundary)) else p
                    for g, p, o in zip(grains, per, cut, strict=True))
    nan = float("nan")
    phi, z, z_nr, n_contacts, rel, contacts = nan, nan, nan, -1, nan, None
    if n_lost == 0:
        phi = packing_fraction([p.area for p in per], box)
        # a frame that carries no force: no contact to look for
        diameters = np.array([g.diameter for g in grains], dtype=np.float64)
        balance = settings.force_balance and walls is not None and not unloaded
        near = None  # the boundaries within the force balance's support gap, found with the contacts
        if unloaded:
            contacts = no_contacts(len(boundaries), settings.contact_tolerance)
        else:
            rules = [(settings.contact_tolerance, settings.contact_gap, 0.0)]
            if balance and settings.balance_support_gap > 0:
                rules.append((0.0, settings.balance_support_gap, 0.0))
            found = contacts_by_rules(boundaries, rules, box=box, diameters=diameters)
            contacts, near = found[0], (found[1] if len(found) > 1 else None)
        if seen and not unloaded:  # the lengths where the outlines overlap (module docstring)
            contacts = lengths_from_outlines(contacts, uncut, box=walls, diameters=diameters)
        if balance:
            # only the contacts some equilibrium of the network can load (`metrics.contacts.loadable`); the
            # outlines' lengths leave the pairs and walls as they are
            centers = np.array([polygon_centroid(b) for b in boundaries])
            contacts = subset(contacts, *_balanced(contacts, near, centers, boundaries, box, diameters, settings,
                                                   frame, pressed))
        coord = coordination(contacts)
        z, z_nr, n_contacts = coord.z, coord.z_no_rattlers, coord.n_contacts
        rel = float(np.mean(contacts.relative_lengths)) if len(contacts.pairs) else 0.0
    if settings.contact_zones and contacts is not None and len(contacts.pairs) + len(contacts.wall_particles):
        per = _with_contact_zones(grains, per, contacts, settings, strain_window)
    soft = [p for g, p in zip(grains, per, strict=True) if g.kind == "soft"]
    pooled = frame_strain([p.strain for p in soft]) if soft else None
    pooled_mean = frame_strain([p.mean_strain for p in soft]) if soft else None
    return FrameObservables(
        frame=int(frame),
        grains=per,
        box=box,
        phi=phi,
        Z=z,
        Z_no_rattlers=z_nr,
        n_contacts=int(n_contacts),
        rel_contact_length=rel,
        vm_mean_soft=pooled_mean.mean if pooled_mean is not None else nan,
        vm_std_soft=pooled.std if pooled is not None else nan,
        asphericity_soft=float(np.nanmean([p.asphericity for p in soft])) if soft else nan,
        n_lost=int(n_lost),
        contacts=contacts,
    )
