"""Plane polygons: area, perimeter, asphericity, signed distance, and the compression box.

A polygon is an ``ndarray of shape (M, 2)`` of ``(x, y)`` vertices (DESIGN.md coordinates), closed implicitly:
the last vertex joins the first (a repeated closing vertex is accepted and dropped). Either orientation is
accepted. Lengths are in the unit of the vertices (px inside the package), areas in that unit squared.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import ClassVar

import numpy as np
from scipy.spatial import cKDTree

__all__ = [
    "as_polygon",
    "polygon_area",
    "polygon_perimeter",
    "polygon_centroid",
    "asphericity",
    "shape_descriptors",
    "equivalent_diameter",
    "signed_distance",
    "closest_points",
    "Box",
    "packing_fraction",
]


def as_polygon(polygon: np.ndarray) -> np.ndarray:
    """Validate a polygon and return it as float64 without a repeated closing vertex.

    Parameters
    ----------
    polygon : ndarray of shape (M, 2)
        Vertices ``(x, y)``; ``M >= 3`` after dropping a repeated closing vertex.

    Returns
    -------
    ndarray of shape (M, 2), float64

    Raises
    ------
    ValueError
        Wrong shape, fewer than 3 vertices, or non-finite vertices.
    """
    p = np.asarray(polygon, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"a polygon must have shape (M, 2), got {p.shape}")
    if len(p) > 1 and np.array_equal(p[0], p[-1]):
        p = p[:-1]
    if len(p) < 3:
        raise ValueError(f"a polygon needs at least 3 distinct vertices, got {len(p)}")
    if not np.all(np.isfinite(p)):
        raise ValueError("polygon vertices must be finite (drop or extrapolate NaN boundary points first)")
    return p


def _signed_area(p: np.ndarray) -> float:
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def polygon_area(polygon: np.ndarray) -> float:
    """Area ``s`` of a simple polygon (shoelace formula), in unit² of the vertices.

    Parameters
    ----------
    polygon : ndarray of shape (M, 2)

    Returns
    -------
    float
        Absolute area, independent of the orientation.
    """
    return abs(_signed_area(as_polygon(polygon)))


def polygon_perimeter(polygon: np.ndarray) -> float:
    """Perimeter ``p`` of a closed polygon (sum of its M edge lengths), in the unit of the vertices."""
    p = as_polygon(polygon)
    return float(np.sum(np.hypot(*(np.roll(p, -1, axis=0) - p).T)))


def polygon_centroid(polygon: np.ndarray) -> np.ndarray:
    """Area centroid ``(x, y)`` of a simple polygon, ndarray of shape (2,)."""
    p = as_polygon(polygon)
    q = np.roll(p, -1, axis=0)
    cross = p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1]
    a = 0.5 * cross.sum()
    if a == 0.0:
        return p.mean(axis=0)
    return np.array([((p[:, 0] + q[:, 0]) * cross).sum(), ((p[:, 1] + q[:, 1]) * cross).sum()]) / (6.0 * a)


def asphericity(polygon: np.ndarray) -> float:
    """Asphericity ``a = p² / (4 π s)`` of a polygon (1 for a circle, > 1 otherwise; dimensionless).

    Parameters
    ----------
    polygon : ndarray of shape (M, 2)

    Returns
    -------
    float

    Notes
    -----
    ``p`` and ``s`` are those of the polygon itself. For a contour sampled with M points the chord error is
    second order: for a circle ``a = (M/π) tan(π/M)``, i.e. ``1 + π²/(3 M²)`` (8e-5 for M = 200).
    """
    return polygon_perimeter(polygon) ** 2 / (4.0 * np.pi * polygon_area(polygon))


def shape_descriptors(polygons: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Area, perimeter and asphericity of several polygons.

    Parameters
    ----------
    polygons : sequence of ndarray of shape (M_i, 2)

    Returns
    -------
    area, perimeter, asphericity : ndarray of shape (N,)
        In unit², unit and dimensionless.
    """
    area = np.array([polygon_area(p) for p in polygons], dtype=np.float64)
    perimeter = np.array([polygon_perimeter(p) for p in polygons], dtype=np.float64)
    return area, perimeter, perimeter**2 / (4.0 * np.pi * area)


def equivalent_diameter(area: np.ndarray | float) -> np.ndarray:
    """Diameter of the disk of the same area, ``2 sqrt(s / π)``, in the unit of ``sqrt(area)``."""
    return 2.0 * np.sqrt(np.asarray(area, dtype=np.float64) / np.pi)


def _closest(pts: np.ndarray, poly: np.ndarray, tree: cKDTree | None, k: int):
    """Closest boundary point of ``poly`` to each of ``pts`` (see :func:`signed_distance`): the points, the
    distances, the edge ``e`` (from vertex ``e`` to ``e + 1``) and the position ``t`` in [0, 1] along it."""
    m = len(poly)
    if tree is None:
        tree = cKDTree(poly)
    k = min(k, m)
    _, idx = tree.query(pts, k=k)
    idx = np.asarray(idx).reshape(len(pts), k)
    # candidate edges: (v-1, v) and (v, v+1) for each near vertex v, edge e joins e -> e+1
    edges = np.concatenate([idx, (idx - 1) % m], axis=1)  # (P, 2k)
    a = poly[edges]  # (P, 2k, 2)
    b = poly[(edges + 1) % m]
    ab = b - a
    ap = pts[:, None, :] - a
    len2 = np.einsum("pkd,pkd->pk", ab, ab)
    t = np.clip(np.einsum("pkd,pkd->pk", ap, ab) / np.where(len2 > 0, len2, 1.0), 0.0, 1.0)
    closest = a + t[..., None] * ab
    diff = pts[:, None, :] - closest
    dist = np.hypot(diff[..., 0], diff[..., 1])
    best = np.argmin(dist, axis=1)
    rows = np.arange(len(pts))
    return closest[rows, best], dist[rows, best], edges[rows, best], t[rows, best]


def closest_points(points: np.ndarray, polygon: np.ndarray, *, tree: cKDTree | None = None, k: int = 3) -> np.ndarray:
    """The closest point ``(P, 2)`` of a densely sampled polygon's boundary to each of ``points`` (as
    :func:`signed_distance` finds it)."""
    poly = as_polygon(polygon)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if len(pts) == 0:
        return np.empty((0, 2))
    return _closest(pts, poly, tree, k)[0]


def signed_distance(
    points: np.ndarray, polygon: np.ndarray, *, tree: cKDTree | None = None, k: int = 3
) -> np.ndarray:
    """Signed distance from points to the boundary of a polygon: negative inside, positive outside.

    Parameters
    ----------
    points : ndarray of shape (P, 2)
    polygon : ndarray of shape (M, 2)
        A simple polygon whose edges are short compared with its features (a sampled contour).
    tree : cKDTree, optional
        A KD-tree of ``polygon``'s vertices, to reuse between calls.
    k : int, default 3
        Number of nearest vertices whose incident edges are searched for the closest boundary point.

    Returns
    -------
    ndarray of shape (P,)
        In the unit of the vertices.

    Notes
    -----
    The closest point is searched on the edges incident to the ``k`` nearest vertices, which is exact when the
    edges are short compared with the distance to any other part of the boundary (dense contours). The sign
    is that of the outward normal of the closest edge, or of the bisector of the two edge normals when the
    closest point is a vertex (exact for polygons).
    """
    poly = as_polygon(polygon)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    m = len(poly)
    if len(pts) == 0:
        return np.empty(0)
    closest, d, e, tb = _closest(pts, poly, tree, k)
    diff = pts - closest

    # outward unit normals of the closest edges (and of their neighbours at a vertex): for a counter-clockwise
    # polygon (positive shoelace area) the outside is on the right of each edge, normal (dy, -dx)
    orient = 1.0 if _signed_area(poly) > 0 else -1.0

    def normal(edges: np.ndarray) -> np.ndarray:  # of the edges asked for only (a few of a dense contour's)
        vec = poly[(edges + 1) % m] - poly[edges]
        nrm = orient * np.stack([vec[:, 1], -vec[:, 0]], axis=1)
        return nrm / np.maximum(np.hypot(nrm[:, 0], nrm[:, 1]), 1e-300)[:, None]

    n = normal(e)
    at_start, at_end = tb <= 0.0, tb >= 1.0
    if at_start.any():
        n[at_start] += normal((e[at_start] - 1) % m)
    if at_end.any():
        n[at_end] += normal((e[at_end] + 1) % m)
    side = np.einsum("pd,pd->p", diff, n)
    return np.where(side < 0.0, -d, d)


@dataclass(frozen=True)
class Box:
    """The rectangular compression cell: four straight walls, one of which is the piston.

    Attributes
    ----------
    x_min, x_max, y_min, y_max : float
        Wall positions, in the unit of the particle boundaries (px unless stated). ``y`` grows downwards,
        so ``y_min`` is the top wall of an image.
    """

    x_min: float
    x_max: float
    y_min: float
    y_max: float

    wall_names: ClassVar[tuple[str, ...]] = ("x_min", "x_max", "y_min", "y_max")
    #: each wall's inward unit normal (the direction it pushes a particle; ``y`` down)
    wall_normals: ClassVar[dict[str, tuple[float, float]]] = {
        "x_min": (1.0, 0.0), "x_max": (-1.0, 0.0), "y_min": (0.0, 1.0), "y_max": (0.0, -1.0)}

    def __post_init__(self) -> None:
        if not (self.x_max > self.x_min and self.y_max > self.y_min):
            raise ValueError(f"empty box: {self}")

    @property
    def width(self) -> float:
        """Extent along x."""
        return self.x_max - self.x_min

    @property
    def height(self) -> float:
        """Extent along y."""
        return self.y_max - self.y_min

    @property
    def area(self) -> float:
        """Box area, unit²."""
        return self.width * self.height

    def length(self, axis: str) -> float:
        """Extent along ``axis`` (``"x"`` or ``"y"``)."""
        if axis not in ("x", "y"):
            raise ValueError(f"axis must be 'x' or 'y', got {axis!r}")
        return self.width if axis == "x" else self.height

    def with_piston(self, position: float, *, wall: str = "x_max") -> Box:
        """This box with its piston ``wall`` (one of `wall_names`) moved to ``position``."""
        if wall not in self.wall_names:
            raise ValueError(f"wall must be one of {self.wall_names}, got {wall!r}")
        return replace(self, **{wall: float(position)})

    def inward_distance(self, points: np.ndarray, wall: str) -> np.ndarray:
        """Distance of ``points`` (P, 2) from ``wall``, positive inside the box, negative beyond the wall."""
        if wall not in self.wall_normals:
            raise ValueError(f"wall must be one of {self.wall_names}, got {wall!r}")
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        axis = 0 if wall[0] == "x" else 1
        return (pts[:, axis] - getattr(self, wall)) * self.wall_normals[wall][axis]


def packing_fraction(areas: np.ndarray | Sequence[float], box: Box | float) -> float:
    """Packing fraction ``φ = Σ s_i / A_box`` (dimensionless).

    Parameters
    ----------
    areas : ndarray of shape (N,)
        Particle areas ``s_i`` (deformed boundaries), unit².
    box : Box or float
        The compression box (with the piston at its current position, see `Box.with_piston`) or its area,
        in the same unit².

    Returns
    -------
    float
        NaN when any area is NaN: a particle whose boundary failed cannot be left out without biasing φ.
    """
    s = np.asarray(areas, dtype=np.float64).ravel()
    box_area = box.area if isinstance(box, Box) else float(box)
    if not box_area > 0:
        raise ValueError(f"box area must be positive, got {box_area}")
    if np.any(np.isnan(s)):
        return float("nan")
    return float(s.sum() / box_area)
