"""Where DIC points go: regular grids over an image (inside a particle: :func:`tracking.roi.dic_points`); and the
least-squares circle of a point set (the segmentation's bridges, a rigid grain's outline)."""

from __future__ import annotations

import numpy as np

__all__ = ["circle_fit", "grid_points"]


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


def circle_fit(p: np.ndarray) -> tuple[np.ndarray, float] | None:
    """Least-squares (Kasa) circle through points ``(K, 2)``: centre and radius, None if degenerate (fewer than
    5 points, or no real radius). Centre the points first where their coordinates are large (the fit solves
    for ``r^2 - |c|^2``)."""
    if len(p) < 5:
        return None
    A = np.column_stack([2.0 * p, np.ones(len(p))])
    b = np.sum(p**2, axis=1)
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    r2 = sol[2] + sol[0] ** 2 + sol[1] ** 2
    return (sol[:2], float(np.sqrt(r2))) if r2 > 0 and np.all(np.isfinite(sol)) else None
