"""Images prepared for correlation: float64 data, finite-pixel map, B-spline coefficients, gradients.

A :class:`Prepared` image is made once per image (or ROI) and reused by every correlation that uses it,
as reference or as deformed image: a sequence prepares each frame once.

Intensities are scaled by a power of two (exact in floating point) so that the largest finite value lies
in [128, 256): every criterion is invariant to an image's contrast, and an image scaled by 1e200 or 1e-200
must neither overflow nor underflow in the sums of squares (it then gives the statuses of the unscaled
image).
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from dic import bspline

__all__ = ["Prepared", "check_image"]


def check_image(name: str, a) -> np.ndarray:
    """Validate a grey image argument; raise TypeError/ValueError naming ``name``."""
    if not isinstance(a, np.ndarray):
        raise TypeError(f"{name} must be a numpy array, got {type(a).__name__}")
    if a.ndim == 3 and a.shape[-1] in (3, 4):
        raise ValueError(f"{name} has {a.shape[-1]} channels (shape {a.shape}); convert it to grey first")
    if a.ndim != 2:
        raise ValueError(f"{name} must be a 2-D grey image, got shape {a.shape}")
    if not (np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)) or a.dtype == bool:
        raise TypeError(f"{name} must hold integers or floats, got dtype {a.dtype}")
    if min(a.shape) < 8:
        raise ValueError(f"{name} is too small ({a.shape})")
    return a


class Prepared:
    """One grey image, ready to be a reference or a deformed image.

    Parameters
    ----------
    image : ndarray of shape (rows, cols)
        Grey values; non-finite pixels are treated as missing (zero-filled for the spline, flagged). An 8-bit
        (or unscaled 16-bit) or float64 image is kept, not copied: it must not change while the Prepared
        image is in use (its checks read it after the spline was made).
    order : int
        B-spline order (3 or 5).
    """

    def __init__(self, image: np.ndarray, order: int):
        image = np.asarray(image)
        self._source = None
        if np.issubdtype(image.dtype, np.integer):  # every pixel finite; the scale from the integers' range
            top = max(abs(int(image.max())), abs(int(image.min()))) if image.size else 0
            shift = 8 - int(np.frexp(float(top))[1]) if top else 0
            if shift == 0 and image.dtype in _SOURCE_DTYPES:
                # the integers are the data's values already (an 8-bit scan): kept as they are, and the float64
                # copy made only if something asks for it (a deformed window seldom does: the spline and the
                # noise maps read the integers; 67 MB less to allocate and fill per 2400-dpi grain and frame)
                self._source = np.ascontiguousarray(image)
                f = None
            else:
                f = scaled(image.astype(np.float64), shift, inplace=True)
            finite = None  # every pixel: the map is made only if something asks for it (:attr:`finite`)
            self.all_finite = True
        else:
            f = np.asarray(image, dtype=np.float64)
            finite = np.isfinite(f)
            self.all_finite = bool(finite.all())
            f = f if self.all_finite else np.where(finite, f, 0.0)
            shift = _normalising_shift(f)
            f = scaled(f, shift, inplace=f is not image)  # into our own copy (a conversion or the NaN fill)
        #: the power of two the image was multiplied by: ``data = image * 2**shift`` (missing pixels 0)
        self.shift = shift
        self._data = f
        self._finite = finite
        self.order = int(order)
        self.shape = image.shape
        self.coef = bspline.coefficients(self.values, self.order)
        self._gradients = None
        self._bad = None

    @property
    def finite(self) -> np.ndarray:
        """bool map of the finite pixels (made on first use for an integer image, where every pixel is: the
        checks read :attr:`all_finite` instead, and an 8 MB map per 2400-dpi window and frame is not made)."""
        if self._finite is None:
            self._finite = np.ones(self.shape, bool)
        return self._finite

    @property
    def data(self) -> np.ndarray:
        """The image as float64, scaled by a power of two into [128, 256), missing pixels 0."""
        if self._data is None:
            self._data = self._source.astype(np.float64)
        return self._data

    @property
    def values(self) -> np.ndarray:
        """:attr:`data`'s values in the cheapest array that holds them: the integer image itself where it
        needs no scaling (uint8 or uint16), else :attr:`data`. Read-only use."""
        return self._source if self._source is not None else self.data

    @property
    def gradients(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Spline value and x/y derivatives at the pixel nodes (computed on first use)."""
        if self._gradients is None:
            self._gradients = bspline.gradients(self.coef, self.order)
        return self._gradients

    @property
    def bad(self) -> np.ndarray:
        """uint8 map of pixels whose interpolation touches a missing pixel; (1, 1) zeros when none."""
        if self._bad is None:
            if self.all_finite:
                self._bad = np.zeros((1, 1), np.uint8)
            else:
                reach = self.order // 2 + 1
                self._bad = ndimage.binary_dilation(~self.finite, iterations=reach).astype(np.uint8)
        return self._bad


#: integer images kept as they are when they need no scaling (the kernels that read them are compiled for these)
_SOURCE_DTYPES = (np.dtype(np.uint8), np.dtype(np.uint16))


def scaled(f: np.ndarray, shift: int, *, inplace: bool = False) -> np.ndarray:
    """``f * 2**shift`` (exact: a power of two; ``inplace``: into ``f``, a float64 array of the caller's own);
    ``f`` itself for ``shift == 0``. np.ldexp is ~50x slower than a product, which is kept to the scales that
    ``2.0 ** shift`` itself represents (a subnormal image needs 2^1074)."""
    if shift == 0:
        return f
    if abs(shift) >= 1000:
        return np.ldexp(f, shift, out=f if inplace else None)
    return np.multiply(f, 2.0 ** shift, out=f if inplace else None)


def _normalising_shift(f: np.ndarray) -> int:
    """The exponent of the power of two that brings ``f``'s largest absolute value into [128, 256) (0 when
    ``f`` is all zero)."""
    top = float(np.max(np.abs(f))) if f.size else 0.0
    if top == 0.0:
        return 0
    return 8 - int(np.frexp(top)[1])  # top = m 2^e, 0.5 <= m < 1
