"""Per-particle motion: ``x = c + t + M (X - c)`` about the reference centroid ``c``.

``M`` is a rotation for rigid particles and a general 2 x 2 map (rotation times stretch) for soft ones;
the reported rotation is the polar rotation of ``M`` (:func:`dic.rotation.polar_angle`), in degrees, positive
clockwise on screen (y down).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dic.rotation import polar_angle, polar_rotation, rotation_matrix

__all__ = ["ParticleMotion", "polar_angle", "rotation_matrix"]


@dataclass(frozen=True)
class ParticleMotion:
    """Rigid (or affine) motion of one particle from the reference frame to another frame.

    Attributes
    ----------
    center : ndarray of shape (2,)
        Reference centroid ``c`` ``(x, y)``.
    translation : ndarray of shape (2,)
        ``t``: displacement of the centroid.
    matrix : ndarray of shape (2, 2)
        ``M``.
    """

    center: np.ndarray
    translation: np.ndarray
    matrix: np.ndarray

    @classmethod
    def identity(cls, center: np.ndarray) -> ParticleMotion:
        return cls(np.asarray(center, dtype=np.float64), np.zeros(2), np.eye(2))

    @classmethod
    def rigid(cls, center: np.ndarray, translation: np.ndarray, angle_deg: float) -> ParticleMotion:
        return cls(
            np.asarray(center, dtype=np.float64),
            np.asarray(translation, dtype=np.float64),
            rotation_matrix(angle_deg),
        )

    @property
    def angle(self) -> float:
        """Polar rotation, degrees."""
        return float(polar_angle(self.matrix))

    @property
    def rotation(self) -> np.ndarray:
        """The rotation part ``R`` of ``M = R U``."""
        return polar_rotation(self.matrix)

    @property
    def centroid(self) -> np.ndarray:
        """Where the reference centroid is now: ``c + t``."""
        return self.center + self.translation

    @property
    def is_valid(self) -> bool:
        return bool(np.all(np.isfinite(self.translation)) and np.all(np.isfinite(self.matrix)))

    def rigid_part(self) -> ParticleMotion:
        """The same translation with ``M`` replaced by its rotation (drops the stretch of soft particles)."""
        return ParticleMotion(self.center, self.translation, self.rotation)

    def apply(self, X: np.ndarray) -> np.ndarray:
        """Frame points ``x`` of reference points ``X`` (``(N, 2)``)."""
        X = np.asarray(X, dtype=np.float64)
        return self.center + self.translation + (X - self.center) @ self.matrix.T

    def inverse(self, x: np.ndarray) -> np.ndarray:
        """Reference points of frame points ``x`` (``(N, 2)``)."""
        x = np.asarray(x, dtype=np.float64)
        return self.center + (x - self.center - self.translation) @ np.linalg.inv(self.matrix).T

    def displacement(self, X: np.ndarray) -> np.ndarray:
        """Lagrangian ``u(X) = x(X) - X`` at reference points ``X`` (``(N, 2)``), px."""
        X = np.asarray(X, dtype=np.float64)
        return self.apply(X) - X

    def gradient(self, n: int) -> np.ndarray:
        """Displacement gradient ``M - I`` repeated ``n`` times, shape ``(n, 2, 2)``."""
        return np.broadcast_to(self.matrix - np.eye(2), (int(n), 2, 2)).copy()

    def homogeneous(self) -> np.ndarray:
        """The 3 x 3 matrix of the map reference -> frame (frame coordinates)."""
        H = np.eye(3)
        H[:2, :2] = self.matrix
        H[:2, 2] = self.center + self.translation - self.matrix @ self.center
        return H

    @classmethod
    def from_homogeneous(cls, H: np.ndarray, center: np.ndarray) -> ParticleMotion:
        c = np.asarray(center, dtype=np.float64)
        M = np.asarray(H[:2, :2], dtype=np.float64)
        t = M @ c + np.asarray(H[:2, 2], dtype=np.float64) - c
        return cls(c, t, M.copy())
