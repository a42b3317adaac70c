"""Finite-strain measures from displacement gradients (DESIGN.md conventions).

All functions take ``grad`` of shape ``(..., 2, 2)`` holding ``[[du/dx, du/dy], [dv/dx, dv/dy]]`` and keep
NaN where the input is NaN (a failed point stays failed).
"""

from __future__ import annotations

import numpy as np

from dic.kernels.strain import plane_fit_gradients

__all__ = [
    "deformation_gradient",
    "inverse_2x2",
    "right_cauchy_green",
    "green_lagrange",
    "von_mises",
    "least_squares_gradient",
]


def _check(grad: np.ndarray) -> np.ndarray:
    grad = np.asarray(grad, dtype=np.float64)
    if grad.ndim < 2 or grad.shape[-2:] != (2, 2):
        raise ValueError(f"grad must have shape (..., 2, 2), got {grad.shape}")
    return grad


def deformation_gradient(grad: np.ndarray) -> np.ndarray:
    """``F = I + grad``, shape ``(..., 2, 2)``."""
    return _check(grad) + np.eye(2)


def inverse_2x2(F: np.ndarray) -> np.ndarray:
    """Inverses of the 2 x 2 matrices ``F`` (N, 2, 2) in closed form (LAPACK's batched inverse takes 12 ms for
    the 43 000 points of a 2400-dpi grain at grid step 12; this 1 ms). Singular matrices give inf or NaN
    entries: the callers invert deformation gradients with det F > 0 far from 0."""
    a, b, c, d = F[:, 0, 0], F[:, 0, 1], F[:, 1, 0], F[:, 1, 1]
    det = a * d - b * c
    out = np.empty_like(F)
    out[:, 0, 0], out[:, 0, 1], out[:, 1, 0], out[:, 1, 1] = d / det, -b / det, -c / det, a / det
    return out


def right_cauchy_green(grad: np.ndarray) -> np.ndarray:
    """``C = F^T F``, shape ``(..., 2, 2)`` (element by element: numpy's stacked 2 x 2 matmul took 2.4 ms a
    2400-dpi grain of 8 000 points, 0.5 s of a 500 Mpx frame's metrics)."""
    F = deformation_gradient(grad)
    a, b, c, d = F[..., 0, 0], F[..., 0, 1], F[..., 1, 0], F[..., 1, 1]
    C = np.empty(F.shape)
    C[..., 0, 0] = a * a + c * c
    C[..., 0, 1] = a * b + c * d
    C[..., 1, 0] = b * a + d * c
    C[..., 1, 1] = b * b + d * d
    return C


def green_lagrange(grad: np.ndarray) -> np.ndarray:
    """``E = (C - I) / 2``, shape ``(..., 2, 2)``."""
    return 0.5 * (right_cauchy_green(grad) - np.eye(2))


def von_mises(C: np.ndarray) -> np.ndarray:
    """The letter's scalar measure of the right Cauchy-Green tensor, shape ``(...)``.

    ``vm(C) = sqrt(C11^2 + C22^2 - C11 C22 + 3 C12^2)``: the 2-D von Mises form applied to C. It is 1 for
    no deformation and, to first order, ``1 + tr(E)``, so it falls below 1 when a grain loses area
    (the letter's ``C`` near 0.99 in compression). This is the one place the formula lives.
    """
    C = _check(C)
    c11, c22, c12 = C[..., 0, 0], C[..., 1, 1], 0.5 * (C[..., 0, 1] + C[..., 1, 0])
    return np.sqrt(c11 * c11 + c22 * c22 - c11 * c22 + 3.0 * c12 * c12)


#: fewest valid points (the point included) in a strain window for a plane fit, by default
MIN_POINTS = 6


def least_squares_gradient(
    points: np.ndarray,
    displacement: np.ndarray,
    *,
    window: float,
    valid: np.ndarray | None = None,
    labels: np.ndarray | None = None,
    min_points: int = MIN_POINTS,
) -> np.ndarray:
    """Displacement gradient by a local plane fit over a strain window (pointwise least squares).

    Parameters
    ----------
    points : ndarray of shape (N, 2)
        Reference positions ``(x, y)``, px.
    displacement : ndarray of shape (N, 2)
        ``(u, v)`` at the points, px; NaN rows count as invalid.
    window : float
        Radius of the strain window, px. Larger windows lower the noise and smooth the field.
    valid : ndarray of shape (N,), bool, optional
        Points allowed in fits (e.g. ``result.converged``); combined with finiteness.
    labels : ndarray of shape (N,), int, optional
        Region of each point (e.g. particle id): a fit uses only neighbours of the same region, so that
        near a mask edge or a contact it never mixes two bodies.
    min_points : int
        Fewest valid neighbours (the point included) for a fit; elsewhere the gradient is NaN.

    Returns
    -------
    ndarray of shape (N, 2, 2)
        ``[[du/dx, du/dy], [dv/dx, dv/dy]]``; NaN where the point is invalid or its window too poor.
    """
    X = np.ascontiguousarray(points, dtype=np.float64)
    U = np.ascontiguousarray(displacement, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != 2 or U.shape != X.shape:
        raise ValueError(f"points and displacement must both be (N, 2), got {X.shape} and {U.shape}")
    if not window > 0:
        raise ValueError(f"window={window!r}: must be > 0")
    n = len(X)
    ok = np.isfinite(U).all(1) & np.isfinite(X).all(1)
    if valid is not None:
        ok &= np.asarray(valid, dtype=bool)
    lab = np.zeros(n, np.int64) if labels is None else np.asarray(labels, dtype=np.int64)
    if n == 0:
        return np.empty((0, 2, 2))
    Xf = np.where(ok[:, None], X, 0.0)
    x0, y0 = Xf[ok, 0].min(initial=0.0) - window, Xf[ok, 1].min(initial=0.0) - window
    ncx = int((Xf[:, 0].max() - x0) // window) + 2
    ncy = int((Xf[:, 1].max() - y0) // window) + 2
    cid = ((Xf[:, 1] - y0) // window).astype(np.int64) * ncx + ((Xf[:, 0] - x0) // window).astype(np.int64)
    cid = np.clip(cid, 0, ncx * ncy - 1)
    order = np.argsort(cid, kind="stable").astype(np.int64)
    count = np.bincount(cid, minlength=ncx * ncy).astype(np.int64)
    start = np.concatenate([[0], np.cumsum(count)[:-1]]).astype(np.int64)
    grad, _ = plane_fit_gradients(
        Xf, np.nan_to_num(U), ok, lab, start, count, order, x0, y0, ncx, ncy, float(window), int(min_points)
    )
    return grad
