"""Proximity of densely sampled polygons (numba): the inner loops of :mod:`metrics.contacts`.

A 2400-dpi grain's boundary has ~10 000 vertices and a frame ~250 pairs of grains whose bounding boxes
meet; the contact search tests every vertex of both grains of each pair against the other's bounding box
and disc, and sums the touching length along both boundaries. As whole-array numpy expressions that was
~1.4 s a 500 Mpx frame (the temporaries of a dozen passes over the vertices per pair); these loops make one
pass each and give the same answers (the masks bit for bit; the lengths to the rounding of a sum taken in
another order).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def near_vertices(p, x0, y0, x1, y1, cx, cy, r2):
    """Mask (uint8, (M,)) of the vertices ``p`` (M, 2) inside the box ``[x0, x1] x [y0, y1]`` and within
    ``sqrt(r2)`` of ``(cx, cy)`` (``r2`` inf: the box alone)."""
    m = p.shape[0]
    out = np.zeros(m, np.uint8)
    for i in range(m):
        x = p[i, 0]
        y = p[i, 1]
        if x >= x0 and y >= y0 and x <= x1 and y <= y1:
            dx = x - cx
            dy = y - cy
            if dx * dx + dy * dy <= r2:
                out[i] = 1
    return out


@njit(cache=True)
def touching_length(p, distance, tolerance):
    """Length of the closed polygon ``p`` (M, 2) where ``distance`` (M,), linear along each edge, is at most
    ``tolerance``: whole edges on the touching side, and the touching part of an edge that crosses it (its
    end located by linear interpolation). NaN if a distance at a crossing is NaN."""
    m = p.shape[0]
    whole = 0.0
    part = 0.0
    for e in range(m):
        n = e + 1 if e + 1 < m else 0
        f0 = distance[e] - tolerance
        f1 = distance[n] - tolerance
        seg = math.hypot(p[n, 0] - p[e, 0], p[n, 1] - p[e, 1])
        in0 = f0 <= 0.0
        in1 = f1 <= 0.0
        if in0 and in1:
            whole += seg
        elif in0 != in1:
            frac = f0 / (f0 - f1) if in0 else f1 / (f1 - f0)
            if frac < 0.0:
                frac = 0.0
            elif frac > 1.0:
                frac = 1.0
            part += seg * frac
    return whole + part


@njit(cache=True)
def extent(p):
    """``(x_min, y_min, x_max, y_max, cx, cy, r, longest)`` of the polygon ``p`` (M, 2): its bounding box,
    a disc holding it (the vertices' mean and their largest distance to it) and its longest edge."""
    m = p.shape[0]
    x0 = y0 = np.inf
    x1 = y1 = -np.inf
    sx = sy = 0.0
    longest = 0.0
    for i in range(m):
        x = p[i, 0]
        y = p[i, 1]
        x0 = min(x0, x)
        y0 = min(y0, y)
        x1 = max(x1, x)
        y1 = max(y1, y)
        sx += x
        sy += y
        n = i + 1 if i + 1 < m else 0
        longest = max(longest, math.hypot(p[n, 0] - x, p[n, 1] - y))
    cx = sx / m
    cy = sy / m
    r2 = 0.0
    for i in range(m):
        dx = p[i, 0] - cx
        dy = p[i, 1] - cy
        r2 = max(r2, dx * dx + dy * dy)
    return np.array([x0, y0, x1, y1, cx, cy, math.sqrt(r2), longest])
