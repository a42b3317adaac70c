"""Finite-strain measures from displacement gradients (DESIGN.md conventions).

All functions take ``grad`` of shape ``(..., 2, 2)`` holding ``[[du/dx, du/dy], [dv/dx, dv/dy]]`` and keep
NaN where the input is NaN (a failed point stays failed).
"""

from __future__ import annotations

import numpy as np

__all__ = ["deformation_gradient", "right_cauchy_green", "green_lagrange", "von_mises"]


def _check(grad: np.ndarray) -> np.ndarray:
    grad = np.asarray(grad, dtype=np.float64)
    if grad.ndim < 2 or grad.shape[-2:] != (2, 2):
        raise ValueError(f"grad must have shape (..., 2, 2), got {grad.shape}")
    return grad


def deformation_gradient(grad: np.ndarray) -> np.ndarray:
    """``F = I + grad``, shape ``(..., 2, 2)``."""
    return _check(grad) + np.eye(2)


def right_cauchy_green(grad: np.ndarray) -> np.ndarray:
    """``C = F^T F``, shape ``(..., 2, 2)``."""
    F = deformation_gradient(grad)
    return np.swapaxes(F, -1, -2) @ F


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
