"""Per-particle observables: von Mises statistics and the deformed boundary."""

from __future__ import annotations

import numpy as np
import pytest

from dic.status import Status
from metrics import (
    deformed_boundary,
    frame_strain,
    particle_strain,
    polygon_area,
    polygon_perimeter,
    rigid_boundary,
    rigid_motion,
    von_mises_field,
)


def disk_setup(rng, *, centre=(1200.0, 800.0), radius=300.0, n_points=400, m=256):
    t = np.linspace(0.0, 2.0 * np.pi, m, endpoint=False)
    contour = np.asarray(centre) + radius * np.stack([np.cos(t), np.sin(t)], axis=1)
    # scattered DIC points strictly inside, as subsets cannot reach the edge
    r = 0.85 * radius * np.sqrt(rng.uniform(0, 1, n_points))
    th = rng.uniform(0, 2 * np.pi, n_points)
    points = np.asarray(centre) + np.stack([r * np.cos(th), r * np.sin(th)], axis=1)
    return contour, points


def test_deformed_boundary_of_a_disk_under_an_affine_field_is_the_analytic_ellipse():
    rng = np.random.default_rng(5)
    centre, radius = np.array([1200.0, 800.0]), 300.0
    contour, points = disk_setup(rng, centre=centre, radius=radius)
    F = np.array([[0.93, 0.04], [-0.02, 1.05]])  # compression along x, some shear
    shift = np.array([35.5, -12.25])
    disp = (points - centre) @ (F - np.eye(2)).T + shift
    u, v = disp[:, 0].copy(), disp[:, 1].copy()
    nan = rng.choice(len(points), 40, replace=False)
    u[nan[:20]] = np.nan
    v[nan[20:]] = np.nan
    status = np.full(len(points), Status.CONVERGED)
    failed = np.setdiff1d(np.arange(len(points)), nan)[:15]
    status[failed] = Status.DIVERGED
    u[failed] += 500.0  # garbage values that must not be used
    status[nan] = Status.NAN_INPUT

    out = deformed_boundary(contour, points, u, v, status=status)

    # analytic: x = c + t + F (X - c); the image of the circle is the ellipse
    # (x - c - t)^T (F F^T)^-1 (x - c - t) = R^2
    want = centre + shift + (contour - centre) @ F.T
    np.testing.assert_allclose(out, want, atol=1e-8)
    q = out - centre - shift
    np.testing.assert_allclose(np.einsum("ni,ij,nj->n", q, np.linalg.inv(F @ F.T), q), radius**2, rtol=1e-10)
    # area of the sampled ellipse = det F times the area of the sampled circle
    assert polygon_area(out) == pytest.approx(np.linalg.det(F) * polygon_area(contour), rel=1e-10)


def test_deformed_boundary_uses_status_and_needs_three_points():
    rng = np.random.default_rng(1)
    contour, points = disk_setup(rng, n_points=50)
    u = np.full(50, 2.0)
    v = np.full(50, -1.0)
    bad = np.arange(50) < 25
    u[bad] = 1e3
    status = np.where(bad, Status.MAX_ITERATIONS, Status.CONVERGED)
    out = deformed_boundary(contour, points, u, v, status=status)
    np.testing.assert_allclose(out - contour, np.tile([2.0, -1.0], (len(contour), 1)), atol=1e-9)
    with pytest.raises(ValueError, match="at least 3 valid"):
        deformed_boundary(contour, points, np.full(50, np.nan), v)
    with pytest.raises(ValueError):
        deformed_boundary(contour, points, u[:10], v)


def test_deformed_boundary_of_a_smooth_nonlinear_field_is_close():
    rng = np.random.default_rng(2)
    centre = np.array([500.0, 400.0])
    contour, points = disk_setup(rng, centre=centre, radius=200.0, n_points=800)
    X = points - centre
    u = 1e-4 * X[:, 0] ** 2 - 0.02 * X[:, 1]
    v = -5e-5 * X[:, 0] * X[:, 1]
    out = deformed_boundary(contour, points, u, v)
    Xb = contour - centre
    want = contour + np.stack([1e-4 * Xb[:, 0] ** 2 - 0.02 * Xb[:, 1], -5e-5 * Xb[:, 0] * Xb[:, 1]], axis=1)
    # a local affine fit is exact to first order; the second-order field has curvature ~1e-4 / px
    assert np.max(np.hypot(*(out - want).T)) < 0.5


def test_particle_strain_of_a_uniform_field_by_hand():
    # grad = diag(-0.01, 0.005): C = diag(0.99^2, 1.005^2) = diag(0.9801, 1.010025)
    # vm = sqrt(0.9801^2 + 1.010025^2 - 0.9801 * 1.010025)
    #    = sqrt(0.96059601 + 1.020150500625 - 0.9899255025) = sqrt(0.990821008125)
    want = 0.9953999237115
    grad = np.zeros((30, 2, 2))
    grad[:, 0, 0], grad[:, 1, 1] = -0.01, 0.005
    grad[3] = np.nan
    status = np.full(30, Status.CONVERGED)
    status[7] = Status.LOW_ZNCC
    grad[7] = 0.3  # a failed point with values: must be ignored through its status
    s = particle_strain(grad, status=status)
    assert s.mean == pytest.approx(want, abs=1e-12)
    assert s.std == pytest.approx(0.0, abs=1e-12)
    assert (s.n_valid, s.n_dropped) == (28, 2)
    assert np.isnan(particle_strain(np.full((4, 2, 2), np.nan)).mean)


def test_frame_strain_pools_points_exactly():
    rng = np.random.default_rng(3)
    grads = [rng.normal(0, 0.01, (n, 2, 2)) for n in (50, 120, 7)]
    grads[1][:10] = np.nan
    stats = [particle_strain(g) for g in grads]
    pooled = frame_strain(stats)
    allvm = von_mises_field(np.concatenate(grads))
    allvm = allvm[np.isfinite(allvm)]
    assert pooled.mean == pytest.approx(allvm.mean(), rel=1e-12)
    assert pooled.std == pytest.approx(allvm.std(), rel=1e-10)
    assert (pooled.n_valid, pooled.n_dropped) == (167, 10)


def test_rigid_boundary_carries_the_contour_by_the_fitted_rotation_and_translation():
    rng = np.random.default_rng(7)
    centre = np.array([300.0, 250.0])
    contour, points = disk_setup(rng, centre=centre, radius=60.0, n_points=300)
    a = np.deg2rad(3.0)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    shift = np.array([4.25, -1.5])
    disp = centre + shift + (points - centre) @ R.T - points
    u, v = disp[:, 0].copy(), disp[:, 1].copy()
    status = np.full(len(points), Status.CONVERGED)
    status[:30] = Status.DIVERGED
    u[:30] += 50.0  # garbage that must not be used
    got_R, c, c_def = rigid_motion(points, u, v, status=status)
    np.testing.assert_allclose(got_R, R, atol=1e-12)
    want = centre + shift + (contour - centre) @ R.T
    np.testing.assert_allclose(rigid_boundary(contour, points, u, v, status=status), want, atol=1e-9)
    # noise of 0.05 px on every point: the whole-grain fit averages it out where the local affine extrapolation
    # of the nearest points carries it to the edge
    noisy_u = u + rng.normal(0.0, 0.05, len(u))
    noisy_v = v + rng.normal(0.0, 0.05, len(v))
    err_rigid = np.hypot(*(rigid_boundary(contour, points, noisy_u, noisy_v, status=status) - want).T)
    err_local = np.hypot(*(deformed_boundary(contour, points, noisy_u, noisy_v, status=status) - want).T)
    assert err_rigid.max() < 0.02 < np.sqrt(np.mean(err_local**2))
    with pytest.raises(ValueError, match="at least 2 valid"):
        rigid_motion(points, np.full(len(points), np.nan), v)


def test_rigid_outline_is_the_circle_of_a_wandering_contour_and_leaves_other_shapes():
    """A disk's contour that wanders +-0.2 px about the circle, slowly along the edge (as a segmented speckled
    disk's does): its rigid outline is the circle to ~0.01 px, at the contour's own angles. An ellipse (axes 5 %
    apart) and a contour too short to fit keep their vertices."""
    from metrics.fields import rigid_outline

    t = np.linspace(0, 2 * np.pi, 600, endpoint=False)
    wander = 0.15 * np.sin(3 * t + 0.4) + 0.08 * np.cos(5 * t)  # RMS 0.12 px (a first harmonic would be a shift)
    c0, r0 = np.array([120.0, 80.0]), 40.0
    contour = c0 + (r0 + wander)[:, None] * np.column_stack([np.cos(t), np.sin(t)])
    out = rigid_outline(contour)
    assert np.max(np.abs(np.hypot(*(out - c0).T) - r0)) < 0.02
    ang = np.arctan2(*(out - c0).T[::-1])
    np.testing.assert_allclose(np.angle(np.exp(1j * (ang - t))), 0.0, atol=2e-3)
    ellipse = c0 + np.column_stack([42.0 * np.cos(t), 40.0 * np.sin(t)])
    assert np.array_equal(rigid_outline(ellipse), ellipse)
    assert np.array_equal(rigid_outline(contour[:5]), contour[:5])
    assert np.array_equal(rigid_outline(contour, max_rms=0.0), contour)


def test_continuous_boundary_is_exact_for_an_affine_field_and_has_no_zigzag():
    rng = np.random.default_rng(7)
    centre = np.array([500.0, 400.0])
    contour, points = disk_setup(rng, centre=centre, radius=200.0, n_points=600, m=2000)
    F = np.array([[0.95, 0.03], [0.01, 1.04]])
    d = (points - centre) @ (F - np.eye(2)).T + np.array([3.0, -2.0])
    exact = deformed_boundary(contour, points, d[:, 0], d[:, 1], continuous=True)
    want = centre + (contour - centre) @ F.T + np.array([3.0, -2.0])
    assert np.max(np.hypot(*(exact - want).T)) < 1e-8
    X = points - centre
    u, v = 1e-4 * X[:, 0] ** 2 - 0.02 * X[:, 1], -5e-5 * X[:, 0] * X[:, 1]

    Xb = contour - centre
    truth = contour + np.stack([1e-4 * Xb[:, 0] ** 2 - 0.02 * Xb[:, 1], -5e-5 * Xb[:, 0] * Xb[:, 1]], axis=1)
    noise = np.random.default_rng(8).normal(0.0, 0.02, (len(points), 2))  # the DIC's
    # the equal-weight fit jumps where its set of neighbours changes: a zigzag that lengthens the outline
    # (perimeter +2.1e-4 noise-free, +4.9e-4 with the noise; the weighted fit: +1e-6, +5e-5)
    for du, dv, bound in ((0.0, 0.0, 1e-5), (noise[:, 0], noise[:, 1], 1.5e-4)):
        equal = deformed_boundary(contour, points, u + du, v + dv)
        smooth = deformed_boundary(contour, points, u + du, v + dv, continuous=True)
        excess = [polygon_perimeter(b) / polygon_perimeter(truth) - 1.0 for b in (equal, smooth)]
        assert abs(excess[1]) < bound < excess[0], excess
        assert np.max(np.hypot(*(smooth - truth).T)) < 0.5
        # both from one neighbour search: the same outlines
        from metrics import field_outlines

        pair = field_outlines(contour, points, u + du, v + dv)
        np.testing.assert_allclose(pair[0], equal, atol=1e-9)
        np.testing.assert_allclose(pair[1], smooth, atol=1e-9)


def test_edge_outline_moves_along_the_normals_bridges_the_gaps_and_smooths():
    from metrics import edge_outline

    t = np.linspace(0.0, 2.0 * np.pi, 720, endpoint=False)
    circle = np.column_stack([np.cos(t), np.sin(t)]) * 50.0 + 100.0
    off = np.full(720, 0.8)
    off[100:160] = np.nan  # a contact hides the edge: half the offset of both sides is carried across it
    r = np.hypot(*(edge_outline(circle, off, smoothing=0.0) - 100.0).T)
    assert np.allclose(r[off == 0.8], 50.8) and np.allclose(r[100:160], 50.4)
    r = np.hypot(*(edge_outline(circle, off, smoothing=0.0, hidden=1.0) - 100.0).T)
    assert np.allclose(r, 50.8)
    ramp = np.where(np.arange(720) < 360, 0.0, 1.0)  # a step of 1 px, smoothed over 2 px of arc
    sm = np.hypot(*(edge_outline(circle, ramp, smoothing=2.0) - 100.0).T) - 50.0
    assert 0.0 < sm[359] < 0.5 < sm[361] < 1.0 and abs(sm[180]) < 1e-9 and abs(sm[540] - 1.0) < 1e-9
    # too few offsets: the outline as it was; bad shapes refused
    assert np.array_equal(edge_outline(circle, np.full(720, np.nan)), circle)
    with pytest.raises(ValueError, match="offsets"):
        edge_outline(circle, np.zeros(719))


def test_edge_offsets_that_fold_the_outline_back_count_as_hidden():
    # an edge found further inward than the outline curves (on the bench: 2-4 px out beside a contact's tight
    # corner) folds the moved outline back on itself; those offsets and EDGE_FOLD_VERTICES either side are
    # treated as hidden, so the outline bridges them as it bridges a contact
    from metrics import edge_outline
    from metrics.config import EDGE_FOLD_VERTICES

    t = np.linspace(0.0, 2.0 * np.pi, 720, endpoint=False)
    circle = np.column_stack([np.cos(t), np.sin(t)]) * 50.0 + 100.0
    off = np.full(720, 0.8)
    clean = edge_outline(circle, off, smoothing=0.0)
    assert np.allclose(np.hypot(*(clean - 100.0).T), 50.8)  # no fold: as before
    off[300:320] = -70.0  # past the centre: the moved stretch runs backwards
    out = edge_outline(circle, off, smoothing=0.0)
    step = np.roll(out, -1, axis=0) - out
    assert np.all(np.sum(step * (np.roll(circle, -1, axis=0) - circle), axis=1) > 0)  # no segment reversed
    r = np.hypot(*(out - 100.0).T)
    hidden = np.arange(300 - EDGE_FOLD_VERTICES, 320 + EDGE_FOLD_VERTICES)
    assert np.allclose(r[hidden], 50.4) and np.allclose(np.delete(r, hidden), 50.8)


def test_cell_areas_give_the_rim_band_to_the_outer_points():
    """`metrics.fields.cell_areas`: points on a 4 px grid inside a disc of radius 30 px, kept 6 px from its
    edge: an interior point stands for its 4 x 4 square, the outer ring for the band out to the edge, and the
    cells add up to the disc; a point left out gives its area to its neighbours."""
    from metrics.fields import cell_areas
    from metrics.geometry import polygon_area

    t = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    contour = 30.0 * np.column_stack([np.cos(t), np.sin(t)])
    g = np.arange(-28.0, 29.0, 4.0)
    pts = np.array([(x, y) for x in g for y in g if np.hypot(x, y) < 24.0])
    w = cell_areas(pts, contour)
    r = np.hypot(*pts.T)
    assert np.allclose(w[r < 16.0], 16.0)  # interior: the grid's square, exactly at half-spacing samples
    assert w[r > 20.0].min() > 16.0  # the outer ring also stands for the band to the edge
    assert w.sum() == pytest.approx(polygon_area(contour), rel=0.02)  # to the 2 px sampling of the edge
    off = np.ones(len(pts), bool)
    off[0] = False
    w2 = cell_areas(pts, contour, off)
    assert w2[0] == 0 and w2.sum() == pytest.approx(w.sum())
    # the samples are kept per particle: a valid set met again, or a new one, gives what a first call gives
    from metrics import fields

    rng = np.random.default_rng(3)
    sets = [rng.random(len(pts)) > 0.3 for _ in range(3)]
    kept = [cell_areas(pts, contour, v) for v in sets]
    fields._cell_memo.clear()
    for v, k in zip(sets, kept, strict=True):
        fields._cell_memo.clear()
        assert np.array_equal(cell_areas(pts, contour, v), k)
        assert k[~v].sum() == 0 and k.sum() == pytest.approx(w.sum())
    # weighted statistics: a constant field is that constant; weights of the wrong shape are refused
    grad = np.zeros((len(pts), 2, 2))
    s = particle_strain(grad, weights=w)
    assert s.mean == pytest.approx(1.0) and s.std == pytest.approx(0.0, abs=1e-12) and s.weight == pytest.approx(w.sum())
    with pytest.raises(ValueError, match="weights"):
        particle_strain(grad, weights=w[:-1])


def _numpy_boundary_fits(contour, Xv, dv, k, weighted):
    """The fits written independently: (M, k, 3) design matrices, sqrt-weighted rows, each solved by its
    pseudo-inverse (the least-squares solution; the minimum-norm one where the neighbours are collinear)."""
    from scipy.spatial import cKDTree

    dist, idx = cKDTree(Xv).query(contour, k=k + 1)
    dx = Xv[idx[:, :k]] - contour[:, None, :]
    scale = np.maximum(np.sqrt(np.mean(np.sum(dx**2, axis=2), axis=1)), 1e-12)[:, None, None]
    A = np.concatenate([np.ones(dx.shape[:2] + (1,)), dx / scale], axis=2)
    b = dv[idx[:, :k]]
    if weighted:
        w = np.clip(1.0 - (dist[:, :k] / np.maximum(dist[:, k:], 1e-12)) ** 2, 0.0, 1.0) ** 2
        A, b = A * np.sqrt(w)[:, :, None], b * np.sqrt(w)[:, :, None]
    return contour + (np.linalg.pinv(A, rcond=1e-8) @ b)[:, 0, :]


def test_boundary_fit_kernel_equals_the_batched_least_squares():
    """dic.kernels.strain.boundary_affine_fits (deformed_boundary's fits, one kernel) gives each fit's
    least-squares solution to rounding, with equal and continuous weights, and hands the ill-conditioned fits
    (collinear neighbours) to the minimum-norm solution."""
    from metrics.config import BOUNDARY_NEIGHBOURS as K
    from metrics.fields import field_outlines

    rng = np.random.default_rng(9)
    contour, points = disk_setup(rng, radius=150.0, n_points=600, m=700)
    X = points - points.mean(axis=0)
    u = 0.01 * X[:, 0] + 2e-4 * X[:, 1] ** 2 + rng.normal(0, 0.02, len(X))
    v = -0.02 * X[:, 1] + 1e-4 * X[:, 0] * X[:, 1] + rng.normal(0, 0.02, len(X))
    equal, smooth = field_outlines(contour, points, u, v)
    dv = np.column_stack([u, v])
    np.testing.assert_allclose(equal, _numpy_boundary_fits(contour, points, dv, K, False), rtol=0, atol=1e-9)
    np.testing.assert_allclose(smooth, _numpy_boundary_fits(contour, points, dv, K, True), rtol=0, atol=1e-9)
    assert np.abs(equal - smooth).max() > 1e-3  # the two weightings differ: each was compared
    # every point on one line: every fit is rank-deficient, solved by the minimum-norm least squares
    line = np.column_stack([np.linspace(1000.0, 1400.0, 40), np.full(40, 800.0)])
    dl = np.column_stack([0.01 * (line[:, 0] - 1200.0), np.full(40, -1.0)])
    got = deformed_boundary(contour, line, dl[:, 0], dl[:, 1])
    np.testing.assert_allclose(got, _numpy_boundary_fits(contour, line, dl, K, False), rtol=0, atol=1e-9)
    assert np.all(np.isfinite(got))
