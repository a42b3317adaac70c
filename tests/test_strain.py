"""Strain measures and least-squares gradients against closed forms."""

from __future__ import annotations

import numpy as np
import pytest

from dic.strain import (
    deformation_gradient,
    green_lagrange,
    least_squares_gradient,
    right_cauchy_green,
    von_mises,
)


def test_strain_measures_of_a_known_gradient():
    g = np.array([[[0.1, 0.02], [-0.03, -0.05]]])
    F = np.eye(2) + g[0]
    np.testing.assert_allclose(deformation_gradient(g)[0], F)
    C = F.T @ F
    np.testing.assert_allclose(right_cauchy_green(g)[0], C)
    np.testing.assert_allclose(green_lagrange(g)[0], 0.5 * (C - np.eye(2)))
    assert von_mises(C[None])[0] == pytest.approx(
        np.sqrt(C[0, 0] ** 2 + C[1, 1] ** 2 - C[0, 0] * C[1, 1] + 3 * C[0, 1] ** 2)
    )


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
