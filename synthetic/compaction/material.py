"""Plane-stress incompressible neo-Hookean elements (P1 triangles): energy, forces, tangent, stress.

Why plane stress, and why this energy
-------------------------------------
The soft grains are silicone cylinders 15 mm high lying on oiled glass: their faces carry no traction, so
the out-of-plane stress vanishes (plane stress) and the material, incompressible (nu = 1/2), bulges out of
the plane when squeezed in it. For an incompressible neo-Hookean solid ``W = mu/2 (I1 - 3)`` with the
out-of-plane stretch ``lambda3`` fixed by ``lambda3 J = 1`` (``J = det F`` of the in-plane gradient), the
energy per unit reference volume is

    W(F) = mu/2 (F:F + J^-2 - 3),    mu = E0 / 3,

a function of the in-plane ``F`` alone. Incompressibility is exact and needs no pressure field nor a bulk
penalty, so displacement-only P1 triangles do not lock. The in-plane area changes (``J = 1/lambda3 < 1``
under in-plane compression), which is why the letter's von Mises measure of C falls below 1. Small-strain
limit: Young's modulus ``3 mu = E0`` and Poisson's ratio 1/2 in the plane (a plane-stress Hooke law), so
the relative area change of a grain is ``tr(sigma) / (2 E0)``.

Derivatives (``G = F^-T``)
    First Piola stress ``P = mu (F - J^-2 G)``; in-plane Cauchy stress ``sigma = P F^T = mu (F F^T - J^-2 I)``
    (with ``lambda3 J = 1`` the 3-D volume ratio is 1, and ``sigma33 = 0``);
    tangent ``A_ijkl = mu [d_ik d_jl + J^-2 (2 G_ij G_kl + G_kj G_il)]``.
Positive semi-definite projection (projected Newton: the minimisation stays a descent method)
    W is isotropic, so A has the analytic eigensystem of Smith, de Goes & Kim (ACM TOG 38, 2019,
    doi:10.1145/3241041): with ``F = U diag(s1, s2) V^T``, the twist ``U R90 V^T / sqrt(2) = R90 R / sqrt(2)``
    (``R`` the polar rotation) has eigenvalue ``mu (1 - J^-3)``, the flip ``mu (1 + J^-3)``, and the two
    scaling modes the eigenvalues of ``mu [[1 + 3/(s1^4 s2^2), 2/J^3], [2/J^3, 1 + 3/(s1^2 s2^4)]]``,
    positive definite. So A is made positive semi-definite by lifting the twist mode to 0 when ``J < 1``,
    a rank-one update, exactly the eigenvalue clamp.

Energies here are per unit thickness: ``W`` in MPa (N/mm^2) times areas in mm^2 gives N (= N mm / mm); forces
are N/mm, stiffnesses N/mm^2.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_SQRT_HALF = math.sqrt(0.5)

__all__ = ["element_energy", "element_forces_tangent", "element_stress", "scatter_vector"]


@njit(cache=True, inline="always")
def _deformation(x, tri, grad, e):
    """In-plane F of element e (x: current node positions (n, 2); grad: (m, 3, 2))."""
    f00 = f01 = f10 = f11 = 0.0
    for a in range(3):
        n = tri[e, a]
        gx, gy = grad[e, a, 0], grad[e, a, 1]
        f00 += x[n, 0] * gx
        f01 += x[n, 0] * gy
        f10 += x[n, 1] * gx
        f11 += x[n, 1] * gy
    return f00, f01, f10, f11


@njit(cache=True)
def element_energy(x, tri, grad, area, mu):
    """Total energy ``sum_e area_e W(F_e)`` (N per mm of thickness); ``inf`` if any element has ``J <= 0``."""
    m = tri.shape[0]
    out = np.empty(m)
    for e in range(m):
        f00, f01, f10, f11 = _deformation(x, tri, grad, e)
        J = f00 * f11 - f01 * f10
        if J <= 0.0:
            out[e] = np.inf
        else:
            out[e] = area[e] * 0.5 * mu * (f00 * f00 + f01 * f01 + f10 * f10 + f11 * f11 + 1.0 / (J * J) - 3.0)
    return out.sum()


@njit(cache=True)
def _element_tangent(x, tri, grad, area, mu, e, G, F, P, A, energy, force, tangent, project):
    f00, f01, f10, f11 = _deformation(x, tri, grad, e)
    J = f00 * f11 - f01 * f10
    if J <= 0.0:
        energy[e] = np.inf
        return
    iJ2 = 1.0 / (J * J)
    energy[e] = area[e] * 0.5 * mu * (f00 * f00 + f01 * f01 + f10 * f10 + f11 * f11 + iJ2 - 3.0)
    G[0, 0], G[0, 1], G[1, 0], G[1, 1] = f11 / J, -f10 / J, -f01 / J, f00 / J  # F^-T
    F[0, 0], F[0, 1], F[1, 0], F[1, 1] = f00, f01, f10, f11
    for i in range(2):
        for j in range(2):
            P[i, j] = mu * (F[i, j] - iJ2 * G[i, j])
    for i in range(2):
        for j in range(2):
            for k in range(2):
                for l in range(2):
                    v = iJ2 * (2.0 * G[i, j] * G[k, l] + G[k, j] * G[i, l])
                    if i == k and j == l:
                        v += 1.0
                    A[2 * i + j, 2 * k + l] = mu * v
    if project and J < 1.0:
        # the twist mode t = vec(R90 R) / sqrt(2) (R the polar rotation of F) has eigenvalue mu (1 - J^-3),
        # negative in compression; every other eigenvalue is positive (module docstring)
        th = math.atan2(f10 - f01, f00 + f11)
        c, s_ = math.cos(th), math.sin(th)
        t0, t1, t2, t3 = -s_ * _SQRT_HALF, -c * _SQRT_HALF, c * _SQRT_HALF, -s_ * _SQRT_HALF
        lift = mu * (iJ2 / J - 1.0)
        A[0, 0] += lift * t0 * t0
        A[0, 1] += lift * t0 * t1
        A[0, 2] += lift * t0 * t2
        A[0, 3] += lift * t0 * t3
        A[1, 1] += lift * t1 * t1
        A[1, 2] += lift * t1 * t2
        A[1, 3] += lift * t1 * t3
        A[2, 2] += lift * t2 * t2
        A[2, 3] += lift * t2 * t3
        A[3, 3] += lift * t3 * t3
        for i in range(4):
            for j in range(i):
                A[i, j] = A[j, i]
    ae = area[e]
    for a in range(3):
        for i in range(2):
            force[e, a, i] = ae * (P[i, 0] * grad[e, a, 0] + P[i, 1] * grad[e, a, 1])
    for a in range(3):
        for i in range(2):
            for b in range(3):
                for k in range(2):
                    s = 0.0
                    for j in range(2):
                        for l in range(2):
                            s += grad[e, a, j] * A[2 * i + j, 2 * k + l] * grad[e, b, l]
                    tangent[e, 2 * a + i, 2 * b + k] = ae * s


@njit(cache=True)
def element_forces_tangent(x, tri, grad, area, mu, project=True):
    """Energy, nodal forces ``(m, 3, 2)`` (gradient of the energy, N/mm) and element tangents ``(m, 6, 6)``.

    The tangent of element e is indexed ``[2 a + i, 2 b + k]`` for node a, b and components i, k; it is the
    positive semi-definite projection of the exact one (module docstring). Energy is ``inf`` when an element
    is inverted (its force and tangent are then zero).
    """
    m = tri.shape[0]
    energy = np.empty(m)
    force = np.zeros((m, 3, 2))
    tangent = np.zeros((m, 6, 6))
    chunk = 256
    for c in range((m + chunk - 1) // chunk):
        G = np.empty((2, 2))
        F = np.empty((2, 2))
        P = np.empty((2, 2))
        A = np.empty((4, 4))
        for e in range(c * chunk, min(m, (c + 1) * chunk)):
            _element_tangent(x, tri, grad, area, mu, e, G, F, P, A, energy, force, tangent, project)
    return energy.sum(), force, tangent


@njit(cache=True)
def element_stress(x, tri, grad, mu):
    """In-plane ``F`` ``(m, 2, 2)`` and Cauchy stress ``sigma = mu (F F^T - J^-2 I)`` ``(m, 2, 2)`` (MPa)."""
    m = tri.shape[0]
    Fs = np.empty((m, 2, 2))
    sig = np.empty((m, 2, 2))
    for e in range(m):
        f00, f01, f10, f11 = _deformation(x, tri, grad, e)
        J = f00 * f11 - f01 * f10
        iJ2 = 1.0 / (J * J) if J > 0.0 else np.nan
        Fs[e, 0, 0], Fs[e, 0, 1], Fs[e, 1, 0], Fs[e, 1, 1] = f00, f01, f10, f11
        sig[e, 0, 0] = mu * (f00 * f00 + f01 * f01 - iJ2)
        sig[e, 1, 1] = mu * (f10 * f10 + f11 * f11 - iJ2)
        sig[e, 0, 1] = sig[e, 1, 0] = mu * (f00 * f10 + f01 * f11)
    return Fs, sig


@njit(cache=True)
def scatter_vector(force, tri, out):
    """``out[2 n + i] += force[e, a, i]`` for ``n = tri[e, a]`` (serial: no write conflicts)."""
    for e in range(tri.shape[0]):
        for a in range(3):
            n = tri[e, a]
            out[2 * n] += force[e, a, 0]
            out[2 * n + 1] += force[e, a, 1]
