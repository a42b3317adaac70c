"""The mechanical system of one packing and its quasi-static solver (damped Newton on the total energy).

State and unknowns
    Points with two degrees of freedom each: every node of every soft grain, then the centre of every rigid
    grain. The box walls are prescribed (the piston is displacement controlled), so the equilibrium of a step
    is a minimum of the total energy ``elastic + contact`` over the points' positions.
Newton step
    Gradient exact; stiffness = exact element tangents (`synthetic.compaction.material`; the positive
    semi-definite projection is available but stiffens the rotation of every compressed grain, so that the
    last iterations creep instead of converging) + exact contact term stiffness (Gauss-Newton part plus the
    turn of the normal, `synthetic.compaction.contact`). The Newton model is piecewise quadratic: the
    contact terms predicted to act after the step (linearised gap) are in the model and the step is solved
    again until that prediction settles (semi-smooth Newton; without it each new contact costs a few damped
    iterations). Levenberg-Marquardt damping ``lambda D`` (``D`` the stiffness diagonal with a floor)
    regularises the null space (a rattler, the rotation of a free grain) and indefinite states, as a trust
    region: ``lambda`` grows until ``H + lambda D`` is positive definite (no negative pivot in its
    symmetric factorisation, Sylvester's law of inertia) and the plain step moves no point more than 5 % of
    the smallest radius (no tunnelling through a grain; the model step is capped to it too); it shrinks
    after full steps whose energy decrease matches the model and grows otherwise. The step length is the root of the directional derivative of the energy in (0, 1]
    (regula falsi). Since the gradient goes to zero at convergence, the damping moves only the path, not
    the equilibrium.
Convergence
    Largest residual force on any point (N, for the grain height) and largest net residual force on any
    soft grain (the sum over its nodes) at most ``tolerance`` times the piston force, or ``force_floor`` N
    when the piston force is smaller (before jamming). The point test alone left soft grains out of
    balance: a grain's rigid motion is its stiffness's slowest mode, and hundreds of nodes each within the
    tolerance summed to 40 times it (0.11 N at step 17 of a 40-grain kappa = 1 run, on contacts that carry
    0.025 N); a rigid grain is one point, so it was always held to the tolerance. A frictionless packing
    past jamming rearranges at every step (chains of two-contact grains buckle, grains slide) and the
    Newton path through those rearrangements can be long: a step that has not converged within
    ``max_iterations`` is returned as is, flagged, with its residual.
Linear solves
    Sparse ``L D L^T`` (QDLDL, approximate minimum degree; its pivots give the inertia): each grain is a
    diagonal block and contacts couple a few boundary nodes, so the factor fill stays per grain.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np
import qdldl
import scipy.sparse as sp
from numba import njit

from synthetic.compaction.contact import (
    assemble_contacts,
    circle_pass,
    model_contacts,
    polygon_pass,
    predicted_gaps,
    spline_hessians,
    term_forces,
)
from synthetic.compaction.material import element_energy, element_forces_tangent, scatter_vector
from synthetic.compaction.mesh import DiskMesh

__all__ = ["Packing", "System", "StepStats", "ContactTerms"]

logger = logging.getLogger(__name__)

# contact term kinds
SOFT_SOFT, SOFT_RIGID, SOFT_WALL, RIGID_RIGID, RIGID_WALL = range(5)


_NO_HESS = np.zeros((1, 10, 10))


@dataclass(frozen=True)
class Packing:
    """Grains of an experiment, in mm: ``kinds`` ('soft'/'rigid'), reference ``centers`` (N, 2), ``radii`` (N,)."""

    kinds: tuple[str, ...]
    centers: np.ndarray
    radii: np.ndarray


@dataclass
class ContactTerms:
    """Contact terms at one state: gaps, points, gap gradients, stiffness and what each term joins.

    ``kind`` (S,) is one of SOFT_SOFT, SOFT_RIGID, SOFT_WALL, RIGID_RIGID, RIGID_WALL; ``slave`` (S,) the
    grain whose node (or centre) it is; ``master`` (S,) the other grain, or the wall index (0..3) for wall
    terms; ``node`` (S,) the slave's boundary-node position along its boundary (-1 for a rigid centre).
    """

    gap: np.ndarray
    pts: np.ndarray
    grad: np.ndarray
    coef: np.ndarray
    kind: np.ndarray
    slave: np.ndarray
    master: np.ndarray
    node: np.ndarray
    eps: float = 0.0
    tpar: np.ndarray | None = None

    def force(self) -> np.ndarray:
        """Magnitude of every term's force, N per mm of thickness (0 where not active)."""
        return term_forces(self.gap, self.coef, self.eps)


def _wall_terms(xy: np.ndarray, point: np.ndarray, radius, walls: np.ndarray, margin: float):
    """Contact terms of points (nodes, or centres of circles of ``radius``) within ``margin`` of each wall:
    yields (gaps, points (k, 5), gap gradients (k, 5, 2), indices into ``xy``, wall index)."""
    for wi, (axis, sign) in enumerate(((0, 1.0), (0, -1.0), (1, 1.0), (1, -1.0))):
        g = sign * (xy[:, axis] - walls[wi]) - radius
        k = np.nonzero(g < margin)[0]
        if len(k) == 0:
            continue
        pts = np.full((len(k), 5), -1, np.int64)
        pts[:, 0] = point[k]
        grad = np.zeros((len(k), 5, 2))
        grad[:, 0, axis] = sign
        yield g[k], pts, grad, k, wi


@dataclass
class StepStats:
    """Cost and quality of one solve."""

    iterations: int
    factorizations: int
    residual_N: float
    tolerance_N: float
    seconds: float
    converged: bool
    max_penetration_mm: float = 0.0
    #: solves the step took: 1, or more when an unconverged solve was redone in smaller piston increments
    substeps: int = 1


@njit(cache=True)
def _scatter_tangent(tangent, emap, data):
    m = tangent.shape[0]
    for e in range(m):
        base = 36 * e
        for a in range(6):
            for b in range(6):
                data[emap[base + 6 * a + b]] += tangent[e, a, b]


def _dot(a: np.ndarray, b: np.ndarray) -> float:
    """``a . b`` without BLAS (whose threads, idle-spinning beside numba's and other processes', made each
    product of a 1e4-vector take milliseconds on a loaded machine)."""
    return float(np.einsum("i,i->", a, b))


def _norm(a: np.ndarray) -> float:
    return float(np.sqrt(_dot(a, a)))


def _pcg(A, b, lu, x0, *, rtol: float = 1e-8, max_iterations: int = 8) -> np.ndarray | None:
    """``A^-1 b`` by conjugate gradients preconditioned by the factor ``lu`` of a matrix close to ``A``
    (``A`` minus a change of rank r converges in r + 1 iterations, in exact arithmetic), from ``x0``; None
    when a direction of non-positive curvature shows up or ``rtol`` is not reached within
    ``max_iterations`` (the caller factorises ``A``)."""
    x = x0.copy()
    r = b - A @ x
    bn = _norm(b)
    if bn == 0.0:
        return np.zeros_like(b)
    z = lu.solve(r)
    p = z.copy()
    rz = _dot(r, z)
    for _ in range(max_iterations):
        if _norm(r) <= rtol * bn:
            return x
        Ap = A @ p
        curv = _dot(p, Ap)
        if not curv > 0.0:
            return None
        a = rz / curv
        x += a * p
        r -= a * Ap
        z = lu.solve(r)
        rz_new = _dot(r, z)
        p = z + (rz_new / rz) * p
        rz = rz_new
    return x if _norm(r) <= rtol * bn else None


class System:
    """Soft FE grains and rigid disks in a box, with the energy, gradient and stiffness of any state.

    Parameters
    ----------
    packing : Packing
    meshes : dict of int to DiskMesh
        Mesh of every soft grain (by grain index), in its own frame (centre at the origin).
    mu : float
        Shear modulus of the soft grains, MPa.
    penalty : float
        Node contact stiffness ``k``, N/mm^3.
    point_penalty : float
        Rigid point-contact stiffness, N/mm^2.
    height : float
        Grain height, mm (forces per unit thickness times it are N).
    margin : float
        Gaps are computed within this distance, mm.
    eps : float
        Half-width of the smoothing of the penalty around contact, mm (`synthetic.compaction.contact.penalty`).
    """

    def __init__(self, packing: Packing, meshes: dict[int, DiskMesh], *, mu: float, penalty: float,
                 point_penalty: float, height: float, margin: float = 1.5, eps: float = 2e-5,
                 project: bool = False):
        self.packing = packing
        self.mu, self.penalty, self.point_penalty = float(mu), float(penalty), float(point_penalty)
        self.height, self.margin = float(height), float(margin)
        self.eps = float(eps)
        self.max_step = 0.05 * float(np.min(packing.radii))
        self.project = bool(project)
        n = len(packing.kinds)
        self.soft = np.array([i for i in range(n) if packing.kinds[i] == "soft"], dtype=np.int64)
        self.rigid = np.array([i for i in range(n) if packing.kinds[i] == "rigid"], dtype=np.int64)
        self.local = np.full(n, -1, dtype=np.int64)  # soft or rigid index of every grain
        self.local[self.soft] = np.arange(len(self.soft))
        self.local[self.rigid] = np.arange(len(self.rigid))
        X, tri, grad, area, bnode, bstart, bcount, w, nstart = [], [], [], [], [], [], [], [], []
        off = 0
        for g in self.soft:
            m = meshes[int(g)]
            X.append(m.nodes + packing.centers[g])
            tri.append(m.elements + off)
            grad.append(m.shape_gradients())
            area.append(m.areas)
            b = np.arange(m.n_boundary)
            bstart.append(sum(bcount))
            bcount.append(m.n_boundary)
            bnode.append(b + off)
            pb = m.nodes[b]
            edge = np.hypot(*(np.roll(pb, -1, axis=0) - pb).T)
            w.append(0.5 * (edge + np.roll(edge, 1)))
            nstart.append(off)
            off += len(m.nodes)
        self.n_soft_nodes = off
        self.node_start = np.array(nstart + [off], dtype=np.int64)
        self.rigid_point = off + np.arange(len(self.rigid), dtype=np.int64)
        cat = np.concatenate
        self.X0 = cat(X + [packing.centers[self.rigid]]) if len(X) else packing.centers[self.rigid].copy()
        self.X0 = np.ascontiguousarray(self.X0, dtype=np.float64)
        self.tri = cat(tri).astype(np.int64) if tri else np.zeros((0, 3), np.int64)
        self.grad = cat(grad) if grad else np.zeros((0, 3, 2))
        self.area = cat(area) if area else np.zeros(0)
        self.bnode = cat(bnode).astype(np.int64) if bnode else np.zeros(0, np.int64)
        self.bstart = np.array(bstart, dtype=np.int64)
        self.bcount = np.array(bcount, dtype=np.int64)
        self.weight = cat(w) if w else np.zeros(0)
        self.rigid_radius = np.ascontiguousarray(packing.radii[self.rigid], dtype=np.float64)
        self.n_points = len(self.X0)
        self.n_dof = 2 * self.n_points
        self._ldl: list = []  # (indptr, indices, solver) of the last factorised patterns, newest first
        self._pattern()

    # ------------------------------------------------------------------------------------------ sparsity
    def _pattern(self) -> None:
        n = self.n_dof
        dof = np.stack([2 * self.tri, 2 * self.tri + 1], axis=2).reshape(-1, 6)  # (m, 6)
        r = np.repeat(dof, 6, axis=1).ravel()
        c = np.tile(dof, (1, 6)).ravel()
        keys = np.concatenate([r * n + c, np.arange(n, dtype=np.int64) * (n + 1)])
        uniq, inv = np.unique(keys, return_inverse=True)
        self._emap = inv[: len(r)].astype(np.int64)
        self._indices = (uniq % n).astype(np.int32)
        rows = uniq // n
        self._indptr = np.concatenate([[0], np.cumsum(np.bincount(rows, minlength=n))]).astype(np.int32)
        self._nnz = len(uniq)
        # floor of the damping matrix: a stiffness of mu (soft nodes) or mu * perimeter (rigid centres)
        floor = np.full(self.n_points, 1e-3 * self.mu)
        floor[self.rigid_point] = 1e-3 * self.mu * 2 * np.pi * self.rigid_radius
        self._damp_floor = np.repeat(floor, 2)

    # ------------------------------------------------------------------------------------------- contacts
    def _circles(self, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Centre and radius of a circle holding every grain (index by grain)."""
        n = len(self.packing.kinds)
        centre = np.empty((n, 2))
        reach = np.empty(n)
        for s, g in enumerate(self.soft):
            b = pos[self.bnode[self.bstart[s] : self.bstart[s] + self.bcount[s]]]
            c = b.mean(axis=0)
            centre[g] = c
            reach[g] = np.sqrt(np.max(np.sum((b - c) ** 2, axis=1)))
        centre[self.rigid] = pos[self.rigid_point]
        reach[self.rigid] = self.rigid_radius
        return centre, reach

    def _node_slots(self, ii: np.ndarray, jj: np.ndarray):
        """Output slots of node passes: soft grains ``ii`` (slaves) against grains ``jj``, one slot per slave
        boundary node: (pairs in local indices, slots per pair, first slot, gap, points, gradient arrays,
        node position along the slave boundary, stiffness ``k w``)."""
        pairs = np.column_stack([self.local[ii], self.local[jj]]).astype(np.int64)
        cnt = self.bcount[pairs[:, 0]]
        slot0 = np.concatenate([[0], np.cumsum(cnt)[:-1]]).astype(np.int64)
        S = int(cnt.sum())
        node = np.concatenate([np.arange(c) for c in cnt])
        coef = self.penalty * self.weight[self.bstart[pairs[:, 0]].repeat(cnt) + node]
        return pairs, cnt, slot0, np.empty(S), np.empty((S, 5), np.int64), np.empty((S, 5, 2)), node, coef

    def contacts(self, pos: np.ndarray, walls: np.ndarray, *, margin: float | None = None,
                 both_passes: bool = False) -> ContactTerms:
        """Every contact term within ``margin`` (default the system's) at positions ``pos``; ``both_passes``
        adds the soft-soft pass with the lower-index grain as slave (for reports only: the energy has one)."""
        margin = self.margin if margin is None else float(margin)
        centre, reach = self._circles(pos)
        n = len(self.packing.kinds)
        d = np.hypot(*(centre[:, None, :] - centre[None, :, :]).transpose(2, 0, 1))
        near = d < reach[:, None] + reach[None, :] + margin
        np.fill_diagonal(near, False)
        is_soft = np.zeros(n, bool)
        is_soft[self.soft] = True
        parts = []
        # soft-soft
        ss = near & is_soft[:, None] & is_soft[None, :]
        if not both_passes:  # one pass: the grain of higher index is the slave
            ss = np.tril(ss, -1)
        ii, jj = np.nonzero(ss)
        if len(ii):
            pairs, cnt, slot0, gap, pts, grad, node, coef = self._node_slots(ii, jj)
            tpar = np.empty(len(gap))
            cs = np.ascontiguousarray(centre[self.soft])
            polygon_pass(pos, self.bnode, self.bstart, self.bcount, pairs, cs, reach[self.soft], margin,
                         slot0, gap, pts, grad, tpar)
            parts.append((gap, pts, grad, coef, SOFT_SOFT, ii.repeat(cnt), jj.repeat(cnt), node, tpar))
        # soft-rigid (soft nodes against the circle)
        ii, jj = np.nonzero(near & is_soft[:, None] & ~is_soft[None, :])
        if len(ii):
            pairs, cnt, slot0, gap, pts, grad, node, coef = self._node_slots(ii, jj)
            circle_pass(pos, self.bnode, self.bstart, self.bcount, pairs, self.rigid_point, self.rigid_radius,
                        margin, slot0, gap, pts, grad)
            parts.append((gap, pts, grad, coef, SOFT_RIGID, ii.repeat(cnt), jj.repeat(cnt), node))
        # soft-wall
        if len(self.bnode):
            bp = pos[self.bnode]
            grain_of = self.soft.repeat(self.bcount)
            node_of = np.concatenate([np.arange(c) for c in self.bcount])
            for g_, pts, grad, k, wi in _wall_terms(bp, self.bnode, 0.0, walls, margin):
                parts.append((g_, pts, grad, self.penalty * self.weight[k], SOFT_WALL, grain_of[k],
                              np.full(len(k), wi), node_of[k]))
        # rigid-rigid and rigid-wall point contacts
        if len(self.rigid):
            cp = pos[self.rigid_point]
            ii, jj = np.nonzero(np.triu(near[np.ix_(self.rigid, self.rigid)], 1))
            if len(ii):
                dvec = cp[ii] - cp[jj]
                dist = np.hypot(dvec[:, 0], dvec[:, 1])
                nrm = dvec / dist[:, None]
                pts = np.full((len(ii), 5), -1, np.int64)
                pts[:, 0], pts[:, 1] = self.rigid_point[ii], self.rigid_point[jj]
                grad = np.zeros((len(ii), 5, 2))
                grad[:, 0], grad[:, 1] = nrm, -nrm
                gap = dist - self.rigid_radius[ii] - self.rigid_radius[jj]
                parts.append((gap, pts, grad, np.full(len(ii), self.point_penalty), RIGID_RIGID,
                              self.rigid[ii], self.rigid[jj], np.full(len(ii), -1)))
            for g_, pts, grad, k, wi in _wall_terms(cp, self.rigid_point, self.rigid_radius, walls, margin):
                parts.append((g_, pts, grad, np.full(len(k), self.point_penalty), RIGID_WALL, self.rigid[k],
                              np.full(len(k), wi), np.full(len(k), -1)))
        if not parts:
            z = np.zeros(0)
            return ContactTerms(z, np.zeros((0, 5), np.int64), np.zeros((0, 5, 2)), z, z.astype(np.int64),
                                z.astype(np.int64), z.astype(np.int64), z.astype(np.int64), self.eps)
        cat = np.concatenate
        return ContactTerms(
            gap=cat([p[0] for p in parts]),
            pts=cat([p[1] for p in parts]),
            grad=cat([p[2] for p in parts]),
            coef=cat([p[3] for p in parts]).astype(np.float64),
            kind=cat([np.full(len(p[0]), p[4]) for p in parts]).astype(np.int64),
            slave=cat([p[5] for p in parts]).astype(np.int64),
            master=cat([p[6] for p in parts]).astype(np.int64),
            node=cat([p[7] for p in parts]).astype(np.int64),
            eps=self.eps,
            tpar=cat([p[8] if len(p) > 8 else np.full(len(p[0]), np.nan) for p in parts]),
        )

    # ------------------------------------------------------------------------------------------- energies
    def energy(self, pos: np.ndarray, walls: np.ndarray) -> float:
        """Total energy (N mm per mm of thickness); inf when an element is inverted."""
        e = element_energy(pos, self.tri, self.grad, self.area, self.mu) if len(self.tri) else 0.0
        if not np.isfinite(e):
            return np.inf
        c = self.contacts(pos, walls)
        return float(e + assemble_contacts(c.gap, c.pts, c.grad, c.coef, self.n_dof, False, self.eps,
                                           np.full(len(c.gap), -1, np.int64), _NO_HESS)[0])

    def gradient(self, pos: np.ndarray, walls: np.ndarray) -> tuple[float, np.ndarray, ContactTerms]:
        """Energy, gradient (n_dof,) in N/mm, and the contact terms."""
        e, g, _, c = self._assemble(pos, walls, tangent=False)
        return e, g, c

    def residual_N(self, g: np.ndarray) -> float:
        """The convergence measure of the gradient ``g`` (n_dof,), N: the largest component of the force on
        any point or of the net force on any soft grain (module docstring)."""
        f = g.reshape(-1, 2)
        worst = float(np.max(np.abs(f), initial=0.0))
        if len(self.soft):
            net = np.add.reduceat(f[: self.n_soft_nodes], self.node_start[:-1], axis=0)
            worst = max(worst, float(np.max(np.abs(net))))
        return self.height * worst

    def _assemble(self, pos, walls, *, tangent: bool):
        out = self._assemble_parts(pos, walls, tangent=tangent)
        return out[0], out[1], out[2], out[3]

    def _assemble_parts(self, pos, walls, *, tangent: bool):
        """Energy, gradient, stiffness, contact terms; then the elastic gradient and stiffness alone and the
        terms' second derivatives (for the Newton model)."""
        g = np.zeros(self.n_dof)
        H = None
        if len(self.tri):
            e_el, force, K = element_forces_tangent(pos, self.tri, self.grad, self.area, self.mu, self.project)
            scatter_vector(force, self.tri, g)
            if tangent:
                data = np.zeros(self._nnz)
                _scatter_tangent(K, self._emap, data)
                H = sp.csr_matrix((data, self._indices, self._indptr), shape=(self.n_dof, self.n_dof))
        else:
            e_el = 0.0
            if tangent:
                H = sp.csr_matrix((self.n_dof, self.n_dof))
        g_el, H_el = g.copy(), H
        c = self.contacts(pos, walls)
        hidx, hess = self._term_hessians(pos, c) if tangent else (np.full(len(c.gap), -1, np.int64), _NO_HESS)
        e_c, g_c, r, cl, v = assemble_contacts(c.gap, c.pts, c.grad, c.coef, self.n_dof, tangent, self.eps, hidx,
                                               hess)
        g += g_c
        if tangent and len(v):
            H = H + sp.csr_matrix((v, (r, cl)), shape=(self.n_dof, self.n_dof))
        return e_el + e_c, g, H, c, g_el, H_el, hidx, hess

    def _term_hessians(self, pos: np.ndarray, c: ContactTerms) -> tuple[np.ndarray, np.ndarray]:
        """Second derivatives of the active terms' gaps: node-to-curve by differences of the exact gradient,
        node-to-circle and circle-to-circle exactly (``(I - n n^T) / d`` on the two points), walls zero."""
        act = np.nonzero(c.gap < self.eps)[0]
        hidx = np.full(len(c.gap), -1, np.int64)
        if len(act) == 0:
            return hidx, _NO_HESS
        hess = np.zeros((len(act), 10, 10))
        hidx[act] = np.arange(len(act))
        spl = act[c.kind[act] == SOFT_SOFT]
        if len(spl):
            hess[hidx[spl]] = spline_hessians(pos, c.pts, c.tpar, spl, 1e-6)
        circ = act[(c.kind[act] == SOFT_RIGID) | (c.kind[act] == RIGID_RIGID)]
        if len(circ):
            dv = pos[c.pts[circ, 0]] - pos[c.pts[circ, 1]]
            dist = np.hypot(dv[:, 0], dv[:, 1])
            n = dv / dist[:, None]
            M = (np.eye(2)[None] - n[:, :, None] * n[:, None, :]) / dist[:, None, None]
            k = hidx[circ]
            hess[k, 0:2, 0:2] = M
            hess[k, 2:4, 2:4] = M
            hess[k, 0:2, 2:4] = -M
            hess[k, 2:4, 0:2] = -M
        return hidx, hess

    def wall_forces(self, c: ContactTerms) -> np.ndarray:
        """Force of the grains on each wall (x_min, x_max, y_min, y_max), N (for the grain height)."""
        f = c.force()
        wall = (c.kind == SOFT_WALL) | (c.kind == RIGID_WALL)
        return self.height * np.bincount(c.master[wall], weights=f[wall], minlength=4)

    def _factor(self, A) -> tuple[object, int]:
        """``A = P L D L^T P^T`` of the symmetric ``A`` (QDLDL, approximate minimum degree ordering), and the
        number of negative pivots: the negative eigenvalues of ``A`` (Sylvester's law of inertia). The
        symbolic factorisations of the last two patterns are kept (the stiffness's, through the damping loop
        and the iterations whose contact terms join the same nodes, and the Newton model's, which alternate
        within an iteration): a numeric refactorisation costs a third of a new one, a fifth of SuperLU's."""
        U = sp.triu(A, format="csc")
        U.sort_indices()
        for k, (indptr, indices, ldl) in enumerate(self._ldl):
            if np.array_equal(indptr, U.indptr) and np.array_equal(indices, U.indices):
                ldl.update(U, upper=True)  # a zero pivot leaves d = 0: counted below
                self._ldl.insert(0, self._ldl.pop(k))
                break
        else:
            try:
                ldl = qdldl.Solver(U, upper=True)
            except RuntimeError:  # a zero pivot
                return None, 1
            self._ldl = [(U.indptr.copy(), U.indices.copy(), ldl)] + self._ldl[:1]
        d = ldl.factors()[1]
        return ldl, int(np.count_nonzero(~(d > 0.0)))

    def _model_step(self, lu, d0, g, c, g_el, H_el, hidx, hess, damp) -> tuple[np.ndarray, int]:
        """Newton step of the piecewise-quadratic model: the terms predicted to act after the step (linearised
        gap below ``eps``) are in the model, re-solved until that prediction stops changing (at most 6
        solves; the plain step when the predicted one is not a descent direction). ``lu`` factors
        ``H + diag(damp)`` and ``d0 = -lu.solve(g)`` is the plain step; the model's matrix differs from it by the terms whose prediction changed, a
        change of low rank, so each re-solve is conjugate gradients preconditioned by ``lu`` (a few solves
        with the factor instead of a factorisation; `_pcg`). Returns the step and the number of further
        factorisations."""
        D = sp.diags(damp)
        n = 0
        mask = c.gap < self.eps
        d = d0
        for _ in range(5):
            new = predicted_gaps(c.gap, c.pts, c.grad, d) < self.eps
            if np.array_equal(new, mask):
                break
            mask = new
            gm, r, cl, v = model_contacts(c.gap, c.pts, c.grad, c.coef, self.n_dof, self.eps, hidx, hess, mask)
            Hm = H_el + sp.csr_matrix((v, (r, cl)), shape=(self.n_dof, self.n_dof)) if len(v) else H_el
            A = (Hm + D).tocsr()
            d = _pcg(A, -(g_el + gm), lu, d)
            if d is None:  # the model is not positive definite, or the change is not of low rank
                f, neg = self._factor(A)
                n += 1
                if neg:  # the predicted model is not convex: the plain step
                    return d0, n
                d = -f.solve(g_el + gm)
        if not _dot(g, d) < 0.0:
            return d0, n
        return d, n

    def _line_search(self, pos, d, walls, slope0) -> tuple[float, bool]:
        """Step length along ``d``: the root of the directional derivative ``phi'(a) = grad E(pos + a d) . d``
        in (0, 1] (the energy along a Newton direction is convex but for contact kinks, so a root bracketed
        by ``phi'(0) < 0`` is its minimum), found to 10 % by regula falsi; ``a = 1`` when ``phi'(1) <= 0``."""

        def dphi(a: float) -> float:
            trial = pos + a * d
            if not np.isfinite(element_energy(trial, self.tri, self.grad, self.area, self.mu)):
                return np.inf
            return _dot(self.gradient(trial, walls)[1].ravel(), d.ravel())

        lo, f_lo = 0.0, slope0
        hi = 1.0
        f_hi = dphi(hi)
        while not np.isfinite(f_hi):  # an element inverted: shorten
            hi *= 0.5
            if hi < 1e-12:
                return 0.0, False
            f_hi = dphi(hi)
        if f_hi <= 0.0:
            return hi, True
        side = 0
        for _ in range(30):
            a = (lo * f_hi - hi * f_lo) / (f_hi - f_lo)
            if hi - lo < 0.1 * hi:
                break
            f = dphi(a)
            if f <= 0.0:
                lo, f_lo = a, f
                if side == -1:
                    f_hi *= 0.5
                side = -1
            else:
                hi, f_hi = a, f
                if side == 1:
                    f_lo *= 0.5
                side = 1
            if abs(f) < 1e-3 * abs(slope0):
                return a, True
        return max(lo, 1e-3 * hi), lo > 0.0

    # ---------------------------------------------------------------------------------------------- solve
    def solve(self, pos: np.ndarray, walls: np.ndarray, *, piston: int, tolerance: float, force_floor: float,
              max_iterations: int = 200, damping: float = 1e-4) -> tuple[np.ndarray, StepStats]:
        """Equilibrium from ``pos`` with the walls at ``walls`` (module docstring); returns positions, stats."""
        t0 = time.perf_counter()
        pos = np.ascontiguousarray(pos, dtype=np.float64).copy()
        lam = float(damping)
        n_fact = 0
        E, g, H, c, g_el, H_el, hidx, hess = self._assemble_parts(pos, walls, tangent=True)
        if not np.isfinite(E):
            raise RuntimeError("solve: the starting state has an inverted element")
        res = tol = np.inf
        it = 0
        converged = False
        radius = self.max_step  # trust region: the largest move of a point in one iteration, mm
        for it in range(max_iterations + 1):
            fp = self.wall_forces(c)[piston]
            tol = tolerance * max(fp, force_floor)
            res = self.residual_N(g)
            if res <= tol:
                converged = True
                break
            if it == max_iterations:
                break
            diag = np.maximum(H.diagonal(), self._damp_floor)
            # Levenberg-Marquardt as a trust region: lambda grows until H + lambda D is positive definite and
            # the plain Newton step moves no point more than the radius
            for _ in range(8):
                lam_f = lam
                lu, neg = self._factor(H + sp.diags(lam_f * diag))
                n_fact += 1
                if neg:
                    lam = min(max(lam * 10.0, 1e-8), 1e6)
                    continue
                d0 = -lu.solve(g)
                big = float(np.max(np.abs(d0), initial=0.0))
                if big <= radius:
                    break
                lam = min(lam * min(100.0, max(2.0, big / radius)), 1e6)
            if neg:  # still indefinite at the largest damping tried: a gradient step scaled by the damping
                d = -g / (lam_f * diag)
            else:
                d, nf = self._model_step(lu, d0, g, c, g_el, H_el, hidx, hess, lam_f * diag)
                n_fact += nf
            big = float(np.max(np.abs(d)))
            if big > radius:  # no point moves more than the radius in one iteration (no tunnelling)
                d *= radius / big
                big = radius
            slope = _dot(g, d)
            if not slope < 0.0:
                lam = min(lam * 10.0, 1e6)
                continue
            alpha, ok = self._line_search(pos, d.reshape(-1, 2), walls, slope)
            if not ok:
                lam = min(lam * 10.0, 1e6)
                continue
            curv = _dot(d, H @ d)
            pos = pos + alpha * d.reshape(-1, 2)
            E_old = E
            E, g, H, c, g_el, H_el, hidx, hess = self._assemble_parts(pos, walls, tangent=True)
            predicted = -(alpha * slope + 0.5 * alpha * alpha * curv)
            rho = (E_old - E) / predicted if predicted > 0 else 0.0
            logger.debug("newton %d: residual %.3g N (tol %.3g), alpha %.3g, lambda %.2g, radius %.2g, |d| %.2g, "
                         "rho %.3g, active %d", it, res, tol, alpha, lam, radius, big, rho, int(np.sum(c.gap < 0)))
            if alpha == 1.0 and rho > 0.75:
                lam = max(lam * (0.01 if rho > 1.5 else 0.1), 1e-12)
            elif alpha < 0.25 or rho < 0.25:
                lam = min(lam * 4.0, 1e6)
        stats = StepStats(iterations=it, factorizations=n_fact, residual_N=res, tolerance_N=tol,
                          seconds=time.perf_counter() - t0, converged=converged)
        return pos, stats
