"""dic.register_window (tracking's fine registration through the engine's IC-GN kernel) and dic.rotation,
against exact truth from analytically rendered speckle."""

from __future__ import annotations

import numpy as np
import pytest

from dic.register import WindowReference, register_prepared, register_window
from dic.rotation import polar_angle, polar_rotation, rotation_matrix
from dic.status import Status
from synthetic import speckle as sy

N = 200
C = (99.0, 101.0)
R = 80.0


def _disk_pair(angle=1.5, t=(0.7, -0.4), shape=(N, N)):
    field = sy.rotation(angle, center=C, t=t)
    ref, de, _ = sy.image_pair(shape, field, noise=1.0, seed=11)
    yy, xx = np.mgrid[: shape[0], : shape[1]]
    mask = np.hypot(xx - C[0], yy - C[1]) < R
    return field, ref, de, mask


def _warp(angle, t):
    A = rotation_matrix(angle)
    return np.column_stack([A, np.asarray(C) + np.asarray(t) - A @ np.asarray(C)])


def test_rotation_helpers():
    a = np.array([[0.0, 30.0], [-90.0, 181.0]])
    R = rotation_matrix(a)
    assert R.shape == (2, 2, 2, 2)
    np.testing.assert_allclose(R[0, 1], [[np.sqrt(3) / 2, -0.5], [0.5, np.sqrt(3) / 2]], atol=1e-15)
    np.testing.assert_allclose(np.einsum("...ji,...jk->...ik", R, R), np.broadcast_to(np.eye(2), R.shape), atol=1e-15)
    np.testing.assert_allclose(polar_angle(R), [[0.0, 30.0], [-90.0, -179.0]], atol=1e-12)
    # the rotation of M = R U (U symmetric positive definite) is R, whatever the stretch
    U = np.array([[1.2, 0.1], [0.1, 0.8]])
    M = rotation_matrix(-12.5) @ U
    assert float(polar_angle(M)) == pytest.approx(-12.5, abs=1e-12)
    np.testing.assert_allclose(polar_rotation(M), rotation_matrix(-12.5), atol=1e-14)
    np.testing.assert_allclose(polar_rotation(M).T @ M, U, atol=1e-14)


def test_register_window_recovers_a_rigid_motion_from_a_rough_start():
    field, ref, de, mask = _disk_pair()
    W0 = _warp(1.5 + 0.15, (0.7 + 0.8, -0.4 - 0.6))  # 0.15 deg and 1 px off
    r = register_window(ref, de, mask, W0, C, tolerance=1e-5)
    assert r.converged and r.zncc > 0.99 and r.n_pixels == mask.sum()
    true = _warp(1.5, (0.7, -0.4))
    q = np.column_stack([np.asarray(C), [20.0, 170.0]]).T  # the centre and a point on the rim
    got = q @ r.warp[:, :2].T + r.warp[:, 2]
    want = q @ true[:, :2].T + true[:, 2]
    assert np.abs(got - want).max() < 0.01
    assert float(polar_angle(r.warp[:, :2])) == pytest.approx(1.5, abs=2e-3)


def test_register_window_subsamples_and_leaves_out_pixels_that_leave_the_window():
    field, ref, de, mask = _disk_pair(t=(0.3, 0.2))
    r = register_window(ref, de, mask, _warp(1.5, (0.3, 0.2)), C, max_pixels=3000)
    assert r.converged and 2000 < r.n_pixels <= 3000
    # the deformed window cut 20 px inside the disk's right edge: those pixels are left out, the rest registers
    cut = de[:, : int(C[0] + R) - 20]
    r2 = register_window(ref, cut, mask, _warp(1.5, (0.3, 0.2)), C)
    assert r2.converged and r2.n_pixels < 0.95 * mask.sum()
    np.testing.assert_allclose(r2.warp, _warp(1.5, (0.3, 0.2)), atol=2e-3)


def test_register_window_flags_what_it_cannot_measure():
    field, ref, de, mask = _disk_pair()
    flat = np.full_like(ref, 120)
    r = register_window(flat, de, mask, _warp(1.5, (0.7, -0.4)), C)
    assert r.status == Status.ILL_CONDITIONED and not r.converged and np.all(np.isnan(r.warp))
    r = register_window(ref, de, np.zeros_like(mask), _warp(0, (0, 0)), C)
    assert r.status == Status.TOO_FEW_VALID and r.n_pixels == 0
    with pytest.raises(ValueError, match="warp0"):
        register_window(ref, de, mask, np.eye(2), C)
    with pytest.raises(ValueError, match="mask"):
        register_window(ref, de, mask[:10], _warp(0, (0, 0)), C)
    with pytest.raises(ValueError, match="center"):
        register_window(ref, de, mask, _warp(0, (0, 0)), (-5.0, 3.0))


def test_a_prepared_reference_serves_many_frames_with_the_results_of_fresh_ones():
    """Tracking prepares each particle's reference once (WindowReference) and registers every frame against
    it: the result is the one-shot register_window's, frame after frame, cut windows included (the thinned
    pixels that leave the window are dropped per frame, the cached subset is not changed by it)."""
    field, ref, de, mask = _disk_pair(t=(0.3, 0.2))
    _, _, de2, _ = _disk_pair(angle=-0.8, t=(-0.6, 0.9))
    cut = de[:, : int(C[0] + R) - 20]
    starts = [(de, _warp(1.5, (0.3, 0.2))), (cut, _warp(1.5, (0.3, 0.2))), (de2, _warp(-0.8, (-0.6, 0.9))),
              (de, _warp(1.5, (0.3, 0.2)))]
    exact = WindowReference(ref, mask, C)
    compact = WindowReference(ref, mask, C, compact=True)
    for image, W0 in starts:
        fresh = register_window(ref, image, mask, W0, C, max_pixels=3000)
        again = register_prepared(exact, image, W0, max_pixels=3000)
        assert fresh.converged and again.converged
        np.testing.assert_array_equal(again.warp, fresh.warp)
        assert again.n_pixels == fresh.n_pixels and again.iterations == fresh.iterations
        small = register_prepared(compact, image, W0, max_pixels=3000)  # float32 nodes: rounding only
        np.testing.assert_allclose(small.warp, fresh.warp, atol=1e-6)
    assert register_prepared(exact, cut, starts[1][1], max_pixels=3000).n_pixels < 0.95 * 3000
    assert register_prepared(exact, de, starts[0][1], max_pixels=3000).n_pixels > 2000  # the cache is intact
    with pytest.raises(TypeError, match="WindowReference"):
        register_prepared(ref, de, starts[0][1])
