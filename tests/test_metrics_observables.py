"""metrics.frame_observables against frames whose every observable is known in closed form: disks moved by
exact affine maps (an affine field is what the least-squares window and the boundary extrapolation reproduce
exactly), in a box whose piston steps in."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from dic.status import Status
from metrics import Grain, MetricsSettings, frame_box, frame_observables
from metrics.fields import cell_areas
from metrics.geometry import asphericity, polygon_area

RADIUS = 20.0
#: two soft grains (squeezed along x) touching with a 0.5 px gap after the squeeze, and a rigid one far off
CENTRES = np.array([[60.0, 60.0], [100.0, 60.0], [60.0, 140.0]])
F_SOFT = np.array([[0.98, 0.0], [0.0, 1.01]])
KINDS = ("soft", "soft", "rigid")


def _grain(c: np.ndarray, kind: str) -> Grain:
    t = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    contour = c + RADIUS * np.column_stack([np.cos(t), np.sin(t)])
    g = np.arange(-RADIUS, RADIUS + 1, 3.0)
    xx, yy = np.meshgrid(g, g)
    pts = np.column_stack([xx.ravel(), yy.ravel()])
    pts = c + pts[np.hypot(*pts.T) < RADIUS - 3]
    return Grain(kind, pts, contour, 2 * RADIUS)


def _maps():
    """(F, translation) of each grain: the soft ones squeezed about their centres and moved so that their
    gap is 0.5 px, the rigid one turned by 5 degrees."""
    a = np.deg2rad(5.0)
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    gap = CENTRES[1, 0] - CENTRES[0, 0] - 2 * RADIUS * F_SOFT[0, 0]  # 0.8 px after the squeeze
    return [(F_SOFT, np.zeros(2)), (F_SOFT, np.array([-(gap - 0.5), 0.0])), (rot, np.array([1.0, -2.0]))]


def _fields(grains, fail=()):
    disp, status = [], []
    for i, (g, (F, t)) in enumerate(zip(grains, _maps(), strict=True)):
        c = CENTRES[i]
        u = (g.points - c) @ (F - np.eye(2)).T + t
        st = np.zeros(len(u), np.int8)
        if i in fail:
            st[:] = Status.DIVERGED
            u[:] = np.nan
        disp.append(u)
        status.append(st)
    return disp, status


#: without the contacts' Hertz fields (`metrics.contact_zones`): these grains touch without pressing, their
#: fields are the exact affine maps, and the spread of the von Mises measure is 0
SETTINGS = MetricsSettings(box=(30.0, 140.0, 20.0, 180.0), piston_wall="x_max", piston_step=2.5,
                           contact_tolerance=2.0, contact_zones=False)


def test_every_observable_of_an_affine_frame():
    grains = [_grain(c, k) for c, k in zip(CENTRES, KINDS, strict=True)]
    disp, status = _fields(grains)
    obs = frame_observables(grains, disp, status, strain_window=8.0, settings=SETTINGS, frame=4)
    # the piston has moved in by 4 steps of 2.5 px
    assert (obs.box.x_min, obs.box.x_max, obs.box.y_min, obs.box.y_max) == (30.0, 130.0, 20.0, 180.0)
    assert obs.frame == 4 and obs.n_grains == 3 and obs.n_lost == 0
    areas = []
    for i, (go, (F, t)) in enumerate(zip(obs.grains, _maps(), strict=True)):
        np.testing.assert_allclose(go.grad, np.broadcast_to(F - np.eye(2), go.grad.shape), atol=1e-12)
        np.testing.assert_allclose(go.C, np.broadcast_to(F.T @ F, go.C.shape), atol=1e-12)
        # boundary: the contour carried by the exact map
        want = CENTRES[i] + (grains[i].contour - CENTRES[i]) @ F.T + t
        np.testing.assert_allclose(go.boundary, want, atol=1e-9)
        assert go.area == pytest.approx(np.linalg.det(F) * polygon_area(grains[i].contour), rel=1e-12)
        areas.append(go.area)
        assert go.converged_fraction == 1.0 and go.vm_std == pytest.approx(0.0, abs=1e-12)
    # von Mises of the squeeze diag(0.98, 1.01): C = diag(0.9604, 1.0201), measure^2 = 0.9604^2 + 1.0201^2
    # - 0.9604 * 1.0201 (worked by hand: 0.92236816 + 1.04060401 - 0.97970404); 1 for the rotation
    vm_soft = np.sqrt(0.92236816 + 1.04060401 - 0.97970404)
    assert obs.grains[0].vm_mean == pytest.approx(vm_soft, rel=1e-12)
    assert obs.grains[2].vm_mean == pytest.approx(1.0, abs=1e-12)
    assert obs.vm_mean_soft == pytest.approx(vm_soft, rel=1e-12) and obs.vm_std_soft == pytest.approx(0, abs=1e-12)
    assert obs.phi == pytest.approx(sum(areas) / (100.0 * 160.0), rel=1e-12)
    # one contact between the two soft grains (0.5 px apart), none with the walls; Z = 2 * 1 / 3
    assert obs.n_contacts == 1 and obs.Z == pytest.approx(2 / 3)
    assert obs.contacts.pairs.tolist() == [[0, 1]] and len(obs.contacts.wall_particles) == 0
    assert 0 < obs.rel_contact_length < 0.5
    # the rigid grain keeps its (polygonal) circle's asphericity; the squeezed circles are ellipses of semi-axes
    # a = 0.98 r, b = 1.01 r: p^2 / (4 pi s) with Ramanujan's perimeter, relative to the same polygon's circle
    assert obs.grains[2].asphericity == pytest.approx(asphericity(grains[2].contour), rel=1e-12)
    a, b = 0.98, 1.01
    p = np.pi * (3 * (a + b) - np.sqrt((3 * a + b) * (a + 3 * b)))
    ellipse = p**2 / (4 * np.pi * np.pi * a * b)
    assert obs.asphericity_soft / obs.grains[2].asphericity == pytest.approx(ellipse, rel=1e-6)
    assert ellipse - 1 > 1e-5  # ... which differs from a circle's at this tolerance
    assert set(obs.scalars()) == set(obs.SCALARS)
    # the same frame carrying no force (metrics.MetricsSettings.unloaded_force): the same geometry, no contact
    idle = frame_observables(grains, disp, status, strain_window=8.0, settings=SETTINGS, frame=4, unloaded=True)
    assert idle.phi == obs.phi and idle.vm_mean_soft == obs.vm_mean_soft
    assert idle.n_contacts == 0 and idle.Z == 0.0 and idle.rel_contact_length == 0.0
    assert len(idle.contacts.pairs) == len(idle.contacts.wall_particles) == 0
    # with the force balance (metrics.MetricsSettings.force_balance): the two soft grains touch only each
    # other, so nothing can press them together and the contact goes; the geometry stays
    held = frame_observables(grains, disp, status, strain_window=8.0, frame=4,
                             settings=replace(SETTINGS, force_balance=True))
    assert held.phi == obs.phi and held.n_contacts == 0 and held.Z == 0.0
    # with the contacts' Hertz fields (the default): the soft pair's contact adds its spread to both grains
    # (metrics.hertz), the means and the geometry stay; the rigid grain and a frame with no contact are as before
    zoned = frame_observables(grains, disp, status, strain_window=8.0, frame=4,
                              settings=replace(SETTINGS, contact_zones=True))
    assert zoned.grains[0].vm_std > 1e-4 and zoned.grains[1].vm_std > 1e-4 and zoned.vm_std_soft > 1e-4
    assert zoned.grains[2].vm_std == obs.grains[2].vm_std
    assert zoned.vm_mean_soft == obs.vm_mean_soft and zoned.phi == obs.phi and zoned.Z == obs.Z
    assert [g.vm_mean for g in zoned.grains] == [g.vm_mean for g in obs.grains]
    idle_zoned = frame_observables(grains, disp, status, strain_window=8.0, frame=4, unloaded=True,
                                   settings=replace(SETTINGS, contact_zones=True))
    assert idle_zoned.vm_std_soft == idle.vm_std_soft


def test_force_balance_is_not_broken_by_a_contact_the_boundaries_missed():
    """Two grains in a row between the walls, each touching its wall, 0.25 px apart from each other (beyond
    `metrics.config.CONTACT_GAP_PX`: a loaded contact the boundaries missed). Without the balance's support
    (``balance_support_gap`` 0) neither grain can balance its wall's push and both wall contacts go; with it
    (the default, 0.3 px) they stay, and the pair is still not counted."""
    y = 60.0
    centres = np.array([[30.0 + RADIUS, y], [30.0 + 3 * RADIUS + 0.25, y]])
    grains = [_grain(c, "soft") for c in centres]
    disp = [np.zeros((len(g.points), 2)) for g in grains]
    status = [np.zeros(len(g.points), np.int8) for g in grains]
    box = (30.0, 30.0 + 4 * RADIUS + 0.25, 20.0, 180.0)
    base = MetricsSettings(box=box, piston_wall="x_max", force_balance=True)
    raw = frame_observables(grains, disp, status, strain_window=8.0, settings=replace(base, force_balance=False))
    assert len(raw.contacts.pairs) == 0 and sorted(raw.contacts.walls) == ["x_max", "x_min"]
    cut = frame_observables(grains, disp, status, strain_window=8.0, settings=replace(base, balance_support_gap=0.0))
    assert len(cut.contacts.wall_particles) == 0 and cut.Z == 0.0
    held = frame_observables(grains, disp, status, strain_window=8.0, settings=base)
    assert len(held.contacts.pairs) == 0 and sorted(held.contacts.walls) == ["x_max", "x_min"]
    assert held.n_contacts == raw.n_contacts and held.Z == raw.Z


def test_a_grain_without_boundary_makes_the_frame_figures_nan():
    grains = [_grain(c, k) for c, k in zip(CENTRES, KINDS, strict=True)]
    disp, status = _fields(grains, fail=(1,))
    obs = frame_observables(grains, disp, status, strain_window=8.0, settings=SETTINGS)
    assert obs.n_lost == 1 and np.all(np.isnan(obs.grains[1].boundary)) and np.isnan(obs.grains[1].area)
    assert np.isnan(obs.phi) and np.isnan(obs.Z) and obs.n_contacts == -1 and obs.contacts is None
    assert obs.grains[1].converged_fraction == 0.0
    # the soft statistics pool the soft grain that has values
    assert np.isfinite(obs.vm_mean_soft)
    # without a box the frame's box is the extent of the boundaries, which needs at least one of them
    box = frame_box(MetricsSettings(), 0, [g.boundary for g in obs.grains])
    assert box.x_min == pytest.approx(obs.grains[0].boundary[:, 0].min())
    with pytest.raises(ValueError, match="no box"):
        frame_box(MetricsSettings(), 0, [np.full((3, 2), np.nan)])
    with pytest.raises(ValueError, match="one of each"):
        frame_observables(grains, disp[:2], status, strain_window=8.0)


def test_mean_von_mises_from_the_subset_gradients_is_not_smoothed():
    """A soft grain sheared back and forth across itself (``E12`` varies as a sine): the von Mises mean holds
    the mean square of the shear, which the strain window's plane fit smooths away. Given the points' own
    gradients (exact here, as a subset's would be without noise), ``<C>`` is their mean, exactly; the window's
    field, drawn and used for ``sigma_C``, is what it was."""
    from dic.strain import right_cauchy_green, von_mises

    c = np.array([60.0, 60.0])
    g = _grain(c, "soft")
    a, k = 0.8, 2 * np.pi / 24.0  # 0.8 px amplitude, 24 px wavelength: shear up to 0.2
    rel = g.points - c
    disp = np.column_stack([a * np.sin(k * rel[:, 1]), a * np.sin(k * rel[:, 0])])
    grad = np.zeros((len(rel), 2, 2))
    grad[:, 0, 1] = a * k * np.cos(k * rel[:, 1])
    grad[:, 1, 0] = a * k * np.cos(k * rel[:, 0])
    status = np.zeros(len(rel), np.int8)
    st = MetricsSettings(box=(0.0, 200.0, 0.0, 200.0))
    window = frame_observables([g], [disp], [status], strain_window=8.0, settings=st)
    mine = frame_observables([g], [disp], [status], strain_window=8.0, settings=st, subset_gradients=[grad])
    exact = von_mises(right_cauchy_green(grad))
    w = cell_areas(g.points, g.contour)  # each point weighted by the area it stands for
    assert mine.vm_mean_soft == pytest.approx(np.sum(w * exact) / w.sum(), abs=1e-12)
    assert mine.grains[0].vm_mean == pytest.approx(np.sum(w * exact) / w.sum(), abs=1e-12)
    assert np.sum(w * exact) / w.sum() - window.vm_mean_soft > 5e-3  # the window's smoothing lowers the mean
    assert mine.vm_std_soft == window.vm_std_soft
    assert np.array_equal(mine.grains[0].von_mises, window.grains[0].von_mises, equal_nan=True)
    # a point that did not converge is left out of the mean
    status[0] = Status.DIVERGED
    part = frame_observables([g], [disp], [status], strain_window=8.0, settings=st, subset_gradients=[grad])
    w = cell_areas(g.points, g.contour, status == Status.CONVERGED)
    assert w[0] == 0 and part.vm_mean_soft == pytest.approx(np.sum(w * exact) / w.sum(), abs=1e-12)
    with pytest.raises(ValueError, match="subset gradient"):
        frame_observables([g], [disp], [status], strain_window=8.0, settings=st, subset_gradients=[])


def test_mean_von_mises_corrects_the_subsets_smoothing_of_soft_grains():
    """Given the subset size and grid step, ``<C>`` of a soft grain can come from its subset gradients corrected
    for the subsets' smoothing (`dic.strain.subset_smoothing_correction`): a cubic field read through 21 px
    subsets gives the exact field's mean back with `MetricsSettings.subset_smoothing` (off by default); without
    it, or without the subset size, the gradients as given; a rigid grain's are never touched."""
    from dic.strain import right_cauchy_green, von_mises
    from tests.test_strain import _cubic

    c = np.array([100.0, 75.0])
    g = _grain(c, "soft")  # points every 3 px
    G, seen = _cubic(g.points)
    disp = np.zeros((len(G), 2))
    status = np.zeros(len(G), np.int8)
    st = MetricsSettings(box=(0.0, 200.0, 0.0, 200.0), subset_smoothing=True)
    w = cell_areas(g.points, g.contour)
    exact = np.sum(w * von_mises(right_cauchy_green(G))) / w.sum()
    biased = np.sum(w * von_mises(right_cauchy_green(seen))) / w.sum()
    assert abs(biased - exact) > 2e-5  # 4e-5: what the correction must remove
    kw = {"strain_window": 8.0, "subset_gradients": [seen]}
    got = frame_observables([g], [disp], [status], settings=st, subset_size=21, grid_step=3.0, **kw)
    assert got.vm_mean_soft == pytest.approx(exact, abs=1e-12)
    off = frame_observables([g], [disp], [status], settings=replace(st, subset_smoothing=False), subset_size=21,
                            grid_step=3.0, **kw)
    assert off.vm_mean_soft == pytest.approx(biased, abs=1e-12)
    assert frame_observables([g], [disp], [status], settings=st, **kw).vm_mean_soft == pytest.approx(biased, abs=1e-12)
    rigid = replace(g, kind="rigid")
    r = frame_observables([rigid], [disp], [status], settings=st, subset_size=21, grid_step=3.0, **kw)
    assert r.grains[0].vm_mean == pytest.approx(biased, abs=1e-12)


def test_shapes_from_the_visible_edges_and_contacts_from_the_field():
    """Edge offsets move a soft grain's outline (area, phi, asphericity); its boundary and the contacts stay
    the field's; an overlap of outlines is cut to the facet; a rigid grain and a grain without offsets keep
    their boundary."""
    grains = [_grain(c, k) for c, k in zip(CENTRES, KINDS, strict=True)]
    disp, status = _fields(grains)
    kw = dict(strain_window=8.0, settings=SETTINGS, frame=4)
    plain = frame_observables(grains, disp, status, **kw)
    for g in plain.grains:
        assert g.outline is g.boundary
    # grain 0's edge lies 0.3 px outside its field outline (a bulge the field missed), except where it faces
    # grain 1 (a contact hides its edge: half the offset there); grain 1 has none; the rigid grain's are ignored
    angle = np.abs(np.angle(np.exp(1j * np.linspace(0, 2 * np.pi, 400, endpoint=False))))
    t0 = np.where(angle < 0.6, np.nan, 0.3)
    edges = [t0, None, np.full(len(grains[2].contour), 5.0)]
    obs = frame_observables(grains, disp, status, edge_offsets=edges, **kw)
    for a, b in zip(obs.grains, plain.grains, strict=True):
        np.testing.assert_array_equal(a.boundary, b.boundary)
    assert obs.contacts.pairs.tolist() == plain.contacts.pairs.tolist()
    np.testing.assert_array_equal(obs.contacts.lengths, plain.contacts.lengths)
    np.testing.assert_array_equal(obs.grains[1].outline, obs.grains[1].boundary)  # 0.35 px apart: not cut
    assert obs.grains[2].outline is obs.grains[2].boundary
    from metrics.geometry import signed_distance

    out = signed_distance(obs.grains[0].outline, plain.grains[0].boundary)
    np.testing.assert_allclose(out[angle > 1.0], 0.3, atol=2e-3)  # the field's ellipse, 0.3 px out
    np.testing.assert_allclose(out[angle < 0.2], 0.15, atol=2e-3)
    # the area grows by the offsets times the perimeter, and phi with it
    grow = obs.grains[0].area - plain.grains[0].area
    assert grow == pytest.approx(np.mean(out) * plain.grains[0].perimeter, rel=0.02)
    assert obs.phi - plain.phi == pytest.approx(grow / (100.0 * 160.0), rel=1e-9)
    assert obs.grains[0].asphericity == pytest.approx(asphericity(obs.grains[0].outline), rel=1e-12)
    assert obs.asphericity_soft == pytest.approx(np.mean([obs.grains[0].asphericity, obs.grains[1].asphericity]))
    # an edge 1 px out on the side facing grain 1 (0.5 px away): the outlines overlap; the soft pair's
    # facet is halfway, so neither outline enters the other
    t_in = np.full(len(grains[0].contour), 1.0)
    near = frame_observables(grains, disp, status, edge_offsets=[t_in, np.full(400, 1.0), None], **kw)
    o0, o1 = near.grains[0].outline, near.grains[1].outline
    assert signed_distance(o0, o1).min() > -0.1 and signed_distance(o1, o0).min() > -0.1
    with pytest.raises(ValueError, match="edge offset"):
        frame_observables(grains, disp, status, edge_offsets=edges[:2], **kw)
    with pytest.raises(ValueError, match="edge offsets have shape"):
        frame_observables(grains, disp, status, edge_offsets=[t0[:10], None, None], **kw)


def test_without_a_box_the_extent_of_the_boundaries_does_not_cut_the_outlines():
    """No box given: the frame's box is the boundaries' extent, which is not a wall; an outermost soft grain
    whose edge lies outside its boundary keeps that edge."""
    grains = [_grain(c, k) for c, k in zip(CENTRES, KINDS, strict=True)]
    disp, status = _fields(grains)
    edges = [np.full(400, 0.5), None, None]
    obs = frame_observables(grains, disp, status, strain_window=8.0, settings=MetricsSettings(), edge_offsets=edges)
    x_min = min(g.boundary[:, 0].min() for g in obs.grains)
    assert obs.box.x_min == pytest.approx(x_min)
    assert obs.grains[0].outline[:, 0].min() < x_min - 0.4  # 0.5 px out, not cut at the extent
