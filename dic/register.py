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
from dic.image import Prepared, check_image, scaled
from dic.kernels.icgn import IcgnOptions, Images, icgn
from dic.status import Status

__all__ = ["Registration", "WindowReference", "register_prepared", "register_window"]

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


#: :func:`_subsample` keeps whole rows when at least this many remain
MIN_ROWS = 32


def _subsample(mask: np.ndarray, max_pixels: int | None) -> np.ndarray:
    """``mask`` thinned to every k-th row that holds a True pixel (the rows whole), at most ``max_pixels``
    pixels: the IC-GN kernel skips a row without a valid pixel (:func:`dic.kernels.icgn._row_any`), so the
    cost of an iteration follows the pixels kept (a thinning within the rows still interpolated every pixel
    of the subset's square: 20x the work on a 2400-dpi grain's 1024 px window). Where fewer than
    :data:`MIN_ROWS` rows would remain, every k-th True pixel in raster order instead."""
    if not max_pixels:
        return mask
    counts = mask.sum(axis=1)
    if int(counts.sum()) <= max_pixels:
        return mask
    rows = np.flatnonzero(counts)
    k = max(1, int(counts.sum()) // int(max_pixels))
    while k < len(rows) and int(counts[rows[::k]].sum()) > max_pixels:
        k += 1
    out = np.zeros(mask.shape, bool)
    keep = rows[::k]
    if int(counts[keep].sum()) <= max_pixels and len(keep) >= MIN_ROWS:
        out[keep] = mask[keep]
        return out
    # too few rows would be left to pin the warp across them: every k-th pixel in raster order
    flat = np.flatnonzero(mask)
    out.ravel()[flat[:: int(np.ceil(len(flat) / max_pixels))]] = True
    return out


def _inside(warp: np.ndarray, xx: np.ndarray, yy: np.ndarray, shape, edge: float) -> np.ndarray:
    """Whether ``warp`` sends the reference pixels ``(xx, yy)`` at least ``edge`` px inside a deformed window of
    ``shape``: the kernel stops a subset at its first pixel out of the image, so pixels that leave the window
    under the start warp (a particle cut by the frame, a window that was moved to stay inside it) are not
    offered to it."""
    h, w = shape
    qx = warp[0, 0] * xx + warp[0, 1] * yy + warp[0, 2]
    qy = warp[1, 0] * xx + warp[1, 1] * yy + warp[1, 2]
    return (qx >= edge) & (qy >= edge) & (qx <= w - 1 - edge) & (qy <= h - 1 - edge)


class WindowReference:
    """The reference side of :func:`register_window`, prepared once and reused for every deformed window.

    Tracking registers each particle's reference window in every frame: its B-spline node values and
    gradients, its mask and the subsample the kernel uses do not change from frame to frame, so they are
    made once here, and each frame pays only the deformed window's prefilter and the IC-GN.

    Parameters
    ----------
    reference : ndarray of shape (H, W)
        Grey window (any real dtype).
    mask : ndarray of bool, shape (H, W)
        Reference pixels that belong to the body.
    center : (float, float)
        Reference-window point the subset is centred on (see :func:`register_window`).
    order : int
        B-spline order (3 or 5).
    compact : bool
        For callers that keep many references at once (tracking: ~100 particles of up to 1 Mpx each, for the
        whole run): the gradients are kept in float32 (rounded to float32's 6e-8 relative resolution, far
        below any image's noise; handed to the kernel in float64) and the node values are not kept (an
        interpolating spline's node values are the pixels: they are taken from ``reference``, which is kept
        by reference, not copied, and must not change), 8 bytes a pixel instead of 24 (plus, for each
        ``max_pixels`` that :meth:`subset` is asked for, a uint8 thinned mask and its pixels' int32
        coordinates). False keeps the float64 values exactly.
    """

    def __init__(self, reference: np.ndarray, mask: np.ndarray, center, *, order: int = 3, compact: bool = False):
        reference = check_image("reference", reference)
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != reference.shape:
            raise ValueError(f"mask has shape {mask.shape}, reference has {reference.shape}: they must match")
        rows, cols = reference.shape
        cx, cy = (int(round(float(v))) for v in center)
        if not (0 <= cx < cols and 0 <= cy < rows):
            raise ValueError(f"center {tuple(center)} lies outside the reference window of shape {reference.shape}")
        prepared = Prepared(reference, order)
        f, fx, fy = prepared.gradients
        self._image = None
        if compact:
            fx, fy = (np.ascontiguousarray(a, dtype=np.float32) for a in (fx, fy))
            if prepared.all_finite:  # the node values of an interpolating spline are the (scaled) pixels
                self._image, f = reference, None
                self._shift = prepared.shift  # data = reference * 2**shift
            else:
                f = np.ascontiguousarray(f, dtype=np.float32)
        self._nodes = (f, fx, fy)
        self.mask = mask.astype(bool) if prepared.all_finite else mask & prepared.finite
        self.shape = reference.shape
        self.order = int(order)
        self.center = (cx, cy)
        r, c = np.flatnonzero(self.mask.any(1)), np.flatnonzero(self.mask.any(0))
        #: corners (x, y) of the mask's bounding box (None: empty mask)
        self.corners = (None if len(r) == 0 else
                        np.array([[c[0], r[0]], [c[-1], r[0]], [c[0], r[-1]], [c[-1], r[-1]]], dtype=np.float64))
        self._uses: dict = {}  # max_pixels -> (uint8 thinned mask, its pixels' x, y)

    def nodes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Node values and x/y derivatives of the reference's B-spline, float64."""
        f, fx, fy = self._nodes
        if f is None:
            f = np.asarray(self._image, dtype=np.float64)
            f = scaled(f, self._shift, inplace=f is not self._image)  # into the conversion's copy when one was made
        return tuple(a if a.dtype == np.float64 else a.astype(np.float64) for a in (f, fx, fy))

    def subset(self, warp0: np.ndarray, shape, edge: float, max_pixels: int | None):
        """``(uint8 mask, pixels, half)`` of the kernel's subset for a start ``warp0`` onto a deformed window of
        ``shape``: the mask thinned to at most ``max_pixels`` (made once per ``max_pixels``), less the pixels
        that ``warp0`` sends within ``edge`` px of the deformed window's border (checked on the thinned
        pixels only: a particle whose window fills its reference window loses a thin border band in every
        frame, and a check over the whole window cost more than the registration)."""
        if max_pixels not in self._uses:
            use = _subsample(self.mask, max_pixels)
            yy, xx = np.nonzero(use)
            self._uses[max_pixels] = (use.astype(np.uint8), xx.astype(np.int32), yy.astype(np.int32))
        use, xx, yy = self._uses[max_pixels]
        if len(xx) and not _inside(warp0, self.corners[:, 0], self.corners[:, 1], shape, edge).all():
            ok = _inside(warp0, xx, yy, shape, edge)
            if not ok.all():
                xx, yy = xx[ok], yy[ok]
                use = np.zeros_like(use)
                use[yy.astype(np.intp), xx.astype(np.intp)] = 1
        if len(xx) == 0:
            return use, 0, 0
        cx, cy = self.center
        half = int(max(3, np.abs(xx - cx).max(), np.abs(yy - cy).max()))
        return use, len(xx), half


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
        Pixels of the thinned mask that ``warp0`` sends within this many px of the deformed window's border are
        left out.
    order : int
        B-spline order (3 or 5).

    Returns
    -------
    Registration

    See Also
    --------
    WindowReference, register_prepared : the reference prepared once for many deformed windows.
    """
    return register_prepared(WindowReference(reference, mask, center, order=order), deformed, warp0,
                             max_iterations=max_iterations, tolerance=tolerance, max_pixels=max_pixels, edge=edge)


def register_prepared(
    reference: WindowReference,
    deformed: np.ndarray,
    warp0: np.ndarray,
    *,
    max_iterations: int = 40,
    tolerance: float = 1e-4,
    max_pixels: int | None = 200_000,
    edge: float = 4.0,
) -> Registration:
    """:func:`register_window` from a :class:`WindowReference` (its mask, centre and order); the same result.

    Returns
    -------
    Registration
    """
    if not isinstance(reference, WindowReference):
        raise TypeError(f"reference must be a WindowReference, got {type(reference).__name__}")
    deformed = check_image("deformed", deformed)
    W0 = np.asarray(warp0, dtype=np.float64)
    if W0.shape != (2, 3) or not np.all(np.isfinite(W0)):
        raise ValueError(f"warp0 must be a finite (2, 3) matrix, got {W0!r}")
    order = reference.order
    use, n_pixels, half = reference.subset(W0, deformed.shape, edge, max_pixels)
    nan = np.full((2, 3), np.nan)
    if n_pixels == 0:
        return Registration(nan, float("nan"), 0, Status.TOO_FEW_VALID, 0)
    def_p = Prepared(deformed, order)
    images = Images(*reference.nodes(), use, def_p.coef, def_p.bad)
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
    cx, cy = reference.center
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
