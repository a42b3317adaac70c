"""A particle's edge band at full resolution: the passes of :func:`tracking.segment._make_particle` that only
matter within a few pixels of the mask's edge, computed in the tiles where the edge runs, in numba.

On a 2400-dpi grain's 8 Mpx window the whole-window numpy/OpenCV passes they replace (a distance transform
for the depth rims, a dilation and three masks for the background, a float32 copy and its negation, a
dilation and four masks for the level's mask) took ~0.12 s a particle, for a band of ~1/30 of its pixels.
Each function returns what those passes returned, bit for bit (``tests/test_segment_fast.py``): the rims'
and the background's pixels are gathered in raster order and reduced by numpy as before, and the grey is
compared in float32, as numpy compared the float32 window with the Python float levels.

Depth: ``cv2.distanceTransform(np.pad(own, 1), cv2.DIST_L2, 3)`` (a = 0.955, b = 1.3693) is, for a 3 x 3
chamfer, the smallest chamfer length ``(max - min) * a + min * b`` of the offsets ``(|dx|, |dy|)`` to a pixel
outside ``own`` (the padding counts as outside, and so, equivalently, does everything beyond it). Its
classes at 1, 2 and 3 px are therefore fixed by the outside pixels within 3 px: class 1 (depth 0.955): a
4-neighbour outside; class 2 (1.3693 or 1.91): a diagonal neighbour or one two steps along an axis; class 3
(2.3243, 2.7386 or 2.865): an offset (2, 1), (2, 2) or (3, 0); class 4: deeper.
"""

from __future__ import annotations

import numba
import numpy as np

from tracking._morphology import kernel_grey, padded, tiles_not_uniform

__all__ = ["BAND_TILE", "EdgeBand", "half_level_data", "mask_at_level", "masked_histogram"]

#: side of the tiles the band is looked for in, px
BAND_TILE = 16
_RING = 3  # the padded mask's ring of outside pixels: the widest reach of a depth class


@numba.njit(cache=True, nogil=True, inline="always")
def _depth_class(mp, a, b):  # pragma: no cover - compiled
    """Depth class (module docstring) of the padded pixel (a, b), which must be inside the mask."""
    if mp[a - 1, b] == 0 or mp[a + 1, b] == 0 or mp[a, b - 1] == 0 or mp[a, b + 1] == 0:
        return 1
    if (mp[a - 1, b - 1] == 0 or mp[a - 1, b + 1] == 0 or mp[a + 1, b - 1] == 0 or mp[a + 1, b + 1] == 0
            or mp[a - 2, b] == 0 or mp[a + 2, b] == 0 or mp[a, b - 2] == 0 or mp[a, b + 2] == 0):
        return 2
    for d in range(-2, 3):
        for e in range(-2, 3):
            if (abs(d) == 2 or abs(e) == 2) and mp[a + d, b + e] == 0:
                return 3
    if mp[a - 3, b] == 0 or mp[a + 3, b] == 0 or mp[a, b - 3] == 0 or mp[a, b + 3] == 0:
        return 3
    return 4


@numba.njit(cache=True, nogil=True, inline="always")
def _grey32(grey, i, j, negate):  # pragma: no cover - compiled
    v = np.float32(grey[i, j])
    return -v if negate else v


@numba.njit(cache=True, nogil=True, inline="always")
def _near_own(mp, a, b, reach):  # pragma: no cover - compiled
    """Whether a pixel of the mask lies within the 5 x 5 ellipse (``reach`` 2: cv2's MORPH_ELLIPSE of 5 x 5,
    whose first and last rows hold only their centre) or the 3 x 3 square (``reach`` 1) around padded (a, b)."""
    for d in range(-reach, reach + 1):
        for e in range(-reach, reach + 1):
            if reach == 2 and abs(d) == 2 and e != 0:
                continue
            if mp[a + d, b + e] != 0:
                return True
    return False


@numba.njit(cache=True, nogil=True)
def _half_level_data(mp, active, grey, negate, threshold, lo, hi, tile, histogram, near, far, hist,
                     bg):  # pragma: no cover - compiled
    # near, far, bg: room for every pixel they may get (arrays are not regrown here: a reassigned array costs
    # numba a reference count on every pass of the loop); returns how many each got
    h, w = grey.shape
    nc = active.shape[1]
    n_near = n_far = 0
    # the background: a histogram of integer grey (lo <= grey < hi is the float32 test g < threshold, exactly),
    # else the values of g; taken from runs of pixels (a run per row of a tile or of outside tiles)
    n_bg = 0
    run = np.empty(tile, dtype=np.int64)  # columns of the background pixels of an edge tile's row
    for i in range(h):
        tr = i // tile
        a = i + _RING
        tc = 0
        while tc < nc:
            j0 = tc * tile
            if not active[tr, tc]:
                if mp[a, j0 + _RING] != 0:  # inside, deeper than every rim: neither rim nor background
                    tc += 1
                    continue
                end = tc + 1  # a run of tiles outside, farther than 3 px from the mask: all background
                while end < nc and not active[tr, end] and mp[a, end * tile + _RING] == 0:
                    end += 1
                j1 = min(end * tile, w)
                tc = end
                n_run = -1  # every column of j0..j1
            else:
                j1 = min(j0 + tile, w)
                tc += 1
                n_run = 0
                for j in range(j0, j1):
                    b = j + _RING
                    if mp[a, b] != 0:
                        k = _depth_class(mp, a, b)
                        if k == 2 or k == 3:
                            v = np.float64(_grey32(grey, i, j, negate))
                            if k == 2:
                                near[n_near] = v
                                n_near += 1
                            else:
                                far[n_far] = v
                                n_far += 1
                    elif not _near_own(mp, a, b, 2):
                        run[n_run] = j
                        n_run += 1
                if n_run == 0:
                    continue
            count = j1 - j0 if n_run < 0 else n_run
            if histogram:
                for q in range(count):
                    j = j0 + q if n_run < 0 else run[q]
                    v = np.int64(grey[i, j])
                    if v >= lo and v < hi:
                        hist[v] += 1
            else:
                for q in range(count):
                    j = j0 + q if n_run < 0 else run[q]
                    g = np.float32(grey[i, j])
                    if negate:
                        g = -g
                    if g < threshold:
                        bg[n_bg] = np.float64(g)
                        n_bg += 1
    return n_near, n_far, n_bg


@numba.njit(cache=True, nogil=True)
def _mask_at_level(mp, active, own, grey, negate, level, threshold, tile):  # pragma: no cover - compiled
    h, w = own.shape
    out = own.copy()
    ring = level < threshold
    for tr in range(active.shape[0]):
        for tc in range(active.shape[1]):
            if not active[tr, tc]:
                continue
            for i in range(tr * tile, min(tr * tile + tile, h)):
                a = i + _RING
                for j in range(tc * tile, min(tc * tile + tile, w)):
                    b = j + _RING
                    if mp[a, b] != 0:
                        if _depth_class(mp, a, b) <= 2 and _grey32(grey, i, j, negate) <= level:
                            out[i, j] = 0
                    elif ring and _near_own(mp, a, b, 1):
                        g = _grey32(grey, i, j, negate)
                        if g > level and g < threshold:
                            out[i, j] = 1
    return out


class EdgeBand:
    """A mask's padded copy (a ring of ``_RING`` outside pixels) and the tiles of ``BAND_TILE`` px where its
    edge runs (grown by the ring, the mask is not one value there), shared by the passes over one window."""

    def __init__(self, own: np.ndarray):
        own = np.ascontiguousarray(own, dtype=bool)
        if own.ndim != 2:
            raise ValueError(f"mask of shape {own.shape}: must be 2-D")
        self.own = own
        self.mp = padded(own.view(np.uint8), _RING)
        # grown by the ring: the padded rows i0 .. i1 + 2 ring - 1 of the window's rows i0 .. i1 - 1
        self.active = tiles_not_uniform(self.mp, own.shape[0], own.shape[1], BAND_TILE, 0, 2 * _RING)

    @classmethod
    def of(cls, own) -> EdgeBand:
        """``own`` itself if it is an EdgeBand, else the EdgeBand of the mask ``own``."""
        return own if isinstance(own, cls) else cls(own)

    def _grey(self, grey: np.ndarray) -> np.ndarray:
        grey = np.asarray(grey)
        if grey.shape != self.own.shape:
            raise ValueError(f"mask {self.own.shape} and grey {grey.shape}: one 2-D shape")
        return kernel_grey(grey)


def half_level_data(own, grey: np.ndarray, sign: float, threshold: float):
    """What :func:`tracking.segment._half_level` reads of the window (``own``: the mask or its
    :class:`EdgeBand`), in the bright-particle convention (``g = sign * float32(grey)``): the grey of the
    mask's pixels of depth class 2 and of class 3, each in raster order (float64), and the background's
    pixels (outside the mask dilated by cv2's 5 x 5 ellipse, ``g < threshold`` in float32) as a histogram of
    ``grey`` for uint8/uint16 windows, else as their ``g`` in raster order: ``(near, far, histogram or None,
    values or None)``."""
    band = EdgeBand.of(own)
    grey = band._grey(grey)
    integer = grey.dtype in (np.uint8, np.uint16)
    n_bins = 256 if grey.dtype == np.uint8 else 65536
    thr = np.float32(threshold)
    # for integer grey v (exact in float32): v < thr, or -v < thr, as a range of integers
    lo, hi = (0, int(np.ceil(float(thr)))) if sign > 0 else (int(np.floor(-float(thr))) + 1, n_bins)
    rim = int(band.active.sum()) * BAND_TILE * BAND_TILE  # the rims lie in the edge tiles
    near, far = np.empty(rim), np.empty(rim)
    hist = np.zeros(n_bins if integer else 1, dtype=np.int64)
    bg = np.empty(1 if integer else band.own.size - int(np.count_nonzero(band.own)))
    n_near, n_far, n_bg = _half_level_data(band.mp, band.active, grey, bool(sign < 0), thr, lo, hi, BAND_TILE,
                                           integer, near, far, hist, bg)
    return near[:n_near], far[:n_far], (hist if integer else None), (None if integer else bg[:n_bg])


def mask_at_level(own, grey: np.ndarray, sign: float, level: float, threshold: float) -> np.ndarray:
    """``own`` (the mask or its :class:`EdgeBand`) without its pixels of depth class 1-2 whose
    ``g = sign * float32(grey)`` is at most ``level``, and, when ``level < threshold``, with the pixels
    outside it next to it (3 x 3) whose ``g`` lies strictly between ``level`` and ``threshold`` (float32
    comparisons): :func:`tracking.segment._mask_at_level` before its holes are filled."""
    band = EdgeBand.of(own)
    grey = band._grey(grey)
    out = _mask_at_level(band.mp, band.active, band.own.view(np.uint8), grey, bool(sign < 0), np.float32(level),
                         np.float32(threshold), BAND_TILE)
    return out.view(bool)


@numba.njit(cache=True, nogil=True)
def _masked_histogram(grey, where, n_bins):  # pragma: no cover - compiled
    hist = np.zeros(n_bins, dtype=np.int64)
    h, w = grey.shape
    for i in range(h):
        for j in range(w):
            hist[np.int64(grey[i, j])] += where[i, j]
    return hist


def masked_histogram(grey: np.ndarray, where: np.ndarray) -> np.ndarray:
    """``np.bincount(grey[where], minlength=256 or 65536)`` of a uint8/uint16 window in one pass, without
    gathering the pixels (25 ms on a 2400-dpi grain's window, 8 ms here)."""
    grey = np.asarray(grey)
    if grey.dtype not in (np.uint8, np.uint16) or np.shape(where) != grey.shape:
        raise ValueError(f"grey {grey.dtype} {grey.shape} and where {np.shape(where)}: uint8/uint16, one shape")
    w = np.ascontiguousarray(where, dtype=bool).view(np.uint8)
    return _masked_histogram(grey, w, 256 if grey.dtype == np.uint8 else 65536)
