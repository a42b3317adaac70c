"""Triangle meshes of disks: graded rings of nodes, triangulated by Delaunay.

A grain of radius ``R`` is meshed with concentric rings of nodes: the outer ring (the boundary) has spacing
``boundary_spacing``, and the spacing grows inwards at ``grading`` per unit depth up to ``mesh_size``; ring
radii are spaced by ``sqrt(3)/2`` of the local spacing and every ring is turned by half a spacing from the
one outside it, so the Delaunay triangles are close to equilateral. The outer ring is convex and every other
node lies strictly inside it, so the Delaunay triangulation of the nodes covers exactly the polygon of the
outer ring: the grain's domain *is* that polygon (inscribed in the circle, sagitta ``h^2 / (8 R)``, 2 um for
h = 0.4 mm, R = 10 mm), and every geometric truth (area, boundary, rendering) uses the polygon.

Triangles are oriented counter-clockwise in the ``(x, y)`` plane (positive shoelace area) and so is the
boundary, the outer ring in increasing angle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import Delaunay

__all__ = ["DiskMesh", "disk_mesh"]


@dataclass(frozen=True, eq=False)
class DiskMesh:
    """A triangulated disk in its own reference frame (centre at the origin), lengths in mm.

    Attributes
    ----------
    nodes : ndarray of shape (n, 2)
        Reference node positions; the first ``n_boundary`` are the boundary, in order.
    elements : ndarray of shape (m, 3), int
        Counter-clockwise triangles.
    n_boundary : int
        Boundary nodes (``nodes[:n_boundary]``), counter-clockwise.
    radius : float
        Radius of the circle the boundary is inscribed in.
    """

    nodes: np.ndarray
    elements: np.ndarray
    n_boundary: int
    radius: float

    @property
    def boundary(self) -> np.ndarray:
        """Indices of the boundary nodes in order, ndarray of shape (n_boundary,)."""
        return np.arange(self.n_boundary)

    @property
    def areas(self) -> np.ndarray:
        """Reference area of every element, mm^2, ndarray of shape (m,)."""
        p = self.nodes[self.elements]
        e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
        return 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])

    @property
    def area(self) -> float:
        """Area of the boundary polygon, mm^2."""
        return float(self.areas.sum())

    def shape_gradients(self) -> np.ndarray:
        """Gradients of the three P1 shape functions of every element, ndarray of shape (m, 3, 2)."""
        p = self.nodes[self.elements]
        e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
        det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
        g = np.empty((len(p), 3, 2))
        g[:, 1, 0], g[:, 1, 1] = e2[:, 1] / det, -e2[:, 0] / det
        g[:, 2, 0], g[:, 2, 1] = -e1[:, 1] / det, e1[:, 0] / det
        g[:, 0] = -g[:, 1] - g[:, 2]
        return g


def _ring_count(radius: float, spacing: float) -> int:
    return max(6, int(np.ceil(2.0 * np.pi * radius / spacing)))


def disk_mesh(radius: float, *, boundary_spacing: float, mesh_size: float, grading: float = 0.3) -> DiskMesh:
    """Mesh a disk of ``radius`` (module docstring).

    Parameters
    ----------
    radius : float
        mm.
    boundary_spacing : float
        Target edge length along the boundary, mm (the boundary gets ``ceil(2 pi R / h)`` nodes).
    mesh_size : float
        Largest edge length inside, mm (``>= boundary_spacing``).
    grading : float
        Growth of the edge length per unit depth from the boundary.

    Returns
    -------
    DiskMesh
    """
    R = float(radius)
    if not (R > 0 and boundary_spacing > 0 and mesh_size >= boundary_spacing and grading > 0):
        raise ValueError(
            f"disk_mesh: need radius > 0, boundary_spacing > 0, mesh_size >= boundary_spacing, grading > 0; "
            f"got {radius}, {boundary_spacing}, {mesh_size}, {grading}"
        )
    rings = []
    r, offset = R, 0.0
    n = _ring_count(R, boundary_spacing)
    while True:
        t = offset + 2.0 * np.pi * np.arange(n) / n
        rings.append(np.column_stack([r * np.cos(t), r * np.sin(t)]))
        h = min(mesh_size, boundary_spacing + grading * (R - r))
        r_next = r - 0.5 * np.sqrt(3.0) * h
        h_next = min(mesh_size, boundary_spacing + grading * (R - r_next))
        if r_next < 0.6 * h_next:
            break
        offset += np.pi / n
        n = _ring_count(r_next, h_next)
        if n <= 6 and r_next < h_next:
            break
        r = r_next
    rings.append(np.zeros((1, 2)))
    nodes = np.vstack(rings)
    tri = Delaunay(nodes).simplices.astype(np.int64)
    p = nodes[tri]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    neg = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0] < 0
    tri[neg] = tri[neg][:, [0, 2, 1]]
    return DiskMesh(nodes=nodes, elements=tri, n_boundary=len(rings[0]), radius=R)
