"""Rotations of the image plane, in one place (DESIGN.md conventions: ``x`` right, ``y`` down).

With ``y`` pointing down, a positive angle turns clockwise on screen. Every rotation matrix of the project
comes from :func:`rotation_matrix`, and every rotation read back from a 2 x 2 map from :func:`polar_angle`
(the rotation ``R`` of its polar decomposition ``M = R U``).
"""

from __future__ import annotations

import numpy as np

__all__ = ["rotation_matrix", "polar_angle", "polar_rotation"]


def rotation_matrix(angle_deg) -> np.ndarray:
    """``[[cos, -sin], [sin, cos]]`` of ``angle_deg`` (a scalar, or an array of shape ``S``).

    Returns
    -------
    ndarray of shape (2, 2), or S + (2, 2)
    """
    a = np.deg2rad(np.asarray(angle_deg, dtype=np.float64))
    c, s = np.cos(a), np.sin(a)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def polar_angle(M) -> np.ndarray:
    """Rotation angle(s), degrees, of the polar decomposition ``M = R U`` of 2 x 2 map(s) ``M`` (``(..., 2, 2)``):
    ``atan2(M10 - M01, M00 + M11)``, exact for any ``M`` with a positive determinant."""
    M = np.asarray(M, dtype=np.float64)
    return np.degrees(np.arctan2(M[..., 1, 0] - M[..., 0, 1], M[..., 0, 0] + M[..., 1, 1]))


def polar_rotation(M) -> np.ndarray:
    """The rotation ``R`` of the polar decomposition ``M = R U`` (``(..., 2, 2)``)."""
    return rotation_matrix(polar_angle(M))
