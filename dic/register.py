"""Registration of one large masked window (a whole particle) through the engine's IC-GN kernel.

Tracking finishes each particle's motion with one subset that is the particle itself: the reference
window's masked pixels (at most ``max_pixels`` of them, a regular subsample) warped by an affine map
onto the deformed window. This module is that call: the same kernel as every DIC point
(:func:`dic.kernels.icgn.icgn`, ZNSSD, inverse-compositional Gauss-Newton), the same B-spline prefilter
and gradients (:mod:`dic.bspline` through :class:`dic.image.Prepared`), only the subset is square around
the given centre and as large as the mask. The kernel reads the subset in place, so its workspace does not
grow with the window (a 2400-dpi grain is a subset of millions of pixels).

Warps are 2 x 3 matrices ``W = [A | b]`` mapping reference-window pixels ``(x, y)`` to deformed-window
pixels (the two windows may have different origins and sizes).

The uniqueness checks of :func:`dic.correlate` (:mod:`dic.uniqueness`) are not applied here, by design:
``AMBIGUOUS`` and ``REPEATED`` guard a subset of a few speckles against a look-alike inside an FFT search
region, while this subset holds the whole particle (thousands of speckles) and starts from tracking's own
pyramid registration and rotation search, with its translation bounded by the kernel (``max_shift``);
``HIGH_RESIDUAL`` would reject correct registrations, since one affine map of a whole soft particle
leaves a misfit far beyond the noise (tracking accepts a ZNCC of 0.6); ``ONE_SIDED`` concerns the
gradient terms of a subset textured on one side, and tracking takes from this fit the particle's pose,
which the translation and rotation of a body-sized subset pin. The DIC points inside each particle go
through :func:`dic.correlate`, checks included.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dic.correlate import _scale
from dic.image import Prepared, check_image
from dic.kernels.icgn import IcgnOptions, Images, icgn
from dic.status import Status

__all__ = ["Registration", "register_window"]

#: the kernel's condition-number limit for a whole-window subset (the normalised Hessian of a textured
#: particle is far below it; a textureless one is not)
MAX_CONDITION = 1e8


@dataclass(frozen=True)
class Registration:
    """Outcome of :func:`register_window`.

    Attributes
    ----------
    warp : ndarray of shape (2, 3)
        Reference-window pixel -> deformed-window pixel (NaN unless ``status`` is CONVERGED).
    zncc : float
        Zero-normalised cross-correlation at the last warp evaluated.
    iterations : int
    status : Status
    n_pixels : int
        Reference pixels the subset used.
    """

    warp: np.ndarray
    zncc: float
    iterations: int
    status: Status
    n_pixels: int

    @property
    def converged(self) -> bool:
        return self.status == Status.CONVERGED


def _subsample(mask: np.ndarray, max_pixels: int | None) -> np.ndarray:
    """``mask`` thinned to every k-th True pixel in raster order, at most ``max_pixels`` of them."""
    if not max_pixels or int(mask.sum()) <= max_pixels:
        return mask
    flat = np.flatnonzero(mask)
    out = np.zeros(mask.size, bool)
    out[flat[:: int(np.ceil(len(flat) / max_pixels))]] = True
    return out.reshape(mask.shape)


def _inside_after(warp: np.ndarray, mask: np.ndarray, shape, edge: float) -> np.ndarray:
    """``mask`` without the pixels that ``warp`` sends within ``edge`` px of the deformed window's border (or
    beyond): the kernel stops a subset at its first pixel out of the image, so pixels that leave the window
    under the start warp (a particle cut by the frame, a window that was moved to stay inside it) are not
    offered to it."""
    h, w = shape

    def inside(xx, yy):
        qx = warp[0, 0] * xx + warp[0, 1] * yy + warp[0, 2]
        qy = warp[1, 0] * xx + warp[1, 1] * yy + warp[1, 2]
        return (qx >= edge) & (qy >= edge) & (qx <= w - 1 - edge) & (qy <= h - 1 - edge)

    rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
    if len(rows) == 0:
        return mask
    corners = np.array([[cols[0], rows[0]], [cols[-1], rows[0]], [cols[0], rows[-1]], [cols[-1], rows[-1]]], float)
    if inside(corners[:, 0], corners[:, 1]).all():  # the mask's bounding box stays inside: so does the mask
        return mask
    yy, xx = np.nonzero(mask)
    ok = inside(xx, yy)
    out = np.zeros_like(mask)
    out[yy[ok], xx[ok]] = True
    return out


def register_window(
    reference: np.ndarray,
    deformed: np.ndarray,
    mask: np.ndarray,
    warp0: np.ndarray,
    center,
    *,
    max_iterations: int = 40,
    tolerance: float = 1e-4,
    max_pixels: int | None = 200_000,
    edge: float = 4.0,
    order: int = 3,
) -> Registration:
    """Refine the affine warp ``warp0`` so that ``deformed(W(x)) ~ a reference(x) + b`` over ``mask``.

    Parameters
    ----------
    reference, deformed : ndarray of shape (H, W) and (H', W')
        Grey windows (any real dtype; converted to float64 here).
    mask : ndarray of bool, shape (H, W)
        Reference pixels that belong to the body.
    warp0 : ndarray of shape (2, 3)
        Starting warp, reference-window pixel -> deformed-window pixel.
    center : (float, float)
        Reference-window point the subset is centred on (the particle's centroid): the pixel nearest it is
        the subset centre, and the subset reaches the farthest mask pixel.
    max_iterations : int
        Gauss-Newton iterations before ``MAX_ITERATIONS``.
    tolerance : float
        Convergence: the largest motion an increment causes on the subset's border, px.
    max_pixels : int or None
        Use at most this many mask pixels (a regular subsample in raster order); None: all.
    edge : float
        Mask pixels that ``warp0`` sends within this many px of the deformed window's border are left out.
    order : int
        B-spline order (3 or 5).

    Returns
    -------
    Registration
    """
    reference = check_image("reference", reference)
    deformed = check_image("deformed", deformed)
    mask = np.asarray(mask, dtype=bool)
    if mask.shape != reference.shape:
        raise ValueError(f"mask has shape {mask.shape}, reference has {reference.shape}: they must match")
    W0 = np.asarray(warp0, dtype=np.float64)
    if W0.shape != (2, 3) or not np.all(np.isfinite(W0)):
        raise ValueError(f"warp0 must be a finite (2, 3) matrix, got {W0!r}")
    rows, cols = reference.shape
    cx, cy = (int(round(float(v))) for v in center)
    if not (0 <= cx < cols and 0 <= cy < rows):
        raise ValueError(f"center {tuple(center)} lies outside the reference window of shape {reference.shape}")
    ref_p, def_p = Prepared(reference, order), Prepared(deformed, order)
    use = _subsample(_inside_after(W0, mask & ref_p.finite, deformed.shape, edge), max_pixels)
    n_pixels = int(use.sum())
    nan = np.full((2, 3), np.nan)
    if n_pixels == 0:
        return Registration(nan, float("nan"), 0, Status.TOO_FEW_VALID, 0)
    yy, xx = np.nonzero(use)
    half = int(max(3, np.abs(xx - cx).max(), np.abs(yy - cy).max()))
    images = Images(*ref_p.gradients, use.astype(np.uint8), def_p.coef, def_p.bad)
    opts = IcgnOptions.make(
        half=half,
        order=order,
        max_iterations=max_iterations,
        tolerance=tolerance / half,
        min_valid=24,
        max_condition=MAX_CONDITION,
        max_shift=1.0,
        min_zncc=-1.0,
    )
    # the start as the kernel's affine parameters about the subset centre c: x = c + (u, v) + (I + G)(X - c)
    A, b = W0[:, :2], W0[:, 2]
    c = np.array([cx, cy], dtype=np.float64)
    u = A @ c + b - c
    p_px = np.array([[u[0], A[0, 0] - 1.0, A[0, 1], u[1], A[1, 0], A[1, 1] - 1.0]])
    scale = _scale(6, half)
    p, status, zncc, iterations = icgn(images, np.array([[cx, cy]], dtype=np.int64), p_px * scale, opts)
    st = Status(int(status[0]))
    if st != Status.CONVERGED:
        return Registration(nan, float(zncc[0]), int(iterations[0]), st, n_pixels)
    q = p[0] / scale
    A = np.array([[1.0 + q[1], q[2]], [q[4], 1.0 + q[5]]])
    warp = np.column_stack([A, c + np.array([q[0], q[3]]) - A @ c])
    return Registration(warp, float(zncc[0]), int(iterations[0]), st, n_pixels)
