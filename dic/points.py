"""Where DIC points go: regular grids over an image (inside a particle: :func:`tracking.roi.dic_points`); the
least-squares circle of a point set (the segmentation's bridges, a rigid grain's outline); the outward normals of
a closed outline (where an edge is looked for, and where it moves the outline: :mod:`tracking.edges`)."""

from __future__ import annotations

import numpy as np

__all__ = ["circle_fit", "grid_points", "outward_normals"]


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


def outward_normals(outline: np.ndarray) -> np.ndarray:
    """Unit outward normals ``(M, 2)`` of a closed polygon ``(M, 2)`` at its vertices: the perpendicular of the
    chord between the two neighbours of each vertex, turned outwards by the polygon's orientation (its signed
    area), so that concave stretches (a flattened contact) get them right too. Zero where the two neighbours
    coincide."""
    p = np.asarray(outline, dtype=np.float64)
    t = np.roll(p, -1, axis=0) - np.roll(p, 1, axis=0)
    x, y = p[:, 0], p[:, 1]
    signed = 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    n = np.column_stack([t[:, 1], -t[:, 0]]) * (1.0 if signed >= 0 else -1.0)
    norm = np.hypot(n[:, 0], n[:, 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(norm[:, None] > 0, n / norm[:, None], 0.0)
