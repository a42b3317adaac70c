"""Strain measures and least-squares gradients against closed forms."""

from __future__ import annotations

import numpy as np
import pytest

from dic.strain import (
    deformation_gradient,
    green_lagrange,
    least_squares_gradient,
    right_cauchy_green,
    subset_smoothing_correction,
    von_mises,
)


def test_strain_measures_of_a_known_gradient():
    g = np.array([[[0.1, 0.02], [-0.03, -0.05]]])
    # worked by hand: F = [[1.1, 0.02], [-0.03, 0.95]];  C = F^T F = [[1.21 + 0.0009, 0.022 - 0.0285],
    # [., 0.0004 + 0.9025]]
    np.testing.assert_allclose(deformation_gradient(g)[0], [[1.1, 0.02], [-0.03, 0.95]], atol=1e-15)
    np.testing.assert_allclose(right_cauchy_green(g)[0], [[1.2109, -0.0065], [-0.0065, 0.9029]], atol=1e-15)
    np.testing.assert_allclose(green_lagrange(g)[0], [[0.10545, -0.00325], [-0.00325, -0.04855]], atol=1e-15)


# von Mises measure of C for deformations whose value follows from the deformation itself, not from the formula:
# F = s I (isotropic scaling, area ratio s^2): C = s^2 I, and the measure is the area ratio s^2;
# F = [[1, g], [0, 1]] (simple shear): C = [[1, g], [g, 1 + g^2]], measure^2 = 1 + 4 g^2 + g^4 (worked by hand);
# F = diag(l, 1/l) (isochoric pure shear, l = 1.1): C = diag(1.21, 1/1.21), measure^2 = 1.21^2 + 1.21^-2 - 1.
KNOWN = [
    (np.diag([0.98, 0.98]), 0.98**2),
    (np.diag([1.05, 1.05]), 1.05**2),
    (np.array([[1.0, 0.3], [0.0, 1.0]]), np.sqrt(1.3681)),
    (np.diag([1.1, 1 / 1.1]), np.sqrt(1.4641 + 1 / 1.4641 - 1.0)),
]


@pytest.mark.parametrize(("F", "want"), KNOWN)
def test_von_mises_of_known_deformations(F, want):
    C = right_cauchy_green((F - np.eye(2))[None])
    assert von_mises(C)[0] == pytest.approx(want, rel=1e-13)
    # objective: turning the deformed body (F -> R F) leaves C, hence the measure, unchanged; describing the
    # same body in turned axes (C -> Q^T C Q) leaves the measure unchanged too (an invariant of C)
    a = np.deg2rad(23.0)
    Q = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    assert von_mises(right_cauchy_green((Q @ F - np.eye(2))[None]))[0] == pytest.approx(want, rel=1e-13)
    assert von_mises((Q.T @ C[0] @ Q)[None])[0] == pytest.approx(want, rel=1e-13)


def test_von_mises_is_one_for_rotations_and_below_one_in_compression():
    a = np.deg2rad(37.0)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    assert von_mises(right_cauchy_green((R - np.eye(2))[None]))[0] == pytest.approx(1.0, abs=1e-14)
    g = np.diag([-0.004, -0.004])[None]
    vm = von_mises(right_cauchy_green(g))[0]
    assert vm < 1 and vm == pytest.approx(1 + np.trace(green_lagrange(g)[0]), abs=1e-4)
    assert np.isnan(von_mises(np.full((1, 2, 2), np.nan))[0])


def test_least_squares_gradient_recovers_affine_fields_per_region(rng):
    X = rng.uniform(0, 300, (4000, 2))
    A = np.array([[0.012, -0.02], [0.031, 0.004]])
    B = np.array([[-0.05, 0.0], [0.0, 0.02]])
    left = X[:, 0] < 150
    U = np.where(left[:, None], X @ A.T + 2.0, X @ B.T - 1.0)
    U[::13] = np.nan  # failed points drop out
    labels = left.astype(int)
    g = least_squares_gradient(X, U, window=18.0, labels=labels)
    ok = np.isfinite(g[:, 0, 0])
    assert ok.mean() > 0.9
    np.testing.assert_allclose(g[ok & left], np.broadcast_to(A, g[ok & left].shape), atol=1e-12)
    np.testing.assert_allclose(g[ok & ~left], np.broadcast_to(B, g[ok & ~left].shape), atol=1e-12)
    assert np.all(np.isnan(g[::13]))
    # without labels the fits across the interface mix the two bodies
    mixed = least_squares_gradient(X, U, window=18.0)
    near = np.abs(X[:, 0] - 150) < 5
    assert np.nanmax(np.abs(mixed[near] - g[near])) > 1e-3


def test_least_squares_gradient_needs_enough_neighbours():
    X = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [50.0, 50.0]])
    U = np.zeros_like(X)
    g = least_squares_gradient(X, U, window=5.0, min_points=3)
    assert np.all(np.isfinite(g[:3])) and np.all(np.isnan(g[3]))
    collinear = np.column_stack([np.arange(10.0), np.zeros(10)])
    assert np.all(np.isnan(least_squares_gradient(collinear, np.zeros((10, 2)), window=20.0)))
    with pytest.raises(ValueError, match="window"):
        least_squares_gradient(X, U, window=0)


def _cubic(points):
    """u = c x^3 + d x y^2, v = e y^3 about (100, 75): the exact gradient and what a 21 px subset reads."""
    x, y = (points - (100.0, 75.0)).T
    c, d, e = 1e-6, 2e-6, -1.5e-6
    G = np.zeros((len(points), 2, 2))
    G[:, 0, 0], G[:, 0, 1], G[:, 1, 1] = 3 * c * x * x + d * y * y, 2 * d * x * y, 3 * e * y * y
    xs = np.arange(-10.0, 11.0)
    a, b = np.sum(xs**4) / (6 * np.sum(xs**2)), np.mean(xs**2) / 2
    seen = G.copy()
    seen[:, 0, 0] += a * 6 * c + b * 2 * d  # a u_xxx + b u_xyy
    seen[:, 1, 1] += a * 6 * e  # a v_yyy + b v_xxy
    return G, seen


def test_subset_smoothing_correction_is_exact_on_a_cubic_field():
    """`subset_smoothing_correction`: a subset's reading of a cubic field (the gradient plus a u_xxx + b u_xyy)
    is corrected back to the exact gradient at every point with a fit; invalid points (NaN, ``valid``
    False) and points with too few neighbours are returned as given and flagged not done; bad input is
    refused."""
    pts = np.mgrid[0:200:7, 0:150:7].reshape(2, -1).T.astype(float)
    G, seen = _cubic(pts)
    out, done = subset_smoothing_correction(pts, seen, subset=21, radius=21.0)
    assert done.all()
    np.testing.assert_allclose(out, G, rtol=0, atol=1e-15)
    assert np.abs(seen - G).max() > 1e-4  # the bias it removed
    bad = seen.copy()
    bad[5] = np.nan
    keep = np.ones(len(pts), bool)
    keep[7] = False
    lone = np.vstack([pts, [[1000.0, 1000.0]]])  # nobody within the radius
    out, done = subset_smoothing_correction(lone, np.vstack([bad, seen[:1]]), subset=21, radius=21.0,
                                            valid=np.append(keep, True))
    assert not done[5] and not done[7] and not done[-1] and done.sum() == len(pts) - 2
    assert np.isnan(out[5]).all() and np.array_equal(out[7], seen[7]) and np.array_equal(out[-1], seen[0])
    np.testing.assert_allclose(out[done], G[done[:-1]], rtol=0, atol=1e-15)
    for kw in ({"subset": 20, "radius": 21.0}, {"subset": 21, "radius": 0.0}, {"subset": 21, "radius": 21.0,
                                                                               "min_points": 5}):
        with pytest.raises(ValueError):
            subset_smoothing_correction(pts, seen, **kw)
    with pytest.raises(ValueError, match="grad"):
        subset_smoothing_correction(pts, seen[:-1], subset=21, radius=21.0)


def test_subset_smoothing_correction_on_rendered_speckle():
    """Against fields rendered analytically (`synthetic.speckle`): on a sinusoid of period 64 px the 21 px
    quadratic subsets read du/dx 2.7e-3 RMS off (the kernel's smoothing), 1.6e-3 corrected; on an affine
    field, where there is nothing to correct, the noise grows by at most 15 % and no bias appears."""
    import dic
    from synthetic import speckle as sy

    shape = (300, 380)
    pts = sy.grid_points(shape, step=7, margin=30)
    settings = dic.Settings(subset=21, shape="quadratic")
    wave = sy.Sinusoid(amplitude=0.35, period=64.0, component=0, axis=0)
    ref, de, _ = sy.image_pair(shape, wave, noise=1.5, seed=6)
    r = dic.correlate(ref, de, pts, settings=settings)
    cor, done = subset_smoothing_correction(pts, r.grad, subset=21, radius=21.0, valid=r.converged)
    m = r.converged & done
    assert m.mean() > 0.99
    G = wave.gradient(pts)[m]
    before = np.sqrt(np.mean((r.grad[m][:, 0, 0] - G[:, 0, 0]) ** 2))
    after = np.sqrt(np.mean((cor[m][:, 0, 0] - G[:, 0, 0]) ** 2))
    assert after < 0.7 * before, (before, after)
    flat = sy.Affine(A=((0.02, 0.01), (0.0, 0.0)), t=(0.4, -0.3), center=(190.0, 150.0))
    ref, de, _ = sy.image_pair(shape, flat, noise=1.5, seed=2)
    r = dic.correlate(ref, de, pts, settings=settings)
    cor, done = subset_smoothing_correction(pts, r.grad, subset=21, radius=21.0, valid=r.converged)
    m = r.converged & done
    G = flat.gradient(pts)[m]
    rms = lambda g: float(np.sqrt(np.mean((g[m] - G) ** 2)))  # noqa: E731
    assert rms(cor) < 1.15 * rms(r.grad)
    assert np.abs((cor[m] - G).mean(axis=0)).max() < 2e-4
