"""The initial packing: random, loose, non-overlapping disks compressed by the piston to first contact.

1. Random sequential addition of the grains (seeded) in the box, widened along the piston axis if the
   grains would fill more than `LOOSE_FILL` of it (random addition stalls near 0.5).
2. The piston advances in decreasing increments; after each one the disks, treated as rigid, relax by
   minimising the harmonic overlap energy ``1/2 sum <r_i + r_j - d_ij>^2`` (plus the walls; FIRE). An increment is kept when the relaxed energy vanishes (``< ENERGY_TOL`` mm^2 per
   disk: no overlap left), otherwise it is undone and halved; this stops at the piston position ``x_J``
   where the frictionless disks first jam, to within `POSITION_TOL` mm (O'Hern et al., Phys. Rev. E 68,
   011306 (2003), doi:10.1103/PhysRevE.68.011306, applied with a wall).
3. The returned state is the last unjammed one: touching contacts, gaps and overlaps below a micrometre.

The mechanical experiment starts a few piston steps before ``x_J``, so its first frames are before
jamming. Lengths in mm.
"""

from __future__ import annotations

import logging

import numpy as np
from numba import njit

__all__ = ["LOOSE_FILL", "grain_kinds_and_radii", "jammed_packing"]

logger = logging.getLogger(__name__)

#: area fraction of the box up to which random sequential addition places the grains directly
LOOSE_FILL = 0.4
#: relaxed energy per disk (mm^2) below which a state counts as unjammed (overlaps ~ 1e-7 mm)
ENERGY_TOL = 1e-14
#: precision of the jamming position of the piston, mm
POSITION_TOL = 1e-3


def grain_kinds_and_radii(n: int, kappa: float, diameters: tuple[float, float], rng: np.random.Generator):
    """Kinds and radii of ``n`` grains: ``round(kappa n)`` soft, the rest rigid; within each kind half of each
    diameter (the odd one out small), in random order."""
    n_soft = int(round(kappa * n))
    kinds, radii = [], []
    for kind, count in (("soft", n_soft), ("rigid", n - n_soft)):
        n_large = count // 2
        kinds += [kind] * count
        radii += [diameters[0] / 2] * (count - n_large) + [diameters[1] / 2] * n_large
    order = rng.permutation(n)
    return tuple(kinds[i] for i in order), np.asarray(radii, dtype=np.float64)[order]


@njit(cache=True)
def _overlap_energy(flat, r, walls):
    n = r.shape[0]
    e = 0.0
    g = np.zeros(2 * n)
    for i in range(n):
        xi, yi = flat[2 * i], flat[2 * i + 1]
        for j in range(i + 1, n):
            dx, dy = xi - flat[2 * j], yi - flat[2 * j + 1]
            d2 = dx * dx + dy * dy
            s = r[i] + r[j]
            if d2 < s * s:
                d = np.sqrt(d2)
                o = s - d
                e += 0.5 * o * o
                if d > 0.0:
                    fx, fy = o * dx / d, o * dy / d
                    g[2 * i] -= fx
                    g[2 * i + 1] -= fy
                    g[2 * j] += fx
                    g[2 * j + 1] += fy
        for a in range(2):
            o = r[i] - (flat[2 * i + a] - walls[2 * a])
            if o > 0.0:
                e += 0.5 * o * o
                g[2 * i + a] -= o
            o = r[i] - (walls[2 * a + 1] - flat[2 * i + a])
            if o > 0.0:
                e += 0.5 * o * o
                g[2 * i + a] += o
    return e, g


@njit(cache=True)
def _fire(pos, r, walls, e_tol, f_tol, max_iter):
    """FIRE minimisation of the overlap energy (Bitzek et al., Phys. Rev. Lett. 97, 170201 (2006),
    doi:10.1103/PhysRevLett.97.170201); stops when the energy is below ``e_tol`` (unjammed), the largest
    force below ``f_tol`` (a jammed minimum) or after ``max_iter`` steps. Returns positions and energy."""
    x = pos.ravel().copy()
    v = np.zeros_like(x)
    dt, dt_max, alpha, n_pos = 0.1, 1.0, 0.1, 0
    e, g = _overlap_energy(x, r, walls)
    for it in range(max_iter):  # noqa: B007 (the count is returned)
        if e < e_tol or np.max(np.abs(g)) < f_tol:
            break
        f = -g
        power = np.dot(f, v)
        if power > 0.0:
            vn, fn = np.sqrt(np.dot(v, v)), np.sqrt(np.dot(f, f))
            v = (1.0 - alpha) * v + alpha * vn * f / max(fn, 1e-300)
            n_pos += 1
            if n_pos > 5:
                dt = min(dt * 1.1, dt_max)
                alpha *= 0.99
        else:
            v[:] = 0.0
            dt *= 0.5
            alpha, n_pos = 0.1, 0
        v += dt * f
        x += dt * v
        e, g = _overlap_energy(x, r, walls)
    return x.reshape(-1, 2), e, it


def _relax(pos: np.ndarray, r: np.ndarray, walls: np.ndarray) -> tuple[np.ndarray, float]:
    p, e, it = _fire(np.ascontiguousarray(pos), r, walls, ENERGY_TOL * len(r), 1e-8, 200000)
    logger.debug("relax: %d FIRE steps, energy %.3g", it, e)
    return p, e


def _random_addition(r: np.ndarray, walls: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    pos = np.empty((len(r), 2))
    placed: list[int] = []
    for i in np.argsort(-r, kind="stable"):  # largest first
        for _ in range(100000):
            p = np.array([rng.uniform(walls[0] + r[i], walls[1] - r[i]), rng.uniform(walls[2] + r[i], walls[3] - r[i])])
            if not placed or np.all(np.hypot(*(pos[placed] - p).T) >= r[placed] + r[i]):
                pos[i] = p
                placed.append(i)
                break
        else:
            raise ValueError(f"could not place grain {i} of {len(r)} without overlap: too many grains for the box")
    return pos


def jammed_packing(radii: np.ndarray, box: tuple[float, float], *, piston: int, rng: np.random.Generator
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Disks of ``radii`` compressed by the ``piston`` wall (index into x_min, x_max, y_min, y_max) of a box
    ``(width, height)`` with its lower corner at the origin, to the last state before jamming.

    Returns
    -------
    centres : ndarray of shape (N, 2)
        mm.
    walls : ndarray of shape (4,)
        ``x_min, x_max, y_min, y_max`` with the piston at the jamming position.
    """
    r = np.asarray(radii, dtype=np.float64)
    axis, moves_down = piston // 2, piston % 2 == 1
    walls = np.array([0.0, box[0], 0.0, box[1]], dtype=np.float64)
    span = walls[2 * axis + 1] - walls[2 * axis]
    other = walls[3 - 2 * axis] - walls[2 - 2 * axis]
    needed = np.pi * np.sum(r**2) / (LOOSE_FILL * other)
    if needed > span:  # widen the box along the piston axis for the random addition only
        walls[piston] = walls[2 * axis] + needed if moves_down else walls[2 * axis + 1] - needed
    pos = _random_addition(r, walls, rng)
    fixed = walls[piston ^ 1]
    step = 0.02 * abs(walls[piston] - fixed)
    n_relax = 0
    while step > POSITION_TOL:
        trial = walls.copy()
        trial[piston] += -step if moves_down else step
        p = pos.copy()
        scale = (trial[piston] - fixed) / (walls[piston] - fixed)
        p[:, axis] = fixed + (p[:, axis] - fixed) * scale  # affine squeeze, then relax
        p, e = _relax(p, r, trial)
        n_relax += 1
        if e < ENERGY_TOL * len(r):
            walls, pos = trial, p
        else:
            step *= 0.5
    d = np.hypot(*(pos[:, None] - pos[None]).transpose(2, 0, 1)) - (r[:, None] + r[None])
    np.fill_diagonal(d, np.inf)
    logger.info("packing: %d grains jam at piston %.4f mm (%d relaxations), largest overlap %.2e mm",
                len(r), walls[piston], n_relax, max(0.0, -float(d.min())))
    return pos, walls
