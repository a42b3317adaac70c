"""Frictionless penalty contact: soft boundary nodes against other grains' boundaries, circles and walls.

Every body is made of *points* with two degrees of freedom each (the soft grains' nodes, then the rigid
grains' centres), so a contact term involves at most three points and reads

    E = c/2 <-g>^2,   force on the points  -c <-g> dg/dx,   Gauss-Newton stiffness  c (dg/dx)(dg/dx)^T,

with ``g`` the signed gap (negative when penetrating) and ``c`` its stiffness (smoothed over a gap of a few
tens of nanometres around contact, `penalty`). The Gauss-Newton stiffness
drops ``c g d2g/dx2``: ``|g|`` is a fraction of a micrometre at a converged state, so that term is a small
geometric stiffness; the forces (the gradient) are exact, so the equilibrium is too.

Contact pairs
    soft-soft
        Node-to-curve, one pass: the boundary nodes of the grain of higher index against the Catmull-Rom
        curve through the other grain's boundary nodes (`polygon_pass`; C1, so a node sliding along it meets
        no facet kinks: a polygonal master gives a washboard of tangential forces that Newton cannot settle).
        Each node is weighted by its tributary boundary length ``w`` (half its two reference edges):
        ``c = k w``, ``k`` the penalty in N/mm^3 (MPa/mm), so the contact pressure is ``k |g|``. (Two passes
        over-constrain the contact: two curves through two node sets cannot both hold the other's nodes, and
        the iterations chatter; the second pass is computed for the truth's contact lengths only.) The master
        grain's nodes may stand inside the slave's polygon by at most the sagitta of its edges, ``h^2 / (8 R)``
        (about 3 um for h = 0.5 mm, R = 10 mm), and only where the slave is convex there.
    soft-rigid
        The soft grain's nodes against the rigid grain's exact circle, ``g = |s - c| - R`` (one pass: the
        circle is exact, so no pass from the rigid side is needed, and a circle applies no torque).
    rigid-rigid, rigid-wall
        Circle against circle or line: a point contact with ``c = k_point`` (N/mm^2). A frictionless force
        on a circle passes through its centre, so rigid grains never turn: they have two degrees of freedom.
    soft-wall
        Nodes against the line, ``c = k w``.

Friction is left out (the letter's grains lie on oiled glass and slide; a frictionless packing is an energy
minimisation, exactly quasi-static; Coulomb friction would make every step path dependent).
Lengths in mm, stiffness per unit thickness.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = [
    "polygon_pass",
    "circle_pass",
    "assemble_contacts",
    "model_contacts",
    "predicted_gaps",
    "penalty",
    "term_forces",
]



@njit(cache=True, inline="always")
def _cr_weights(t):
    """Catmull-Rom basis (points i-1, i, i+1, i+2) and its derivative at t in [0, 1]."""
    t2, t3 = t * t, t * t * t
    w0 = 0.5 * (-t + 2.0 * t2 - t3)
    w1 = 0.5 * (2.0 - 5.0 * t2 + 3.0 * t3)
    w2 = 0.5 * (t + 4.0 * t2 - 3.0 * t3)
    w3 = 0.5 * (-t2 + t3)
    d0 = 0.5 * (-1.0 + 4.0 * t - 3.0 * t2)
    d1 = 0.5 * (-10.0 * t + 9.0 * t2)
    d2 = 0.5 * (1.0 + 8.0 * t - 9.0 * t2)
    d3 = 0.5 * (-2.0 * t + 3.0 * t2)
    return w0, w1, w2, w3, d0, d1, d2, d3


@njit(cache=True)
def _project(pos, bnode, m0, nm, e, sx, sy):
    """Closest point of (sx, sy) on the Catmull-Rom curve through a closed polygon's nodes, starting on edge e.

    Returns (edge, t, cx, cy, tx, ty): the edge whose piece holds the closest point, the parameter there, the
    point and the (unnormalised) tangent.
    """
    t = 0.5
    for _ in range(3 * nm):
        for _it in range(30):
            p0 = bnode[m0 + (e - 1) % nm]
            p1 = bnode[m0 + e]
            p2 = bnode[m0 + (e + 1) % nm]
            p3 = bnode[m0 + (e + 2) % nm]
            w0, w1, w2, w3, d0, d1, d2, d3 = _cr_weights(t)
            cx = w0 * pos[p0, 0] + w1 * pos[p1, 0] + w2 * pos[p2, 0] + w3 * pos[p3, 0]
            cy = w0 * pos[p0, 1] + w1 * pos[p1, 1] + w2 * pos[p2, 1] + w3 * pos[p3, 1]
            tx = d0 * pos[p0, 0] + d1 * pos[p1, 0] + d2 * pos[p2, 0] + d3 * pos[p3, 0]
            ty = d0 * pos[p0, 1] + d1 * pos[p1, 1] + d2 * pos[p2, 1] + d3 * pos[p3, 1]
            # f(t) = (c - s) . c'; Gauss-Newton derivative |c'|^2
            f = (cx - sx) * tx + (cy - sy) * ty
            dt = -f / (tx * tx + ty * ty)
            t_new = t + dt
            if t_new < 0.0 or t_new > 1.0:
                t = min(1.0, max(0.0, t_new))
                break
            t = t_new
            if abs(dt) < 1e-13:
                return e, t, cx, cy, tx, ty
        if t <= 0.0:
            e = (e - 1) % nm
            t = 1.0
        elif t >= 1.0:
            e = (e + 1) % nm
            t = 0.0
        else:
            break
    return e, t, cx, cy, tx, ty


@njit(cache=True)
def _piece_gap_grad(z, t):
    """Gap of z[0] to the Catmull-Rom piece with control points z[1:5] (closest point by Newton from t,
    clamped to the piece) and its gradient with respect to the five points, ndarray of shape (5, 2)."""
    sx, sy = z[0, 0], z[0, 1]
    for _ in range(40):
        w0, w1, w2, w3, d0, d1, d2, d3 = _cr_weights(t)
        cx = w0 * z[1, 0] + w1 * z[2, 0] + w2 * z[3, 0] + w3 * z[4, 0]
        cy = w0 * z[1, 1] + w1 * z[2, 1] + w2 * z[3, 1] + w3 * z[4, 1]
        tx = d0 * z[1, 0] + d1 * z[2, 0] + d2 * z[3, 0] + d3 * z[4, 0]
        ty = d0 * z[1, 1] + d1 * z[2, 1] + d2 * z[3, 1] + d3 * z[4, 1]
        dt = -((cx - sx) * tx + (cy - sy) * ty) / (tx * tx + ty * ty)
        t_new = min(1.0, max(0.0, t + dt))
        if abs(t_new - t) < 1e-15:
            t = t_new
            break
        t = t_new
    w0, w1, w2, w3, d0, d1, d2, d3 = _cr_weights(t)
    cx = w0 * z[1, 0] + w1 * z[2, 0] + w2 * z[3, 0] + w3 * z[4, 0]
    cy = w0 * z[1, 1] + w1 * z[2, 1] + w2 * z[3, 1] + w3 * z[4, 1]
    tx = d0 * z[1, 0] + d1 * z[2, 0] + d2 * z[3, 0] + d3 * z[4, 0]
    ty = d0 * z[1, 1] + d1 * z[2, 1] + d2 * z[3, 1] + d3 * z[4, 1]
    L = math.sqrt(tx * tx + ty * ty)
    nx, ny = ty / L, -tx / L
    out = np.empty((5, 2))
    out[0, 0], out[0, 1] = nx, ny
    w = (w0, w1, w2, w3)
    for q in range(4):
        out[1 + q, 0] = -w[q] * nx
        out[1 + q, 1] = -w[q] * ny
    return (sx - cx) * nx + (sy - cy) * ny, out, t


@njit(cache=True)
def spline_hessians(pos, pts, tpar, slots, h):
    """Second derivatives of the gap of the node-to-curve terms ``slots`` with respect to their five points,
    ndarray of shape (len(slots), 10, 10), by central differences of the exact gradient (step ``h`` mm)."""
    out = np.zeros((slots.shape[0], 10, 10))
    z = np.empty((5, 2))
    for k in range(slots.shape[0]):
        s = slots[k]
        for q in range(5):
            z[q, 0] = pos[pts[s, q], 0]
            z[q, 1] = pos[pts[s, q], 1]
        for j in range(10):
            q, i = j // 2, j % 2
            v = z[q, i]
            z[q, i] = v + h
            _, gp, _ = _piece_gap_grad(z, tpar[s])
            z[q, i] = v - h
            _, gm, _ = _piece_gap_grad(z, tpar[s])
            z[q, i] = v
            for r in range(10):
                out[k, r, j] = (gp[r // 2, r % 2] - gm[r // 2, r % 2]) / (2.0 * h)
        for r in range(10):
            for j in range(r):
                m = 0.5 * (out[k, r, j] + out[k, j, r])
                out[k, r, j] = m
                out[k, j, r] = m
    return out


@njit(cache=True)
def polygon_pass(pos, bnode, bstart, bcount, pairs, centre, reach, margin, slot0, gap, pts, grad, tpar):
    """Gaps of the boundary nodes of grain ``pairs[p, 0]`` to the smooth boundary of grain ``pairs[p, 1]``.

    The master boundary is the Catmull-Rom curve through its nodes (C1, local: each piece depends on four
    nodes), so a node sliding along it sees a smooth surface and the frictionless contact has no
    washboard of facets. ``g = (s - c) . n`` at the closest point ``c`` of the curve (``n`` the outward unit
    normal), and by the envelope theorem ``dg/ds = n``, ``dg/dP_k = -B_k(t) n`` for the four control nodes.

    Parameters
    ----------
    pos : ndarray of shape (n_points, 2)
        Current point positions (mm).
    bnode, bstart, bcount : ndarray of int
        Boundary nodes of every soft grain, counter-clockwise: ``bnode[bstart[g] : bstart[g] + bcount[g]]``.
    pairs : ndarray of shape (P, 2), int
        (slave grain, master grain) indices into ``bstart``.
    centre, reach : ndarray of shape (G, 2), (G,)
        Centre and radius of a circle holding each grain's boundary.
    margin : float
        Gaps are computed for slave nodes within ``reach + margin`` of the master's centre (others: inf).
    slot0 : ndarray of shape (P,), int
        First output slot of each pair (pair p fills ``bcount[pairs[p, 0]]`` slots).
    gap : ndarray of shape (S,)
        Out: signed gap of every slave node (negative inside the master).
    pts : ndarray of shape (S, 5), int
        Out: the slave node and the four master nodes of the curve piece.
    grad : ndarray of shape (S, 5, 2)
        Out: ``dg/dx`` of those points.
    tpar : ndarray of shape (S,)
        Out: curve parameter of the closest point on its piece.
    """
    for p in range(pairs.shape[0]):
        gs, gm = pairs[p, 0], pairs[p, 1]
        s0, ns = bstart[gs], bcount[gs]
        m0, nm = bstart[gm], bcount[gm]
        cx0, cy0 = centre[gm, 0], centre[gm, 1]
        lim = reach[gm] + margin
        lim2 = lim * lim
        for k in range(ns):
            slot = slot0[p] + k
            sn = bnode[s0 + k]
            sx, sy = pos[sn, 0], pos[sn, 1]
            gap[slot] = np.inf
            tpar[slot] = 0.5
            pts[slot, 0] = sn
            for q in range(1, 5):
                pts[slot, q] = -1
            for q in range(5):
                grad[slot, q, 0] = 0.0
                grad[slot, q, 1] = 0.0
            if (sx - cx0) ** 2 + (sy - cy0) ** 2 > lim2:
                continue
            best = np.inf
            be = -1
            for e in range(nm):
                a = bnode[m0 + e]
                b = bnode[m0 + (e + 1) % nm]
                ex, ey = pos[b, 0] - pos[a, 0], pos[b, 1] - pos[a, 1]
                dx, dy = sx - pos[a, 0], sy - pos[a, 1]
                t = (dx * ex + dy * ey) / (ex * ex + ey * ey)
                t = min(1.0, max(0.0, t))
                qx, qy = dx - t * ex, dy - t * ey
                d2 = qx * qx + qy * qy
                if d2 < best:
                    best, be = d2, e
            e, t, cx, cy, tx, ty = _project(pos, bnode, m0, nm, be, sx, sy)
            L = math.sqrt(tx * tx + ty * ty)
            nx, ny = ty / L, -tx / L  # outward for a counter-clockwise boundary
            gap[slot] = (sx - cx) * nx + (sy - cy) * ny
            tpar[slot] = t
            w = _cr_weights(t)
            grad[slot, 0, 0], grad[slot, 0, 1] = nx, ny
            for q in range(4):
                pts[slot, 1 + q] = bnode[m0 + (e - 1 + q) % nm]
                grad[slot, 1 + q, 0] = -w[q] * nx
                grad[slot, 1 + q, 1] = -w[q] * ny


@njit(cache=True)
def circle_pass(pos, bnode, bstart, bcount, pairs, centre_point, radius, margin, slot0, gap, pts, grad):
    """Gaps of soft grain ``pairs[p, 0]``'s boundary nodes to the circle of rigid grain ``pairs[p, 1]``.

    ``centre_point[r]`` is the point (row of ``pos``) of rigid grain r's centre, ``radius[r]`` its radius;
    outputs as in `polygon_pass` (the master point is the centre).
    """
    for p in range(pairs.shape[0]):
        gs, r = pairs[p, 0], pairs[p, 1]
        s0, ns = bstart[gs], bcount[gs]
        c = centre_point[r]
        cx, cy = pos[c, 0], pos[c, 1]
        R = radius[r]
        for k in range(ns):
            slot = slot0[p] + k
            sn = bnode[s0 + k]
            rx, ry = pos[sn, 0] - cx, pos[sn, 1] - cy
            d = math.sqrt(rx * rx + ry * ry)
            pts[slot, 0] = sn
            pts[slot, 1] = c
            for q in range(2, 5):
                pts[slot, q] = -1
            for q in range(5):
                grad[slot, q, 0] = grad[slot, q, 1] = 0.0
            if d > R + margin or d == 0.0:
                gap[slot] = np.inf
                continue
            gap[slot] = d - R
            grad[slot, 0, 0], grad[slot, 0, 1] = rx / d, ry / d
            grad[slot, 1, 0], grad[slot, 1, 1] = -rx / d, -ry / d


@njit(cache=True, inline="always")
def penalty(g, c, eps):
    """Smoothed penalty of a gap ``g``: energy, its derivative dE/dg and second derivative.

    ``E = c/2 x^2 + c eps^2/6`` for the penetration ``x = -g >= eps``; ``c (x + eps)^3 / (12 eps)`` for
    ``|x| < eps``; 0 beyond. C2: the stiffness ramps from 0 to ``c`` over a gap of ``2 eps`` instead of
    jumping, so nodes entering or leaving the contact edge change the Newton model gradually. The force is
    the plain penalty ``c |g|`` once the penetration exceeds ``eps``.
    """
    x = -g
    if x <= -eps:
        return 0.0, 0.0, 0.0
    if x < eps:
        u = x + eps
        return c * u * u * u / (12.0 * eps), -c * u * u / (4.0 * eps), c * u / (2.0 * eps)
    return 0.5 * c * x * x + c * eps * eps / 6.0, -c * x, c


@njit(cache=True, inline="always")
def _gather(pts, grad, s, de, g, dof, vec):
    """Add term s's force ``de dg/dx`` to ``g`` and write its degrees of freedom (-1: none) and ``dg/dx``."""
    for q in range(pts.shape[1]):
        p = pts[s, q]
        for i in range(2):
            if p >= 0:
                dof[2 * q + i] = 2 * p + i
                vec[2 * q + i] = grad[s, q, i]
                g[2 * p + i] += de * grad[s, q, i]
            else:
                dof[2 * q + i] = -1
                vec[2 * q + i] = 0.0


@njit(cache=True, inline="always")
def _emit(dof, vec, de, d2e, hess, h, rows, cols, vals, k):
    """Write a term's stiffness ``E'' dg dg^T + E' d2g`` (``d2g = hess[h]`` when ``h >= 0``) as COO entries
    from position k (zeros on the unused degrees of freedom); returns the next position."""
    nd = dof.shape[0]
    for a in range(nd):
        for b in range(nd):
            if dof[a] >= 0 and dof[b] >= 0:
                rows[k] = dof[a]
                cols[k] = dof[b]
                v = d2e * vec[a] * vec[b]
                if h >= 0:
                    v += de * hess[h, a, b]
                vals[k] = v
            else:
                rows[k] = 0
                cols[k] = 0
                vals[k] = 0.0
            k += 1
    return k


@njit(cache=True)
def assemble_contacts(gap, pts, grad, coef, n_dof, want_tangent, eps, hidx, hess):
    """Energy, gradient (n_dof,) and stiffness (COO rows, cols, values) of the contact terms.

    ``coef`` (S,) is each term's stiffness ``c``; a term acts where ``gap < eps`` (`penalty`); point ``p``
    owns degrees of freedom ``2 p`` and ``2 p + 1``. The stiffness of a term is
    ``E'' dg dg^T + E' d2g`` with ``d2g = hess[hidx[s]]`` (flattened over its points' coordinates) where
    ``hidx[s] >= 0``: the second term turns the force with the contact normal as the points slide (it is
    what keeps a soft grain rolling on a rigid one from drifting in the Newton iterations).
    """
    S = gap.shape[0]
    energy = 0.0
    g = np.zeros(n_dof)
    n_act = 0
    for s in range(S):
        if gap[s] < eps:
            n_act += 1
    npt = pts.shape[1]
    nd = 2 * npt
    nnz = nd * nd * n_act if want_tangent else 0
    rows = np.empty(nnz, dtype=np.int64)
    cols = np.empty(nnz, dtype=np.int64)
    vals = np.empty(nnz)
    k = 0
    dof = np.empty(nd, dtype=np.int64)
    vec = np.empty(nd)
    for s in range(S):
        if not gap[s] < eps:
            continue
        e, de, d2e = penalty(gap[s], coef[s], eps)
        energy += e
        _gather(pts, grad, s, de, g, dof, vec)
        if want_tangent:
            k = _emit(dof, vec, de, d2e, hess, hidx[s], rows, cols, vals, k)
    return energy, g, rows, cols, vals


@njit(cache=True)
def model_contacts(gap, pts, grad, coef, n_dof, eps, hidx, hess, mask):
    """Gradient and stiffness of the piecewise-quadratic Newton model of the contact terms in ``mask``.

    A term already acting (``gap < eps``) contributes its exact derivatives (as `assemble_contacts`); a term
    not yet acting but predicted to (in ``mask``) contributes the plain penalty ``c/2 g^2`` it will have once
    in contact: gradient ``c g dg``, stiffness ``c dg dg^T``. Terms out of ``mask`` contribute nothing.
    """
    S = gap.shape[0]
    npt = pts.shape[1]
    nd = 2 * npt
    n_act = 0
    for s in range(S):
        if mask[s]:
            n_act += 1
    g = np.zeros(n_dof)
    rows = np.empty(nd * nd * n_act, dtype=np.int64)
    cols = np.empty(nd * nd * n_act, dtype=np.int64)
    vals = np.empty(nd * nd * n_act)
    dof = np.empty(nd, dtype=np.int64)
    vec = np.empty(nd)
    k = 0
    for s in range(S):
        if not mask[s]:
            continue
        if gap[s] < eps:
            _, de, d2e = penalty(gap[s], coef[s], eps)
            h = hidx[s]
        else:
            de, d2e, h = coef[s] * gap[s], coef[s], -1
        _gather(pts, grad, s, de, g, dof, vec)
        k = _emit(dof, vec, de, d2e, hess, h, rows, cols, vals, k)
    return g, rows, cols, vals


@njit(cache=True)
def predicted_gaps(gap, pts, grad, d):
    """Linearised gap of every term after the step ``d`` (n_dof,): ``g + dg . d`` (inf stays inf)."""
    out = np.empty(gap.shape[0])
    for s in range(gap.shape[0]):
        v = gap[s]
        if np.isfinite(v):
            for q in range(pts.shape[1]):
                p = pts[s, q]
                if p >= 0:
                    v += grad[s, q, 0] * d[2 * p] + grad[s, q, 1] * d[2 * p + 1]
        out[s] = v
    return out


@njit(cache=True)
def term_forces(gap, coef, eps):
    """Force magnitude ``-dE/dg`` of every term (N per mm of thickness), ndarray of shape (S,)."""
    out = np.zeros(gap.shape[0])
    for s in range(gap.shape[0]):
        if gap[s] < eps:
            out[s] = -penalty(gap[s], coef[s], eps)[1]
    return out
