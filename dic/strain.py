"""Finite-strain measures from displacement gradients (DESIGN.md conventions).

All functions take ``grad`` of shape ``(..., 2, 2)`` holding ``[[du/dx, du/dy], [dv/dx, dv/dy]]`` and keep
NaN where the input is NaN (a failed point stays failed).
"""

from __future__ import annotations

import numpy as np

from dic.kernels.strain import plane_fit_gradients, quadratic_fit_curvatures

__all__ = [
    "deformation_gradient",
    "inverse_2x2",
    "right_cauchy_green",
    "green_lagrange",
    "von_mises",
    "least_squares_gradient",
    "local_curvatures",
    "subset_smoothing_correction",
]


def _check(grad: np.ndarray) -> np.ndarray:
    grad = np.asarray(grad, dtype=np.float64)
    if grad.ndim < 2 or grad.shape[-2:] != (2, 2):
        raise ValueError(f"grad must have shape (..., 2, 2), got {grad.shape}")
    return grad


def deformation_gradient(grad: np.ndarray) -> np.ndarray:
    """``F = I + grad``, shape ``(..., 2, 2)``."""
    return _check(grad) + np.eye(2)


def inverse_2x2(F: np.ndarray) -> np.ndarray:
    """Inverses of the 2 x 2 matrices ``F`` (N, 2, 2) in closed form (LAPACK's batched inverse takes 12 ms for
    the 43 000 points of a 2400-dpi grain at grid step 12; this 1 ms). Singular matrices give inf or NaN
    entries: the callers invert deformation gradients with det F > 0 far from 0."""
    a, b, c, d = F[:, 0, 0], F[:, 0, 1], F[:, 1, 0], F[:, 1, 1]
    det = a * d - b * c
    out = np.empty_like(F)
    out[:, 0, 0], out[:, 0, 1], out[:, 1, 0], out[:, 1, 1] = d / det, -b / det, -c / det, a / det
    return out


def right_cauchy_green(grad: np.ndarray) -> np.ndarray:
    """``C = F^T F``, shape ``(..., 2, 2)`` (element by element: numpy's stacked 2 x 2 matmul took 2.4 ms a
    2400-dpi grain of 8 000 points, 0.5 s of a 500 Mpx frame's metrics)."""
    F = deformation_gradient(grad)
    a, b, c, d = F[..., 0, 0], F[..., 0, 1], F[..., 1, 0], F[..., 1, 1]
    C = np.empty(F.shape)
    C[..., 0, 0] = a * a + c * c
    C[..., 0, 1] = a * b + c * d
    C[..., 1, 0] = b * a + d * c
    C[..., 1, 1] = b * b + d * d
    return C


def green_lagrange(grad: np.ndarray) -> np.ndarray:
    """``E = (C - I) / 2``, shape ``(..., 2, 2)``."""
    return 0.5 * (right_cauchy_green(grad) - np.eye(2))


def von_mises(C: np.ndarray) -> np.ndarray:
    """The letter's scalar measure of the right Cauchy-Green tensor, shape ``(...)``.

    ``vm(C) = sqrt(C11^2 + C22^2 - C11 C22 + 3 C12^2)``: the 2-D von Mises form applied to C. It is 1 for
    no deformation and, to first order, ``1 + tr(E)``, so it falls below 1 when a grain loses area
    (the letter's ``C`` near 0.99 in compression). This is the one place the formula lives.
    """
    C = _check(C)
    c11, c22, c12 = C[..., 0, 0], C[..., 1, 1], 0.5 * (C[..., 0, 1] + C[..., 1, 0])
    return np.sqrt(c11 * c11 + c22 * c22 - c11 * c22 + 3.0 * c12 * c12)


#: fewest valid points (the point included) in a strain window for a plane fit, by default
MIN_POINTS = 6


def least_squares_gradient(
    points: np.ndarray,
    displacement: np.ndarray,
    *,
    window: float,
    valid: np.ndarray | None = None,
    labels: np.ndarray | None = None,
    min_points: int = MIN_POINTS,
) -> np.ndarray:
    """Displacement gradient by a local plane fit over a strain window (pointwise least squares).

    Parameters
    ----------
    points : ndarray of shape (N, 2)
        Reference positions ``(x, y)``, px.
    displacement : ndarray of shape (N, 2)
        ``(u, v)`` at the points, px; NaN rows count as invalid.
    window : float
        Radius of the strain window, px. Larger windows lower the noise and smooth the field.
    valid : ndarray of shape (N,), bool, optional
        Points allowed in fits (e.g. ``result.converged``); combined with finiteness.
    labels : ndarray of shape (N,), int, optional
        Region of each point (e.g. particle id): a fit uses only neighbours of the same region, so that
        near a mask edge or a contact it never mixes two bodies.
    min_points : int
        Fewest valid neighbours (the point included) for a fit; elsewhere the gradient is NaN.

    Returns
    -------
    ndarray of shape (N, 2, 2)
        ``[[du/dx, du/dy], [dv/dx, dv/dy]]``; NaN where the point is invalid or its window too poor.
    """
    X = np.ascontiguousarray(points, dtype=np.float64)
    U = np.ascontiguousarray(displacement, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != 2 or U.shape != X.shape:
        raise ValueError(f"points and displacement must both be (N, 2), got {X.shape} and {U.shape}")
    if not window > 0:
        raise ValueError(f"window={window!r}: must be > 0")
    n = len(X)
    ok = np.isfinite(U).all(1) & np.isfinite(X).all(1)
    if valid is not None:
        ok &= np.asarray(valid, dtype=bool)
    lab = np.zeros(n, np.int64) if labels is None else np.asarray(labels, dtype=np.int64)
    if n == 0:
        return np.empty((0, 2, 2))
    Xf, start, count, order, x0, y0, ncx, ncy = _cells(X, ok, window)
    grad, _ = plane_fit_gradients(
        Xf, np.nan_to_num(U), ok, lab, start, count, order, x0, y0, ncx, ncy, float(window), int(min_points)
    )
    return grad


def _cells(X: np.ndarray, ok: np.ndarray, window: float):
    """The points ``X`` (invalid ones at 0) binned in cells of side ``window`` for the kernels' neighbour
    search: ``(Xf, cell_start, cell_count, order, x0, y0, ncx, ncy)``."""
    Xf = np.where(ok[:, None], X, 0.0)
    x0, y0 = Xf[ok, 0].min(initial=0.0) - window, Xf[ok, 1].min(initial=0.0) - window
    ncx = int((Xf[:, 0].max() - x0) // window) + 2
    ncy = int((Xf[:, 1].max() - y0) // window) + 2
    cid = ((Xf[:, 1] - y0) // window).astype(np.int64) * ncx + ((Xf[:, 0] - x0) // window).astype(np.int64)
    cid = np.clip(cid, 0, ncx * ncy - 1)
    order = np.argsort(cid, kind="stable").astype(np.int64)
    count = np.bincount(cid, minlength=ncx * ncy).astype(np.int64)
    start = np.concatenate([[0], np.cumsum(count)[:-1]]).astype(np.int64)
    return Xf, start, count, order, float(x0), float(y0), ncx, ncy


#: fewest valid points (the point included) in the quadratic fit of `subset_smoothing_correction`
CURVATURE_MIN_POINTS = 10


def local_curvatures(points: np.ndarray, fields: np.ndarray, *, radius: float, valid: np.ndarray | None = None,
                     min_points: int = CURVATURE_MIN_POINTS) -> np.ndarray:
    """Second derivatives of fields sampled at scattered points, by a local quadratic least-squares fit over
    the valid points within ``radius`` of each (:func:`dic.kernels.strain.quadratic_fit_curvatures`).

    Parameters
    ----------
    points : ndarray of shape (N, 2)
    fields : ndarray of shape (N, K) or (N,)
        The fields; NaN rows count as invalid.
    radius : float
        px; on a regular grid of step ``s`` a radius of ``2 s`` takes a point's 12 nearest neighbours.
    valid : ndarray of bool, shape (N,), optional
    min_points : int
        Fewest valid points in a fit (at least 6).

    Returns
    -------
    ndarray of shape (N, K, 3)
        ``f_xx, f_xy, f_yy`` of every field at every point; NaN where invalid or too poorly surrounded.
    """
    X = np.ascontiguousarray(points, dtype=np.float64)
    F = np.asarray(fields, dtype=np.float64)
    F = F.reshape(len(F), -1)
    if X.ndim != 2 or X.shape[1] != 2 or len(F) != len(X):
        raise ValueError(f"points must be (N, 2) and fields (N, K), got {X.shape} and {F.shape}")
    if not radius > 0 or int(min_points) < 6:
        raise ValueError(f"radius={radius!r} must be > 0 and min_points={min_points!r} >= 6")
    ok = np.isfinite(F).all(1) & np.isfinite(X).all(1)
    if valid is not None:
        ok &= np.asarray(valid, dtype=bool).ravel()
    if not ok.any():
        return np.full((len(X), F.shape[1], 3), np.nan)
    Xf, start, count, order, x0, y0, ncx, ncy = _cells(X, ok, float(radius))
    return quadratic_fit_curvatures(Xf, np.ascontiguousarray(np.nan_to_num(F)), ok, start, count, order, x0, y0,
                                    ncx, ncy, float(radius), int(min_points))


def subset_smoothing_correction(
    points: np.ndarray,
    grad: np.ndarray,
    *,
    subset: int,
    radius: float,
    valid: np.ndarray | None = None,
    min_points: int = CURVATURE_MIN_POINTS,
) -> tuple[np.ndarray, np.ndarray]:
    """Subset gradients with the subsets' own smoothing taken out, to the leading order.

    A square subset of ``2h + 1`` px fitted by an affine or quadratic shape reads at its centre not
    ``du/dx`` but ``du/dx + a u_xxx + b u_xyy`` (the ``x^3`` and ``x y^2`` terms of the field project onto
    its ``x`` coefficient, the even terms do not), ``a = sum x^4 / (6 sum x^2)`` and ``b = mean(x^2) / 2``
    over ``x = -h..h`` (``h^2 / 10`` and ``h^2 / 6``): the gradient field seen through the subset's kernel.
    Where the strain grows toward a contact the subsets read it too far into the grain's interior: on the
    mechanical bench's 21 px subsets at 4 px/mm (`bench/bench_compaction_pipeline.py`, κ 0.5, 31 kPa) the
    mean von Mises measure at the points is 8.4e-3 below the exact field's there. The measured field's
    second derivatives (a quadratic least-squares fit of each gradient entry over the valid points within
    ``radius``: :func:`dic.kernels.strain.quadratic_fit_curvatures`) give the correction
    ``du/dx -= a d_xx(du/dx) + b d_yy(du/dx)`` and likewise for the other entries (``x`` and ``y`` swapped
    for the ``y`` derivatives); exact for a cubic field, it removes 65 % of that bias there (8.4e-3 ->
    2.9e-3). Near a grain's edge, where its subsets are cut by the mask, the kernel is not the square's;
    the same coefficients are used.

    Parameters
    ----------
    points : ndarray of shape (N, 2)
        Reference positions, px.
    grad : ndarray of shape (N, 2, 2)
        The subsets' gradients (``[[du/dx, du/dy], [dv/dx, dv/dy]]``); NaN rows count as invalid.
    subset : int
        Subset size, px (odd, as `dic.Settings.subset`).
    radius : float
        Radius of the fit of the second derivatives, px (a few grid steps: at least ~10 points).
    valid : ndarray of bool, shape (N,), optional
        Points that may enter the fits and be corrected (combined with finiteness).
    min_points : int
        Fewest valid points in a fit (at least 6).

    Returns
    -------
    corrected : ndarray of shape (N, 2, 2)
        The corrected gradients; the input's where a point has no fit (too few neighbours, degenerate).
    done : ndarray of bool, shape (N,)
        Points corrected.
    """
    X = np.ascontiguousarray(points, dtype=np.float64)
    G = np.asarray(grad, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != 2 or G.shape != (len(X), 2, 2):
        raise ValueError(f"points must be (N, 2) and grad (N, 2, 2), got {X.shape} and {G.shape}")
    if int(subset) < 3 or int(subset) % 2 == 0:
        raise ValueError(f"subset={subset!r}: must be an odd number of px >= 3")
    if not radius > 0 or int(min_points) < 6:
        raise ValueError(f"radius={radius!r} must be > 0 and min_points={min_points!r} >= 6")
    ok = np.isfinite(G.reshape(len(G), 4)).all(1) & np.isfinite(X).all(1)
    if valid is not None:
        ok &= np.asarray(valid, dtype=bool).ravel()
    out = G.copy()
    done = np.zeros(len(X), dtype=bool)
    if ok.sum() < min_points:
        return out, done
    x = np.arange(-(int(subset) // 2), int(subset) // 2 + 1, dtype=np.float64)
    a = float(np.sum(x**4) / (6.0 * np.sum(x**2)))
    b = float(np.mean(x**2) / 2.0)
    d2 = local_curvatures(X, G.reshape(len(G), 4), radius=radius, valid=ok, min_points=min_points)
    d2 = d2.reshape(len(G), 2, 2, 3)  # [point, component, derivative, (xx, xy, yy)]
    done = ok & np.isfinite(d2).all(axis=(1, 2, 3))
    fix = np.empty_like(G)
    fix[:, :, 0] = a * d2[:, :, 0, 0] + b * d2[:, :, 0, 2]  # d/dx entries: a d_xx + b d_yy
    fix[:, :, 1] = a * d2[:, :, 1, 2] + b * d2[:, :, 1, 0]  # d/dy entries: a d_yy + b d_xx
    out[done] -= fix[done]
    return out, done
