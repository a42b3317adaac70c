"""Integer-displacement initialisation: masked ZNCC over a search window, by batched FFT.

For each point the reference subset ``t`` (mask ``m``, ``n = sum m`` pixels) is correlated with a window of
the deformed image around the starting guess. With ``t~ = m (t - mean_m t)`` the zero-normalised
cross-correlation at shift ``s`` is (Padfield's masked NCC)::

    zncc(s) = sum t~ w(. + s) / ( |t~| sqrt( sum m w^2(. + s) - (sum m w(. + s))^2 / n ) )

All three sums are cross-correlations of the batch with the windows, done as real FFTs of a fixed size
whose plans are made once (pyfftw when installed, else scipy.fft) and reused for every batch. For fully
valid subsets the two mask sums are box sums, computed from cumulative sums instead.

References
----------
D. Padfield, "Masked object registration in the Fourier domain", IEEE Trans. Image Process. 21 (2012)
2706, doi:10.1109/TIP.2011.2181402.
"""

from __future__ import annotations

import logging
import os

import numpy as np
import scipy.fft

log = logging.getLogger(__name__)

try:  # pragma: no cover - exercised where pyfftw is installed
    import pyfftw
    import pyfftw.builders

    pyfftw.interfaces.cache.enable()
    HAVE_PYFFTW = True
except ImportError:  # pragma: no cover
    HAVE_PYFFTW = False

#: points per FFT batch
BATCH = 128

_PLANS: dict = {}


def _fast_size(n: int) -> int:
    """The smallest even size >= n with small prime factors (FFTW's real transforms of odd sizes are an
    order of magnitude slower: 45 takes 20 times as long as 48)."""
    size = int(scipy.fft.next_fast_len(int(n), real=True))
    while size % 2:
        size = int(scipy.fft.next_fast_len(size + 1, real=True))
    return size


def _plans(batch: int, size: int, threads: int):
    """Forward and inverse real 2-D FFT plans over axes (1, 2) of a ``(batch, size, size)`` array."""
    key = (batch, size, threads, HAVE_PYFFTW)
    if key not in _PLANS:
        if HAVE_PYFFTW:
            a = pyfftw.empty_aligned((batch, size, size), dtype="float64")
            fwd = pyfftw.builders.rfft2(a, axes=(1, 2), threads=threads, planner_effort="FFTW_ESTIMATE")
            spec = pyfftw.empty_aligned((batch, size, size // 2 + 1), dtype="complex128")
            inv = pyfftw.builders.irfft2(
                spec, s=(size, size), axes=(1, 2), threads=threads, planner_effort="FFTW_ESTIMATE"
            )

            def forward(x):
                return fwd(x).copy()

            def inverse(X):
                return inv(X).copy()

        else:

            def forward(x):
                return scipy.fft.rfft2(x, axes=(1, 2), workers=threads)

            def inverse(X):
                return scipy.fft.irfft2(X, s=(size, size), axes=(1, 2), workers=threads)

        _PLANS[key] = (forward, inverse)
    return _PLANS[key]


def _box_sums(w: np.ndarray, side: int, nshift: int) -> np.ndarray:
    """``out[b, sy, sx] = sum of w[b, sy:sy+side, sx:sx+side]`` for shifts ``0 <= s < nshift``."""
    c = np.zeros((w.shape[0], w.shape[1] + 1, w.shape[2] + 1))
    c[:, 1:, 1:] = w.cumsum(1).cumsum(2)
    a = np.arange(nshift)
    return (
        c[:, a[:, None] + side, a[None, :] + side]
        - c[:, a[:, None], a[None, :] + side]
        - c[:, a[:, None] + side, a[None, :]]
        + c[:, a[:, None], a[None, :]]
    )


def _subpixel(z: np.ndarray, iy: np.ndarray, ix: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Parabolic peak offsets along each axis around integer maxima (0 at the border of the map), and how
    much higher than the integer maximum the parabolic maximum lies (the two axes' gains summed)."""
    b = np.arange(len(iy))
    ny, nx = z.shape[1:]
    off = []
    gain = np.zeros(len(iy))
    for axis, idx, n in ((0, iy, ny), (1, ix, nx)):
        inside = (idx > 0) & (idx < n - 1)
        lo = np.where(inside, idx - 1, idx)
        hi = np.where(inside, idx + 1, idx)
        if axis == 0:
            zm, z0, zp = z[b, lo, ix], z[b, iy, ix], z[b, hi, ix]
        else:
            zm, z0, zp = z[b, iy, lo], z[b, iy, ix], z[b, iy, hi]
        with np.errstate(invalid="ignore"):
            den = zm - 2 * z0 + zp
            use = inside & (den < 0) & np.isfinite(den)
            d = np.where(use, 0.5 * (zm - zp) / np.where(use, den, -1.0), 0.0)
            gain += np.where(use, -((zm - zp) ** 2) / (8.0 * np.where(use, den, -1.0)), 0.0)
        off.append(np.clip(d, -0.5, 0.5))
    return off[0], off[1], gain


def integer_search(
    reference: np.ndarray,
    deformed: np.ndarray,
    centers: np.ndarray,
    starts: np.ndarray,
    *,
    half: int,
    radius: int,
    ref_valid: np.ndarray,
    threads: int | None = None,
    exclude: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Best displacement of every subset within ``radius`` px of its start.

    Parameters
    ----------
    reference, deformed : ndarray of shape (rows, cols) and (drows, dcols), any real dtype
        Sharing pixel coordinates (the deformed image may be larger or smaller); only the subsets and windows
        searched are gathered (and converted to float64).
    centers : ndarray of shape (N, 2), int
        Subset centres ``(x, y)``.
    starts : ndarray of shape (N, 2), float
        Displacement guesses ``(u, v)``; the search window is centred on their rounded values.
    half : int
        Subset half-width.
    radius : int
        Search half-width in pixels.
    ref_valid : ndarray of shape (rows, cols), bool
        Pixels that may enter a subset.
    exclude : ndarray of shape (N,), optional
        Displacements within this distance (px) of the rounded start are left out: with the reference as
        the deformed image and a zero start, the peak is the best *other* place the subset matches (its
        texture's repeat within the search region), and ``peak`` is then the ZNCC at the parabolic
        sub-pixel maximum rather than at the integer one.

    Returns
    -------
    displacement : ndarray of shape (N, 2)
        ``(u, v)`` at the ZNCC peak, with a parabolic sub-pixel estimate; NaN where no valid peak.
    peak : ndarray of shape (N,)
        ZNCC at the integer peak (NaN where none).
    """
    rows, cols = reference.shape
    drows, dcols = deformed.shape
    side = 2 * half + 1
    nwin = side + 2 * radius
    size = _fast_size(nwin)
    threads = threads or os.cpu_count() or 1
    n = len(centers)
    out = np.full((n, 2), np.nan)
    peak = np.full(n, np.nan)
    if n == 0:
        return out, peak
    nwin_r = min(nwin, drows)
    nwin_c = min(nwin, dcols)
    batch = min(BATCH, 1 << max(3, int(np.ceil(np.log2(n)))))  # a few points need no plan for 128
    forward, inverse = _plans(batch, size, threads)
    # every gather below indexes with broadcast offsets
    oy, ox = np.mgrid[0:side, 0:side]
    wy, wx = np.mgrid[0:nwin_r, 0:nwin_c]
    for b0 in range(0, n, batch):
        b1 = min(n, b0 + batch)
        nb = b1 - b0
        c = centers[b0:b1]
        # reference subsets, clipped to the image (pixels outside count as invalid)
        ty = c[:, 1, None, None] - half + oy
        tx = c[:, 0, None, None] - half + ox
        inside = (ty >= 0) & (ty < rows) & (tx >= 0) & (tx < cols)
        tyc = np.clip(ty, 0, rows - 1)
        txc = np.clip(tx, 0, cols - 1)
        m = (ref_valid[tyc, txc] & inside).astype(np.float64)  # gathered, not the whole mask converted
        t = reference[tyc, txc] * m
        cnt = m.sum((1, 2))
        tm = t.sum((1, 2)) / np.maximum(cnt, 1)
        tt = m * (t - tm[:, None, None])
        tnorm = np.sqrt((tt * tt).sum((1, 2)))
        # deformed windows, shifted to lie inside the image
        d0 = np.rint(starts[b0:b1]).astype(np.int64)
        y0 = np.clip(c[:, 1] + d0[:, 1] - half - radius, 0, drows - nwin_r)
        x0 = np.clip(c[:, 0] + d0[:, 0] - half - radius, 0, dcols - nwin_c)
        win = deformed[y0[:, None, None] + wy, x0[:, None, None] + wx].astype(np.float64)  # any real dtype
        W = np.zeros((batch, size, size))
        W[:nb, :nwin_r, :nwin_c] = win
        A = np.zeros((batch, size, size))
        A[:nb, :side, :side] = tt
        FW = forward(W)
        num = inverse(np.conj(forward(A)) * FW)[:nb]
        nsy = nwin_r - side + 1
        nsx = nwin_c - side + 1
        if nsy <= 0 or nsx <= 0:
            continue
        ns = min(nsy, nsx)
        num = num[:, :ns, :ns]
        if np.all(m == 1.0):
            s1 = _box_sums(win, side, ns)
            s2 = _box_sums(win * win, side, ns)
        else:
            M = np.zeros((batch, size, size))
            M[:nb, :side, :side] = m
            FM = np.conj(forward(M))
            W2 = np.zeros((batch, size, size))
            W2[:nb, :nwin_r, :nwin_c] = win * win
            s1 = inverse(FM * FW)[:nb, :ns, :ns]
            s2 = inverse(FM * forward(W2))[:nb, :ns, :ns]
        var = s2 - s1 * s1 / np.maximum(cnt, 1)[:, None, None]
        with np.errstate(invalid="ignore", divide="ignore"):
            z = num / (tnorm[:, None, None] * np.sqrt(np.maximum(var, 0.0)))
        z[~np.isfinite(z)] = -np.inf
        z[var <= 1e-9 * np.maximum(s2, 1.0)] = -np.inf
        if exclude is not None:
            # displacement of map cell (iy, ix) relative to the rounded start
            du = (x0 - (c[:, 0] + d0[:, 0] - half - radius))[:, None, None] + np.arange(ns)[None, None, :] - radius
            dv = (y0 - (c[:, 1] + d0[:, 1] - half - radius))[:, None, None] + np.arange(ns)[None, :, None] - radius
            z[du * du + dv * dv <= (np.asarray(exclude, dtype=np.float64)[b0:b1] ** 2)[:, None, None]] = -np.inf
        flat = z.reshape(nb, -1).argmax(1)
        iy, ix = np.unravel_index(flat, (ns, ns))
        best = z[np.arange(nb), iy, ix]
        sy, sx, gain = _subpixel(z, iy, ix)
        if exclude is not None:
            best = best + gain
        # window pixel (x0 + s) holds subset pixel 0, i.e. centre moved to x0 + s + half
        u = x0 + ix + sx + half - c[:, 0]
        v = y0 + iy + sy + half - c[:, 1]
        ok = np.isfinite(best) & (cnt > 0) & (tnorm > 0)
        out[b0:b1] = np.where(ok[:, None], np.column_stack([u, v]), np.nan)
        peak[b0:b1] = np.where(ok, best, np.nan)
    return out, peak
