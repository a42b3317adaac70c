"""Where DIC points go: regular grids over an image (inside a particle: :func:`tracking.roi.dic_points`)."""

from __future__ import annotations

import numpy as np

__all__ = ["grid_points"]


def grid_points(shape: tuple[int, int], *, step: int, margin: int) -> np.ndarray:
    """Integer ``(x, y)`` points on a regular grid at least ``margin`` px from the image border.

    Returns
    -------
    ndarray of shape (N, 2), float64
    """
    rows, cols = shape
    xs = np.arange(margin, cols - margin, step)
    ys = np.arange(margin, rows - margin, step)
    X, Y = np.meshgrid(xs, ys)
    return np.column_stack([X.ravel(), Y.ravel()]).astype(np.float64)
