"""Scanner-like frames of a simulated experiment, rendered from the finite-element map (never by warping).

Layout
    `Layout` maps the box frame (mm, x right, y down) to frame pixels: ``x_px = px_per_mm * x_mm + origin``.
    `make_layout` frames the box at step 0 with a margin; pixel ``[i, j]`` has its centre at ``x = j, y = i``.
Pixels
    Each pixel is sampled at ``quadrature x quadrature`` Gauss-Legendre points (an integrating sensor). A
    sample ``x`` inside a grain's deformed mesh lies in one deformed triangle; the affine map of that triangle
    (exact for P1 elements, and for the rigid grains' translation) sends it back to its reference point
    ``X``, where the grain's analytic speckle (`synthetic.speckle.Speckle`, Gaussian blobs in reference
    pixel coordinates) is evaluated. A pixel's value is the weighted mean of its samples, with the
    background level for samples outside every grain: the grain edges are anti-aliased by the fraction of
    samples covered. Then sensor noise (Gaussian, drawn per chunk of 64 rows, so a frame does not depend on
    the band size) and quantisation to 8 or 16 bits.
Bands
    Frames are rendered by bands of rows; every grain is rasterised only over its deformed bounding box
    within the band (`shade_grain`, numba: rows in parallel, each row one thread's, so the pixels do not
    depend on the number of threads), and its speckle is generated once per frame while it is in the bands
    being rendered. Large frames go to tiled BigTIFF band by band (`dic.frames.write_tiled_tiff`):
    a 500 Mpx frame never exists in memory.
Kinds
    Soft and rigid grains carry speckles of different mean grey levels (by default those of
    `synthetic.scene`: 175 and 125 on a background of 10), so the pipeline's segmentation tells them apart.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numba import njit, prange

from dic.frames import write_tiled_tiff
from synthetic._blobs import blob_sums
from synthetic.scene import RIGID_STYLE, SOFT_STYLE, SpeckleStyle
from synthetic.speckle import Speckle, make_speckle

__all__ = ["Layout", "RenderStyle", "make_layout", "render_frame", "frame_bands", "write_frame", "shade_grain"]

logger = logging.getLogger(__name__)

_NOISE_ROWS = 64
#: frames larger than this many pixels are written as tiled BigTIFF by bands
TILED_PIXELS = 64_000_000


@dataclass(frozen=True)
class Layout:
    """The mm -> px map of a frame and its size.

    Attributes
    ----------
    px_per_mm : float
    origin_px : (float, float)
        Pixel coordinates ``(x, y)`` of the box frame's origin (mm ``(0, 0)``).
    shape : (int, int)
        Frame size ``(rows, cols)``.
    """

    px_per_mm: float
    origin_px: tuple[float, float]
    shape: tuple[int, int]

    def to_px(self, mm: np.ndarray) -> np.ndarray:
        """Box-frame mm ``(..., 2)`` to frame px ``(..., 2)``."""
        return np.asarray(mm, dtype=np.float64) * self.px_per_mm + np.asarray(self.origin_px)

    def to_mm(self, px: np.ndarray) -> np.ndarray:
        """Frame px ``(..., 2)`` to box-frame mm ``(..., 2)``."""
        return (np.asarray(px, dtype=np.float64) - np.asarray(self.origin_px)) / self.px_per_mm


@dataclass(frozen=True)
class RenderStyle:
    """Grey levels and speckle of the frames (speckle sizes in px of the layout)."""

    soft: SpeckleStyle = SOFT_STYLE
    rigid: SpeckleStyle = RIGID_STYLE
    background: float = 10.0
    noise: float = 2.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.noise < 0:
            raise ValueError(f"RenderStyle.noise={self.noise!r}: must be >= 0")
        if self.soft.background <= self.rigid.background:
            logger.warning("RenderStyle: soft grains are not brighter than rigid ones; the pipeline's default kind "
                           "rule (rigid = darker) will swap them")


def make_layout(box_mm: tuple[float, float, float, float], *, px_per_mm: float = 4.0, margin_mm: float = 4.0
                ) -> Layout:
    """Layout framing ``box_mm = (x_min, x_max, y_min, y_max)`` with a margin (the box's corner on a pixel
    corner when ``margin_mm * px_per_mm`` is an integer)."""
    if not (np.isfinite(px_per_mm) and px_per_mm > 0):
        raise ValueError(f"px_per_mm={px_per_mm!r}: must be positive")
    if not margin_mm >= 0:
        raise ValueError(f"margin_mm={margin_mm!r}: must be >= 0")
    x0, x1, y0, y1 = (float(v) for v in box_mm)
    ppm = float(px_per_mm)
    ox = (margin_mm - x0) * ppm - 0.5
    oy = (margin_mm - y0) * ppm - 0.5
    shape = (int(math.ceil((y1 - y0 + 2 * margin_mm) * ppm)), int(math.ceil((x1 - x0 + 2 * margin_mm) * ppm)))
    return Layout(px_per_mm=ppm, origin_px=(ox, oy), shape=shape)


def _gauss(q: int) -> tuple[np.ndarray, np.ndarray]:
    nodes, weights = np.polynomial.legendre.leggauss(int(q))
    return nodes / 2.0, weights / 2.0


@njit(cache=True, inline="always")
def _numpy_sum(a, n):
    """``a[:n].sum()`` in numpy's own order (pairwise with 8 accumulators, from 0), for ``n <= 128``: the
    band renderer gives the same bits as the numpy sum it replaced."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[i]
        return res
    r0, r1, r2, r3, r4, r5, r6, r7 = a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7]
    i = 8
    while i < n - n % 8:
        r0 += a[i]
        r1 += a[i + 1]
        r2 += a[i + 2]
        r3 += a[i + 3]
        r4 += a[i + 4]
        r5 += a[i + 5]
        r6 += a[i + 6]
        r7 += a[i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[i]
        i += 1
    return res


@njit(parallel=True, cache=True)
def shade_grain(xdef, xref, tri, r0, r1, c0, c1, band0, qoff, w2, cx, cy, sigma, amp, cell_start, cell_count,
                cell, x0, y0, ncx, ncy, lim, level, val, cov):
    """Add one grain's samples over rows ``[r0, r1)`` x columns ``[c0, c1)`` to a band (rows in parallel).

    Every sample covered by a deformed triangle (the last one in element order where two share an edge, as
    `raster_grain`) takes the speckle at its reference point (`synthetic._blobs.blob_sums` of the binned blobs,
    plus ``level``, the speckle's mean grey); pixel ``[i, j]`` gets the weighted sum of its samples added to
    ``val[i - band0, j]`` and the sum of their weights ``w2`` (sample ``b * q + a``) to ``cov[i - band0, j]``.
    Each row is one thread's, so the result does not depend on the number of threads.
    """
    q = qoff.shape[0]
    qq = q * q
    nc = c1 - c0
    ne = tri.shape[0]
    lo = np.empty(ne, dtype=np.int64)
    hi = np.empty(ne, dtype=np.int64)
    for e in range(ne):  # each triangle's rows (an empty range for a degenerate one)
        a, b, c = tri[e, 0], tri[e, 1], tri[e, 2]
        ay = xdef[a, 1]
        e1x, e1y = xdef[b, 0] - xdef[a, 0], xdef[b, 1] - ay
        e2x, e2y = xdef[c, 0] - xdef[a, 0], xdef[c, 1] - ay
        lo[e] = max(r0, int(math.floor(min(ay, ay + e1y, ay + e2y) - 0.5)))
        hi[e] = min(r1 - 1, int(math.ceil(max(ay, ay + e1y, ay + e2y) + 0.5)))
        if e1x * e2y - e1y * e2x == 0.0:
            hi[e] = lo[e] - 1
    for i in prange(r0, r1):
        X = np.empty(nc * qq)
        Y = np.empty(nc * qq)
        hit = np.zeros(nc * qq, dtype=np.bool_)
        for e in range(ne):
            if i < lo[e] or i > hi[e]:
                continue
            a, b, c = tri[e, 0], tri[e, 1], tri[e, 2]
            ax, ay = xdef[a, 0], xdef[a, 1]
            e1x, e1y = xdef[b, 0] - ax, xdef[b, 1] - ay
            e2x, e2y = xdef[c, 0] - ax, xdef[c, 1] - ay
            det = e1x * e2y - e1y * e2x
            xmin = min(ax, ax + e1x, ax + e2x)
            xmax = max(ax, ax + e1x, ax + e2x)
            ymin = min(ay, ay + e1y, ay + e2y)
            ymax = max(ay, ay + e1y, ay + e2y)
            j0 = max(c0, int(math.floor(xmin - 0.5)))
            j1 = min(c1 - 1, int(math.ceil(xmax + 0.5)))
            if j1 < j0:
                continue
            rax, ray = xref[a, 0], xref[a, 1]
            f1x, f1y = xref[b, 0] - rax, xref[b, 1] - ray
            f2x, f2y = xref[c, 0] - rax, xref[c, 1] - ray
            for bq in range(q):
                y = i + qoff[bq]
                if y < ymin or y > ymax:
                    continue
                for j in range(j0, j1 + 1):
                    for aq in range(q):
                        x = j + qoff[aq]
                        if x < xmin or x > xmax:
                            continue
                        dx, dy = x - ax, y - ay
                        l1 = (dx * e2y - dy * e2x) / det
                        l2 = (e1x * dy - e1y * dx) / det
                        if l1 < 0.0 or l2 < 0.0 or l1 + l2 > 1.0:
                            continue
                        k = (j - c0) * qq + bq * q + aq
                        X[k] = rax + l1 * f1x + l2 * f2x
                        Y[k] = ray + l1 * f1y + l2 * f2y
                        hit[k] = True
        sv = np.empty(qq)
        sw = np.empty(qq)
        g = np.empty(qq)
        hx = np.empty(qq)
        hy = np.empty(qq)
        for jj in range(nc):
            k0 = jj * qq
            m = 0
            for s in range(qq):  # the pixel's samples inside a triangle, together
                if hit[k0 + s]:
                    hx[m] = X[k0 + s]
                    hy[m] = Y[k0 + s]
                    m += 1
            if m == 0:
                continue
            # one call site: blob_sums is inlined once (each call site is a copy of it, and of its compile time);
            # a point's sum does not depend on the points it is grouped with
            blob_sums(hx, hy, m, g, cx, cy, sigma, amp, cell_start, cell_count, cell, x0, y0, ncx, ncy, lim)
            m = 0
            for s in range(qq):
                if hit[k0 + s]:
                    sv[s] = (g[m] + level) * w2[s]
                    sw[s] = w2[s]
                    m += 1
                else:
                    sv[s] = 0.0
                    sw[s] = 0.0
            val[i - band0, c0 + jj] += _numpy_sum(sv, qq)
            cov[i - band0, c0 + jj] += _numpy_sum(sw, qq)


def grain_speckle(exp, grain: int, layout: Layout, style: RenderStyle) -> Speckle:
    """The grain's own speckle in reference px (reproducible), blobs centred inside its reference disk."""
    st = style.soft if exp.kinds[grain] == "soft" else style.rigid
    cx, cy = layout.to_px(exp.reference_centers_mm[grain])
    r = float(exp.radii_mm[grain]) * layout.px_per_mm
    pad = 4.0 * st.radius[1]
    sp = make_speckle((cx - r - pad, cx + r + pad, cy - r - pad, cy + r + pad), density=st.density,
                      radius=st.radius, amplitude=st.amplitude, background=st.background,
                      seed=np.random.default_rng([style.seed, 7919, grain]))
    keep = np.hypot(sp.centers[:, 0] - cx, sp.centers[:, 1] - cy) <= r
    return sp.select(keep)


def _render_band(exp, layout, style, r0, r1, qoff, w2, speckles, nodes_px, ref_px, bboxes):
    cols = layout.shape[1]
    val = np.zeros((r1 - r0, cols), dtype=np.float64)
    cov = np.zeros((r1 - r0, cols), dtype=np.float64)
    for g in range(exp.n_particles):
        x0, x1, y0, y1 = bboxes[g]
        i0, i1 = max(r0, int(math.floor(y0 - 1))), min(r1, int(math.ceil(y1 + 1)) + 1)
        j0, j1 = max(0, int(math.floor(x0 - 1))), min(cols, int(math.ceil(x1 + 1)) + 1)
        if i1 <= i0 or j1 <= j0:
            continue
        cells = speckles.get(g)
        if cells is None:
            sp = grain_speckle(exp, g, layout, style)
            cells = speckles[g] = (*sp.cells(), 0.5 * sp.cutoff * sp.cutoff, sp.background)
        shade_grain(nodes_px[g], ref_px[g], exp.meshes[g].elements, i0, i1, j0, j1, r0, qoff, w2, *cells, val, cov)
    return _compose(val, cov, float(style.background))


@njit(parallel=True, cache=True)
def _compose(val, cov, background):
    """Pixel values from the grains' weighted sums ``val`` and coverage ``cov``: the background fills the
    uncovered fraction; where grains overlap (``cov > 1``) their mean."""
    out = np.empty_like(val)
    for i in prange(val.shape[0]):
        for j in range(val.shape[1]):
            c = cov[i, j]
            out[i, j] = val[i, j] / c if c > 1.0 else val[i, j] + max(1.0 - c, 0.0) * background
    return out


def frame_bands(exp, step: int, layout: Layout, *, style: RenderStyle | None = None, quadrature: int = 2,
                band_rows: int = 256, noise: bool = True, rows: tuple[int, int] | None = None
                ) -> Iterator[tuple[int, np.ndarray]]:
    """Float bands ``(first row, ndarray (rows, cols))`` of frame ``step`` (noise added, not quantised);
    ``rows = (first, stop)`` renders only those rows (``first`` a multiple of ``band_rows``: the same pixels
    as in the whole frame)."""
    style = style or RenderStyle()
    if band_rows % _NOISE_ROWS or band_rows <= 0:
        raise ValueError(f"band_rows={band_rows}: must be a positive multiple of {_NOISE_ROWS}")
    start, stop = (0, layout.shape[0]) if rows is None else (int(rows[0]), min(int(rows[1]), layout.shape[0]))
    if start < 0 or start % band_rows or stop <= start:
        raise ValueError(f"rows={rows!r}: need 0 <= first < stop, first a multiple of band_rows={band_rows}")
    if int(quadrature) < 1:
        raise ValueError(f"quadrature={quadrature!r}: must be >= 1")
    qoff, qw = _gauss(int(quadrature))
    w2 = np.outer(qw, qw).ravel()  # weight of sample b * q + a
    nodes_px = [layout.to_px(exp.nodes_mm(g, step)) for g in range(exp.n_particles)]
    ref_px = [layout.to_px(exp.reference_nodes_mm(g)) for g in range(exp.n_particles)]
    bboxes = [(p[:, 0].min(), p[:, 0].max(), p[:, 1].min(), p[:, 1].max()) for p in nodes_px]
    speckles: dict[int, tuple] = {}  # the binned speckle of the grains in the bands being rendered
    for r0 in range(start, stop, band_rows):
        r1 = min(stop, r0 + band_rows)
        band = _render_band(exp, layout, style, r0, r1, qoff, w2, speckles, nodes_px, ref_px, bboxes)
        for g in list(speckles):  # forget grains entirely above the next band
            if bboxes[g][3] + 2 < r1:
                del speckles[g]
        if noise and style.noise > 0:
            for c0 in range(r0, r1, _NOISE_ROWS):
                c1 = min(r1, c0 + _NOISE_ROWS)
                rng = np.random.default_rng([style.seed, 104729, step, c0 // _NOISE_ROWS])
                band[c0 - r0 : c1 - r0] += style.noise * rng.standard_normal((c1 - c0, band.shape[1]))
        yield r0, band


def _quantise(a: np.ndarray, bits: int) -> np.ndarray:
    if bits == 8:
        return np.clip(np.rint(a), 0, 255).astype(np.uint8)
    return np.clip(np.rint(a * 257.0), 0, 65535).astype(np.uint16)


def render_frame(exp, step: int, layout: Layout, *, style: RenderStyle | None = None, bits: int | None = 8,
                 quadrature: int = 2, band_rows: int = 256, noise: bool = True) -> np.ndarray:
    """Frame ``step`` as uint8 (``bits=8``), uint16 (16, grey levels times 257) or float64 (None)."""
    if bits not in (8, 16, None):
        raise ValueError(f"bits={bits!r}: must be 8, 16 or None")
    out = np.empty(layout.shape, dtype=np.float64 if bits is None else (np.uint8 if bits == 8 else np.uint16))
    for r0, band in frame_bands(exp, step, layout, style=style, quadrature=quadrature, band_rows=band_rows,
                                noise=noise):
        out[r0 : r0 + len(band)] = band if bits is None else _quantise(band, bits)
    return out


def write_frame(exp, step: int, path: str | os.PathLike, layout: Layout, *, style: RenderStyle | None = None,
                bits: int = 8, quadrature: int = 2, tile: int = 512, compression: str | None = None,
                tiled: bool | None = None) -> Path:
    """Write frame ``step`` to a TIFF: whole for small frames, tiled BigTIFF by bands of ``tile`` rows for
    frames above `TILED_PIXELS` (or when ``tiled``)."""
    import tifffile

    path = Path(path)
    if bits not in (8, 16):
        raise ValueError(f"bits={bits!r}: must be 8 or 16")
    rows, cols = layout.shape
    if tiled is None:
        tiled = rows * cols > TILED_PIXELS
    desc = f"synthetic.compaction step={step} px_per_mm={layout.px_per_mm} n={exp.n_particles}"
    if not tiled:
        tifffile.imwrite(path, render_frame(exp, step, layout, style=style, bits=bits, quadrature=quadrature),
                         description=desc, compression=compression)
        return path
    dtype = np.uint8 if bits == 8 else np.uint16

    def tiles() -> Iterator[np.ndarray]:
        for r0, band in frame_bands(exp, step, layout, style=style, quadrature=quadrature, band_rows=tile):
            q = _quantise(band, bits)
            logger.debug("frame %d: rows %d-%d rendered", step, r0, r0 + len(band))
            for c0 in range(0, cols, tile):
                yield q[:, c0 : c0 + tile]

    return write_tiled_tiff(path, layout.shape, tiles(), dtype=dtype, tile=tile, compression=compression,
                            description=desc)
