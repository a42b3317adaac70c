"""B-spline prefiltering: interpolation coefficients computed once per image (or ROI), never per point."""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from dic.kernels.bspline import PAD
from dic.kernels.nodes import node_gradients
from dic.kernels.prefilter import spline_coefficients, spline_coefficients_serial

__all__ = ["coefficients", "gradients", "PAD"]


def coefficients(image: np.ndarray, order: int) -> np.ndarray:
    """B-spline coefficients of ``image`` for interpolation of ``order`` (3 or 5), padded by :data:`PAD`.

    The image is extended by mirror symmetry (about the edge pixels' centres) before filtering, so
    coefficient ``[i + PAD, j + PAD]`` belongs to pixel ``[i, j]``. Non-finite pixels must be replaced before
    calling (the recursive filter would spread them along their row and column).

    The filter is :func:`dic.kernels.prefilter.spline_coefficients` (parallel; scipy's ``spline_filter`` runs
    on one thread and was the largest cost of preparing a particle's ROI), which agrees with
    :func:`coefficients_reference` to ~1e-13.

    Returns
    -------
    ndarray of shape (rows + 2 PAD, cols + 2 PAD), float64, C-contiguous
    """
    img = np.asarray(image)
    if img.dtype not in _KERNEL_DTYPES:
        img = img.astype(np.float64)
    kernel = spline_coefficients if img.size >= _PARALLEL_FROM else spline_coefficients_serial
    return kernel(np.ascontiguousarray(img), _POLES[int(order)], PAD)


def coefficients_reference(image: np.ndarray, order: int) -> np.ndarray:
    """The same by ``scipy.ndimage.spline_filter`` (single-threaded; kept as the kernel's check)."""
    padded = np.pad(np.asarray(image, dtype=np.float64), PAD, mode="reflect")
    return np.ascontiguousarray(ndimage.spline_filter(padded, order=order, mode="mirror", output=np.float64))


#: poles of the B-spline prefilters (scipy's ``ni_splines.c``)
_POLES = {
    3: np.array([np.sqrt(3.0) - 2.0]),
    5: np.array([-0.430575347099973791851434783493520110, -0.043096288203264653822712376822550182]),
}
#: images of at least this many pixels are filtered on the numba thread pool
_PARALLEL_FROM = 1 << 16
#: image dtypes the prefilter kernel reads directly (others are converted to float64 first)
_KERNEL_DTYPES = (np.dtype(np.float64), np.dtype(np.float32), np.dtype(np.uint8), np.dtype(np.uint16))


#: derivative of the centred B-spline at the integer offsets -2..2 (cubic and quintic)
_DERIV = {3: np.array([0.0, -0.5, 0.0, 0.5, 0.0]), 5: np.array([-5.0, -50.0, 0.0, 50.0, 5.0]) / 120.0}
#: the centred B-spline at the integer offsets -2..2
_VALUE = {3: np.array([0.0, 1.0, 4.0, 1.0, 0.0]) / 6.0, 5: np.array([1.0, 26.0, 66.0, 26.0, 1.0]) / 120.0}


def gradients(coef: np.ndarray, order: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Spline value and x/y derivatives at every pixel node, from padded coefficients
    (:func:`dic.kernels.nodes.node_gradients`, parallel).

    Returns
    -------
    f, fx, fy : ndarray of shape (rows, cols), float64
    """
    lo, hi = (1, 4) if order == 3 else (0, 5)
    return node_gradients(np.ascontiguousarray(coef, dtype=np.float64), _VALUE[order], _DERIV[order], lo, hi)


def gradients_reference(coef: np.ndarray, order: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The same by ``scipy.ndimage.correlate1d`` (single-threaded; kept as the kernel's check)."""
    # correlate1d computes out[i] = sum_k w[k] c[i + k - 2]; the spline's derivative at node i is
    # sum_k c[i + k] beta'(-k), which is the _DERIV kernel read in this orientation.
    d, v = _DERIV[order], _VALUE[order]
    inner = (slice(PAD, -PAD), slice(PAD, -PAD))
    vy = ndimage.correlate1d(coef, v, axis=0, mode="nearest")
    f = ndimage.correlate1d(vy, v, axis=1, mode="nearest")[inner]
    fx = ndimage.correlate1d(vy, d, axis=1, mode="nearest")[inner]
    vx = ndimage.correlate1d(coef, v, axis=1, mode="nearest")
    fy = ndimage.correlate1d(vx, d, axis=0, mode="nearest")[inner]
    return np.ascontiguousarray(f), np.ascontiguousarray(fx), np.ascontiguousarray(fy)
