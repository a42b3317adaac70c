"""Segmentation of the reference frame into particles, and their soft/rigid classification.

Pipeline (scikit-image / SciPy / OpenCV for every step):

1. **Level.** Frames larger than ``coarse_max_side`` are segmented on a block-mean level read band by band
   (:meth:`dic.frames.FrameReader.downsample`, factor ``f``), then refined at full resolution per particle.
2. **Threshold.** Optional Gaussian smoothing (``smooth`` px, default none: smoothing widens the edge ramp
   and lets the speckle next to the edge move the thresholded boundary), then Otsu's threshold
   (``skimage.filters.threshold_otsu``) or the one given; particles are brighter than the background
   (``dark_particles=True`` flips it).
3. **Holes**: specks removed by an opening; for the split, holes smaller than a disk of a quarter of
   ``min_radius`` are filled, larger ones (pores between touching particles, regions enclosed by rings of
   particles) are not; after the split each particle's own holes are filled
   (``scipy.ndimage.binary_fill_holes``) and pores stay out.
4. **Split.** Touching particles are split by a marker watershed (``skimage.segmentation.watershed``) of the
   negative Euclidean distance transform; markers are its h-maxima (``skimage.morphology.h_maxima``, h =
   ``split_depth * min_radius``), so a neck between two particles splits them while boundary roughness
   does not (both computed through faster routes that return skimage's pixels: :mod:`tracking._morphology`
   and :func:`_flood`). Two adjacent regions that share a boundary of at least 0.8 x the smaller one's radius and
   whose union has a solidity of at least 0.95 are one particle cut by a large dark patch: merged.
5. **Contacts** (at the working level): pixels within 3 px of a boundary between two particles go to the
   one with the smaller power distance ``|x - c|^2 - r^2`` to its equivalent circle (for touching disks:
   their common tangent), which halves the centroid error the discrete watershed leaves at contacts
   (particles cut by the frame edge are left out).
6. **Size filter.** Regions smaller than a disk of ``min_radius`` or larger than one of ``max_radius`` are
   dropped. Default ``min_radius``: 0.35 x the 99.5th percentile of the distance transform (about a third
   of the largest radius; holes above 1/1000 of the frame, i.e. regions enclosed by rings of touching
   particles, left open for this estimate), which keeps bidisperse packings with diameter ratios up to ~2.5.
7. **Refinement** (only when ``f > 1``): in each particle's full-resolution window the threshold is applied
   again in a band of ``f + 1`` px around the up-sampled coarse boundary; where the band meets a neighbour,
   a watershed of the full-resolution distance transform restricted to the band (markers: the rims of the
   eroded interiors) splits the shared pixels. Every pass over a window works where it matters: the band's
   erosions and dilations from the coarse blocks, the split in the tiles around the contacts, the depth
   rims, the half level and the contour in the tiles where the edge runs (:mod:`tracking._morphology`,
   :mod:`tracking._band`): 0.2 s a 2400-dpi particle instead of 0.65 s, the same pixels.
8. **Table.** Per particle: centroid (pixel-mask moments), area (px count), equivalent radius
   ``sqrt(area / pi)``, bounding box, mask (packed bits), sub-pixel contour
   (``skimage.measure.find_contours`` at the threshold level on the smoothed grey window, with pixels of
   other particles clamped below the threshold so the contour also follows contacts), grey statistics.

Kind rule (default, :class:`KindRule`): the feature is each particle's mean grey level over its mask eroded
by 10 % of its radius; particles are split in two classes by Otsu's method over these per-particle values
(exact 1-D form); the **darker class is rigid** (``rigid="lower"``). When the two classes are not clearly
separate (gap between the class means below ``min_separation`` pooled standard deviations, or fewer than
two particles), every particle gets ``single`` (default ``"soft"``). A fixed ``threshold`` replaces Otsu,
``feature="std"`` uses texture (grey standard deviation) instead, and a user table (``kinds=``: a mapping
id -> kind, a sequence of kinds in id order, or a callable of the :class:`Particle`) overrides the rule.
Particle ids run 0 ... N-1 in raster order of the centroids (by y, then x).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace

import cv2
import numpy as np
from scipy import ndimage as ndi
from skimage.filters import threshold_otsu
from skimage.measure import regionprops
from skimage.measure._find_contours import (
    _assemble_contours,  # find_contours in two steps, see _subpixel_contour
)
from skimage.segmentation._watershed_cy import watershed_raveled  # the flood of watershed, see _flood

from dic.frames import FrameReader, ThreadReaders, open_frame
from dic.points import circle_fit
from tracking._band import EdgeBand, half_level_data, mask_at_level, masked_histogram
from tracking._morphology import (
    block_morphology,
    deeper_than,
    edge_segments,
    fill_holes,
    h_maxima,
    keep_largest,
)

__all__ = ["KINDS", "KindRule", "Particle", "ParticleTable", "segment", "classify", "coarse_factor_for"]

logger = logging.getLogger(__name__)

KINDS = ("soft", "rigid")


@dataclass(frozen=True, kw_only=True)
class KindRule:
    """How particles are classified soft or rigid (see the module docstring).

    Parameters
    ----------
    feature : {"mean", "std"}
        Per-particle grey mean (default) or grey standard deviation (texture), over the eroded mask.
    rigid : {"lower", "higher"}
        Which class of the feature is rigid: by default the darker one.
    threshold : float or None
        Fixed split value of the feature; ``None`` uses Otsu's method over the particles.
    min_separation : float
        With Otsu, the two classes count only if their means differ by at least this many pooled standard
        deviations; otherwise every particle gets ``single``.
    single : {"soft", "rigid"}
        Kind given to all particles when there is one class only.
    """

    feature: str = "mean"
    rigid: str = "lower"
    threshold: float | None = None
    min_separation: float = 6.0
    single: str = "soft"

    def __post_init__(self) -> None:
        if self.feature not in ("mean", "std"):
            raise ValueError(f"KindRule.feature={self.feature!r}: must be 'mean' or 'std'")
        if self.rigid not in ("lower", "higher"):
            raise ValueError(f"KindRule.rigid={self.rigid!r}: must be 'lower' or 'higher'")
        if self.single not in KINDS:
            raise ValueError(f"KindRule.single={self.single!r}: must be one of {KINDS}")
        if not self.min_separation >= 0:
            raise ValueError(f"KindRule.min_separation={self.min_separation!r}: must be >= 0")


@dataclass(frozen=True, eq=False)
class Particle:
    """One particle of the reference frame (pixels, ``(x, y)`` with y down).

    Attributes
    ----------
    id : int
        Index in the table (raster order of centroids).
    kind : {"soft", "rigid"}
    centroid : ndarray of shape (2,)
        ``(x, y)`` mean of the mask's pixel centres.
    radius : float
        Equivalent radius ``sqrt(area / pi)``.
    area : float
        Mask pixel count.
    bbox : (int, int, int, int)
        ``(x0, y0, x1, y1)``, half-open, in frame pixels: the mask covers ``frame[y0:y1, x0:x1]``.
    contour : ndarray of shape (M, 2)
        Closed sub-pixel boundary ``(x, y)`` in frame coordinates.
    grey_mean, grey_std : float
        Grey statistics over the mask eroded by 10 % of the radius.
    on_border : bool
        True when the mask touches the frame edge (the particle is cut).
    """

    id: int
    kind: str
    centroid: np.ndarray
    radius: float
    area: float
    bbox: tuple[int, int, int, int]
    contour: np.ndarray
    grey_mean: float
    grey_std: float
    on_border: bool
    mask_bits: np.ndarray
    mask_shape: tuple[int, int]

    @property
    def mask(self) -> np.ndarray:
        """Boolean mask of shape ``(y1 - y0, x1 - x0)`` over the bounding box."""
        h, w = self.mask_shape
        return np.unpackbits(self.mask_bits, count=h * w).reshape(h, w).astype(bool)

    @property
    def origin(self) -> np.ndarray:
        """``(x0, y0)``: frame coordinates of mask pixel ``[0, 0]``."""
        return np.array(self.bbox[:2], dtype=np.float64)


@dataclass(frozen=True, eq=False)
class ParticleTable:
    """The particles of a reference frame.

    Attributes
    ----------
    particles : tuple of Particle
    frame_shape : (int, int)
        ``(rows, cols)`` of the reference frame.
    threshold : float
        Grey threshold used (in the frame's grey units).
    coarse_factor : int
        Block size of the level the segmentation ran on (1: full resolution).
    """

    particles: tuple[Particle, ...]
    frame_shape: tuple[int, int]
    threshold: float
    coarse_factor: int

    def __len__(self) -> int:
        return len(self.particles)

    def __iter__(self) -> Iterator[Particle]:
        return iter(self.particles)

    def __getitem__(self, i: int) -> Particle:
        return self.particles[i]

    @property
    def ids(self) -> np.ndarray:
        return np.array([p.id for p in self.particles], dtype=np.int64)

    @property
    def kinds(self) -> tuple[str, ...]:
        return tuple(p.kind for p in self.particles)

    @property
    def centroids(self) -> np.ndarray:
        """``(N, 2)`` centroids ``(x, y)``."""
        return np.array([p.centroid for p in self.particles], dtype=np.float64).reshape(-1, 2)

    @property
    def radii(self) -> np.ndarray:
        return np.array([p.radius for p in self.particles], dtype=np.float64)

    @property
    def areas(self) -> np.ndarray:
        return np.array([p.area for p in self.particles], dtype=np.float64)

    @property
    def bboxes(self) -> np.ndarray:
        """``(N, 4)`` integer boxes ``(x0, y0, x1, y1)``."""
        return np.array([p.bbox for p in self.particles], dtype=np.int64).reshape(-1, 4)

    def label_image(self, shape: tuple[int, int] | None = None) -> np.ndarray:
        """``int32`` labels ``id + 1`` (0 = background) over the frame (for frames that fit in memory)."""
        out = np.zeros(shape or self.frame_shape, dtype=np.int32)
        for p in self.particles:
            x0, y0, x1, y1 = p.bbox
            view = out[y0:y1, x0:x1]
            view[p.mask] = p.id + 1
        return out

    def with_kinds(
        self, kinds: Mapping[int, str] | Sequence[str] | Callable[[Particle], str]
    ) -> ParticleTable:
        """A copy with kinds from a user table (mapping id -> kind, sequence in id order, or callable)."""
        new = tuple(replace(p, kind=_user_kind(kinds, p)) for p in self.particles)
        return replace(self, particles=new)


# ---------------------------------------------------------------------------------------------- helpers
def coarse_factor_for(shape: tuple[int, int], coarse_max_side: int) -> int:
    """Smallest integer block size that brings the frame's longest side to at most ``coarse_max_side``."""
    return max(1, int(np.ceil(max(shape) / float(coarse_max_side))))


#: memory the full-resolution windows being refined at the same time may take (bytes), and what one takes per
#: pixel (uint8 grey and masks, int32 markers and labels, float32 distances, the watershed's float64 and int64
#: work arrays: the peak RSS of bench/bench_segment.py rose from 0.74 to 1.36 GB from one to two threads at
#: 2400 dpi, windows of ~8.4 Mpx)
REFINE_MEMORY_BYTES = 2 * 2**30
_BYTES_PER_WINDOW_PX = 72


def _threads(threads: int | None) -> int:
    """``threads``, or numba's thread count (the ``--threads`` of a run)."""
    if threads is not None:
        if int(threads) < 1:
            raise ValueError(f"threads={threads!r}: must be >= 1 or None")
        return int(threads)
    import numba

    return int(numba.get_num_threads())


def _smooth(img: np.ndarray, sigma: float) -> np.ndarray:
    a = img.astype(np.float32)
    if sigma > 0:
        a = cv2.GaussianBlur(a, (0, 0), sigmaX=float(sigma), borderType=cv2.BORDER_REFLECT)
    return a


def _user_kind(kinds, p: Particle) -> str:
    if callable(kinds):
        k = kinds(p)
    elif isinstance(kinds, Mapping):
        k = kinds.get(p.id, p.kind)
    else:
        k = kinds[p.id]
    if k not in KINDS:
        raise ValueError(f"kind {k!r} of particle {p.id}: must be one of {KINDS}")
    return k


def _otsu_1d(v: np.ndarray) -> float | None:
    """Otsu's split of a few values, exactly: the cut between sorted neighbours that maximises the
    between-class variance (midpoint of that gap). None for fewer than two distinct values."""
    s = np.sort(v)
    if len(s) < 2 or s[0] == s[-1]:
        return None
    k = np.arange(1, len(s))
    csum = np.cumsum(s)[:-1]
    m0 = csum / k
    m1 = (s.sum() - csum) / (len(s) - k)
    between = k * (len(s) - k) * (m1 - m0) ** 2
    between[s[1:] == s[:-1]] = -1.0
    i = int(np.argmax(between))
    return float(0.5 * (s[i] + s[i + 1]))


def classify(values: np.ndarray, rule: KindRule = KindRule()) -> tuple[list[str], float | None]:
    """Kinds from a per-particle feature (see :class:`KindRule`); returns ``(kinds, split_value)``.

    ``split_value`` is None when every particle got ``rule.single``.
    """
    v = np.asarray(values, dtype=np.float64)
    n = len(v)
    if rule.threshold is not None:
        split = float(rule.threshold)
    else:
        split = _otsu_1d(v)
        if split is None:
            return [rule.single] * n, None
        lo, hi = v[v <= split], v[v > split]
        pooled = np.sqrt((np.sum((lo - lo.mean()) ** 2) + np.sum((hi - hi.mean()) ** 2)) / max(n - 2, 1))
        if hi.mean() - lo.mean() < rule.min_separation * max(pooled, 1e-12):
            logger.info(
                "kind rule: no clear two classes (gap %.3g, pooled std %.3g): all %s",
                hi.mean() - lo.mean(),
                pooled,
                rule.single,
            )
            return [rule.single] * n, None
    lower = v <= split
    rigid = lower if rule.rigid == "lower" else ~lower
    return ["rigid" if r else "soft" for r in rigid], split


def _subpixel_contour(
    grey: np.ndarray, mask: np.ndarray, level: float, origin: tuple[float, float], *, bridge: bool = False,
    sign: float = 1.0,
) -> np.ndarray:
    """Closed contour ``(x, y)`` of ``mask`` at sub-pixel precision along the edge of ``sign * float32(grey)``
    at ``level``.

    With ``bridge``, the stretches along other particles (pixels outside ``mask`` above ``level``: no edge to
    see there) are bridged by :func:`_bridge_contacts`.

    Marching squares reads the grey level only where a 2 x 2 square holds pixels of the mask and of the
    outside (elsewhere every corner is clamped to one side of ``level``): :func:`edge_segments` visits only
    the tiles where the mask has an edge, and the other particles' pixels are worked out only where the
    bridge looks at them."""
    eps = 1e-3
    m = np.ascontiguousarray(mask, dtype=bool)
    # skimage.measure.find_contours(g, level) on the clamped window g, without making g
    contours = _assemble_contours(edge_segments(m, grey, float(level), eps, sign))
    if not contours:
        return np.empty((0, 2))
    c = max(contours, key=len)
    if bridge:
        other = _Others(m, grey, level, sign)
        r0, c0 = np.floor(c[:, 0]).astype(int), np.floor(c[:, 1]).astype(int)
        r1, c1 = np.ceil(c[:, 0]).astype(int), np.ceil(c[:, 1]).astype(int)
        hidden = other.at(r0, c0) | other.at(r1, c1)
        # visible vertices this close to another particle's pixels are brightened by its anti-aliased edge
        near = _chamfer_at(other, np.concatenate([r0, r1]), np.concatenate([c0, c1]),
                           BRIDGE_CLEARANCE_PX).reshape(2, -1)
        close = (near[0] < BRIDGE_CLEARANCE_PX) | (near[1] < BRIDGE_CLEARANCE_PX)
        if np.allclose(c[0], c[-1]):
            c, hidden, close = c[:-1], hidden[:-1], close[:-1]
        c = _bridge_contacts(c, hidden | close)
    c = np.column_stack([c[:, 1] - 1 + origin[0], c[:, 0] - 1 + origin[1]])
    return smooth_contour(c, CONTOUR_SMOOTHING_PX)


class _Others:
    """The pixels of other particles next to a mask (outside it, brighter than the level), padded by one
    pixel of none, as the uint8 image ``_chamfer_at`` reads (0: such a pixel), made only on the slices it
    asks for: the whole window took 10 ms a 2400-dpi grain, for the few tiles along the contour."""

    def __init__(self, mask: np.ndarray, grey: np.ndarray, level: float, sign: float = 1.0):
        self.mask, self.grey, self.level, self.sign = mask, grey, level, sign
        self.shape = (mask.shape[0] + 2, mask.shape[1] + 2)

    def _bright(self, grey: np.ndarray) -> np.ndarray:
        g = np.asarray(grey, dtype=np.float32)
        return (-g if self.sign < 0 else g) > self.level  # float32, as the window's float32 copy compared

    def at(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Whether padded pixels ``(rows, cols)`` are another particle's."""
        h, w = self.mask.shape
        inside = (rows >= 1) & (cols >= 1) & (rows <= h) & (cols <= w)
        out = np.zeros(rows.shape, dtype=bool)
        i, j = rows[inside] - 1, cols[inside] - 1
        out[inside] = ~self.mask[i, j] & self._bright(self.grey[i, j])
        return out

    def __getitem__(self, key) -> np.ndarray:
        rs, cs = key
        R0, R1, C0, C1 = rs.start, rs.stop, cs.start, cs.stop
        h, w = self.mask.shape
        tile = np.ones((R1 - R0, C1 - C0), dtype=np.uint8)
        a0, a1, b0, b1 = max(R0, 1), min(R1, h + 1), max(C0, 1), min(C1, w + 1)
        if a0 < a1 and b0 < b1:
            own = self.mask[a0 - 1 : a1 - 1, b0 - 1 : b1 - 1]
            bright = self._bright(self.grey[a0 - 1 : a1 - 1, b0 - 1 : b1 - 1])
            tile[a0 - R0 : a1 - R0, b0 - C0 : b1 - C0] = ~(~own & bright)
        return tile


#: contour points closer than this to another particle's pixels are bridged too (the neighbour's anti-aliased
#: edge brightens them: 0.3-0.6 px outwards at 10 px/mm, where the gap stays below a pixel over tens of px), px
BRIDGE_CLEARANCE_PX = 2.5


def _bridge_contacts(c: np.ndarray, hidden: np.ndarray) -> np.ndarray:
    """Bridge the stretches of a closed contour ``c`` (M, 2) that run along another particle (``hidden``).

    There the grey has no edge: the contour follows the split between the two particles' pixels, which fills
    the neck between two touching grains (measured boundaries then overlap by most of a pixel), and next to it
    the neighbour's anti-aliased edge brightens the gap. Each hidden stretch is replaced by the circle fitted
    to the visible contour on both sides of it (up to twice its length plus 16 px away), but never beyond the
    contour: a point moves to the circle along the ray from the circle's centre only where the circle lies
    inside it, so a flattened contact (the split is its straight interface) is kept.
    """
    m = len(c)
    if m < 8 or not hidden.any() or hidden.all():
        return c
    seg = np.hypot(*np.diff(np.vstack([c, c[:1]]), axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)[:-1]])
    perim = float(seg.sum())
    x, y = c[:, 0], c[:, 1]
    r_eq = float(np.sqrt(0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))) / np.pi))
    mid = c.mean(axis=0)
    out = c.copy()
    start = int(np.argmin(hidden))  # a visible vertex: runs do not wrap across it
    idx = np.roll(np.arange(m), -start)
    h = hidden[idx]
    edges = np.flatnonzero(np.diff(np.concatenate([[0], h.astype(np.int8), [0]])))
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        run = idx[a:b]
        s0, s1 = s[run[0]], s[run[-1]]
        length = (s1 - s0) % perim
        hi = 2.0 * length + 16.0
        before = (s0 - s) % perim
        after = (s - s1) % perim
        near = ~hidden & ((before <= hi) | (after <= hi))
        fit = circle_fit(c[near])
        if fit is None:
            continue
        centre, radius = fit
        if not (0.5 * r_eq < radius < 2.0 * r_eq and np.hypot(*(centre - mid)) < 0.5 * r_eq):
            continue  # not the particle's curvature (a flank too short or too straight to fit)
        d = c[run] - centre
        rho = np.hypot(d[:, 0], d[:, 1])
        inside = rho > radius
        out[run[inside]] = centre + d[inside] * (radius / rho[inside])[:, None]
    return out


#: Gaussian smoothing of the sub-pixel contour along its arc length, px. Where grey edge and mask disagree
#: (speckle or noise at the edge, the clamping at contacts) marching squares follows the pixel staircase:
#: a zigzag of ~0.3 px that inflates the perimeter by 3-8 % (asphericity of a disk 1.03-1.08 instead of 1).
#: 2 px removes it (disk: 1.002) and keeps features of a contact flat (tens of px) intact.
CONTOUR_SMOOTHING_PX = 2.0


def smooth_contour(contour: np.ndarray, sigma_px: float) -> np.ndarray:
    """Closed contour smoothed along its arc length (periodic Gaussian of ``sigma_px``), rescaled about its
    centroid to keep the enclosed area (smoothing shrinks a curve by ~sigma^2 / 2r; the area of the
    zigzag is right, its length is not)."""
    c = np.asarray(contour, dtype=np.float64)
    if len(c) < 8 or sigma_px <= 0:
        return c
    if np.allclose(c[0], c[-1]):
        c = c[:-1]
    seg = np.hypot(*np.diff(np.vstack([c, c[:1]]), axis=0).T)
    step = float(np.mean(seg))
    if step <= 0:
        return c
    sm = ndi.gaussian_filter1d(c, sigma_px / step, axis=0, mode="wrap")

    def area(p):
        x, y = p[:, 0], p[:, 1]
        return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))

    a0, a1 = area(c), area(sm)
    if a1 > 0:
        cen = sm.mean(axis=0)
        sm = cen + (sm - cen) * np.sqrt(a0 / a1)
    return sm


def _fill_holes(mask: np.ndarray) -> np.ndarray:
    """``scipy.ndimage.binary_fill_holes`` (4-connected background), through the rows' runs
    (:func:`tracking._morphology.fill_holes`): the same pixels, 4x faster than OpenCV's labelling on a
    2400-dpi grain's window."""
    return fill_holes(mask)


def _fill_and_keep_largest(mask: np.ndarray) -> np.ndarray:
    """Holes filled, then the largest 4-connected component (the first in raster order among equals)."""
    return keep_largest(fill_holes(mask))


def _disk(radius: int) -> np.ndarray:
    r = max(int(radius), 0)
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def _grey_stats(grey: np.ndarray, where: np.ndarray) -> tuple[float, float]:
    """Mean and standard deviation of ``grey[where]`` (from its histogram for integer grey: exact sums)."""
    if grey.dtype.kind == "u" and grey.dtype.itemsize <= 2:
        hist = masked_histogram(grey, where)
        hist = hist[: int(np.flatnonzero(hist)[-1]) + 1 if hist.any() else 1].astype(np.float64)
        v = np.arange(len(hist), dtype=np.float64)
        n = hist.sum()
        mean = float(hist @ v / n)
        return mean, float(np.sqrt(hist @ (v - mean) ** 2 / n))
    vals = grey[where].astype(np.float64)
    return float(vals.mean()), float(vals.std())


def _make_particle(
    pid: int,
    mask: np.ndarray,
    grey: np.ndarray,
    smooth_grey: np.ndarray,
    threshold: float,
    origin: tuple[int, int],
    frame_shape: tuple[int, int],
    *,
    background: float | None = None,
    sign: float = 1.0,
) -> Particle | None:
    """Crop ``mask`` to its bounding box and measure it (window origin ``(x0, y0)``); the contour at the
    particle's half level (:func:`_half_level`) when ``background`` is given, else at ``threshold``."""
    rows = np.nonzero(mask.any(axis=1))[0]
    cols = np.nonzero(mask.any(axis=0))[0]
    if rows.size == 0:
        return None
    a0, a1, b0, b1 = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
    m = np.ascontiguousarray(mask[a0:a1, b0:b1])
    mo = cv2.moments(m.view(np.uint8), binaryImage=True)  # exact integer sums: the pixel mean of the mask
    area = float(mo["m00"])
    x0, y0 = origin[0] + b0, origin[1] + a0
    centroid = np.array([mo["m10"] / area + x0, mo["m01"] / area + y0])
    radius = float(np.sqrt(area / np.pi))
    er = max(1, int(round(0.1 * radius)))
    # erosion by a disk of er px as a distance threshold: O(pixels) whatever er (cv2.erode with a 285 px
    # disk on a 2400-dpi grain took 0.6 s a particle; the exact distance transform 0.15 s, deeper_than 0.03 s)
    inner = deeper_than(m, er)
    if not inner.any():
        inner = m
    mean, std = _grey_stats(grey[a0:a1, b0:b1], inner)
    if background is None:
        contour = _subpixel_contour(smooth_grey[a0:a1, b0:b1], m, threshold, (x0, y0))
    else:
        # the contour window keeps a margin of CONTOUR_MARGIN px (where the window has it): a half level
        # below the threshold moves the edge outwards
        p0, p1 = max(a0 - CONTOUR_MARGIN, 0), min(a1 + CONTOUR_MARGIN, mask.shape[0])
        q0, q1 = max(b0 - CONTOUR_MARGIN, 0), min(b1 + CONTOUR_MARGIN, mask.shape[1])
        # the bright-particle grey g = sign * float32(grey) (float32 holds uint8/uint16 and the float32 smoothed
        # window exactly) is read pixel by pixel in the edge band (tracking._band), never made for the window
        g = smooth_grey[p0:p1, q0:q1]
        own = EdgeBand(mask[p0:p1, q0:q1])
        level = _half_level(g, own, sign, sign * threshold, sign * background)
        contour = _subpixel_contour(g, _mask_at_level(g, own, level, sign, sign * threshold), level,
                                    (origin[0] + q0, origin[1] + p0), bridge=True, sign=sign)
    on_border = x0 == 0 or y0 == 0 or x0 + m.shape[1] == frame_shape[1] or y0 + m.shape[0] == frame_shape[0]
    return Particle(
        id=pid,
        kind="soft",
        centroid=centroid,
        radius=radius,
        area=area,
        bbox=(int(x0), int(y0), int(x0 + m.shape[1]), int(y0 + m.shape[0])),
        contour=contour,
        grey_mean=mean,
        grey_std=std,
        on_border=bool(on_border),
        mask_bits=np.packbits(m.ravel()),
        mask_shape=(int(m.shape[0]), int(m.shape[1])),
    )


#: margin of the window in which a particle's contour is traced at its half level, px
CONTOUR_MARGIN = 2


#: side of the square tiles in which the distances that matter only near an edge are computed, px
EDGE_TILE_PX = 64


def _chamfer_at(img: np.ndarray, rows: np.ndarray, cols: np.ndarray, limit: float) -> np.ndarray:
    """``cv2.distanceTransform(img, cv2.DIST_L2, 3)[rows, cols]`` (uint8 ``img``, 0: the sources) wherever it
    is below ``limit``; at least ``limit`` where it is not.

    The distance is computed only in the tiles of ``EDGE_TILE_PX`` px that hold those pixels, each grown by a
    margin: a source beyond the margin lies more than ``0.955 x margin`` away (the chamfer's cheapest step),
    beyond ``limit``; cv2 treats the outside of an array as no source, as the full-window call does at the
    window's edge."""
    t = EDGE_TILE_PX
    h, w = img.shape
    reach = int(np.ceil(limit / 0.955)) + 1
    rows, cols = np.asarray(rows, dtype=np.intp), np.asarray(cols, dtype=np.intp)
    out = np.empty(rows.shape, dtype=np.float32)
    key = (rows // t) * (-(-w // t)) + cols // t
    order = np.argsort(key, kind="stable")
    bounds = np.flatnonzero(np.diff(key[order])) + 1
    for run in np.split(order, bounds):
        if run.size == 0:
            continue
        r0, c0 = (rows[run[0]] // t) * t, (cols[run[0]] // t) * t
        R0, C0 = max(r0 - reach, 0), max(c0 - reach, 0)
        R1, C1 = min(r0 + t + reach, h), min(c0 + t + reach, w)
        d = cv2.distanceTransform(np.ascontiguousarray(img[R0:R1, C0:C1]), cv2.DIST_L2, 3)
        out[run] = d[rows[run] - R0, cols[run] - C0]
    return out


def _half_level(grey: np.ndarray, own, sign: float, threshold: float, background: float) -> float:
    """The particle's half level: midway between its grey just inside its edge and the background next to it
    (``own``: its mask, or the mask's :class:`tracking._band.EdgeBand`).

    Inside: the grey at the edge, extrapolated linearly from the mean over the mask's pixels 1-2 px and
    2-3 px from its edge (3x3-chamfer depth; the interior's mean would be wrong where the speckle thins out
    towards the edge, as the demo's does: blobs centred inside the grain; -0.03 px on its contours, -0.012 px
    left). Background: the median of the window's pixels below ``threshold`` more than 2 px from the mask
    (outside its dilation by OpenCV's 5 x 5 ellipse; ``background``, the frame's, when fewer than 16 such pixels). All in
    the bright-particle convention (the grey ``g = sign * float32(grey)`` and the levels multiplied by the
    sign; :func:`tracking._band.half_level_data` gathers them). An edge rendered by an integrating pixel
    crosses the half level where it lies (to the ±0.06 px of the linear interpolation between pixel centres,
    zero on average), whereas the frame's global threshold sits at a different fraction of each particle's
    contrast (+0.16 px on the demo's bright soft grains, -0.08 px on the darker rigid ones).
    """
    own = EdgeBand.of(own)
    near, far, hist, values = half_level_data(own, grey, sign, threshold)
    if near.size and far.size:
        # the grey at the edge, extrapolated from the two rims 1-2 and 2-3 px deep (mean depths ~1.5 and ~2.5)
        inside = float(1.75 * np.mean(near) - 0.75 * np.mean(far))
    else:
        inside = float(np.mean(sign * grey[own.own].astype(np.float32).astype(np.float64)))
    n = int(hist.sum()) if hist is not None else values.size
    if n < 16:
        return 0.5 * (inside + background)
    if hist is None:
        return 0.5 * (inside + float(np.median(values)))
    # the median of sign * grey from the histogram of grey: exact, as numpy's of the gathered values
    grey_values = np.flatnonzero(hist)
    counts = hist[grey_values]
    if sign < 0:  # ascending g = descending grey
        grey_values, counts = grey_values[::-1], counts[::-1]
    ends = np.cumsum(counts)
    pick = [n // 2] if n % 2 else [n // 2 - 1, n // 2]
    middle = [sign * float(grey_values[np.searchsorted(ends, k, side="right")]) for k in pick]
    return 0.5 * (inside + float(np.mean(middle)))


def _mask_at_level(grey: np.ndarray, own, level: float, sign: float, threshold: float) -> np.ndarray:
    """``own`` made consistent with ``level`` at its edge: pixels of its outer 2 px band (3x3-chamfer depth)
    whose grey is at most ``level`` leave it, pixels next to it between ``level`` and ``threshold`` (below the
    threshold: not another particle's) join it (:func:`tracking._band.mask_at_level`); holes filled, largest
    component kept. Bright-particle convention, as :func:`_half_level`."""
    return _fill_and_keep_largest(mask_at_level(own, grey, sign, level, threshold))


def _merge_split_particles(labels: np.ndarray, min_solidity: float, min_contact: float) -> np.ndarray:
    """Merge pairs of adjacent regions that together look like one particle.

    A dark patch inside a particle can make the watershed cut it in two; two really distinct touching
    particles share a short boundary and their union is markedly non-convex. A pair is merged when the
    boundary it shares is at least ``min_contact`` times the smaller one's equivalent radius and the
    solidity (area / convex-hull area, holes filled) of the union is at least ``min_solidity``.
    """
    for _ in range(8):
        a = np.concatenate([labels[:, :-1].ravel(), labels[:-1, :].ravel()])
        b = np.concatenate([labels[:, 1:].ravel(), labels[1:, :].ravel()])
        keep = (a != b) & (a > 0) & (b > 0)
        if not keep.any():
            return labels
        lo, hi = np.minimum(a[keep], b[keep]), np.maximum(a[keep], b[keep])
        pairs, shared = np.unique(np.stack([lo, hi], 1), axis=0, return_counts=True)
        area = np.bincount(labels.ravel())
        boxes = ndi.find_objects(labels)
        merged = False
        used: set[int] = set()
        for (p, q), n in sorted(zip(map(tuple, pairs), shared, strict=True), key=lambda t: -t[1]):
            if p in used or q in used:
                continue
            r_small = np.sqrt(min(area[p], area[q]) / np.pi)
            if n < min_contact * r_small:
                continue
            bp, bq = boxes[p - 1], boxes[q - 1]
            sl = tuple(slice(min(u.start, v.start), max(u.stop, v.stop)) for u, v in zip(bp, bq, strict=True))
            union = ndi.binary_fill_holes((labels[sl] == p) | (labels[sl] == q))
            solidity = regionprops(union.astype(np.uint8))[0].solidity
            if solidity >= min_solidity:
                labels[labels == q] = p
                used.update((p, q))
                merged = True
                logger.debug("merged regions %d and %d (contact %d px, solidity %.3f)", p, q, n, solidity)
        if not merged:
            return labels
    return labels


def _label_filter(op, labels: np.ndarray, size: int) -> np.ndarray:
    """``ndi.maximum_filter(labels, size)`` (``op=cv2.dilate``) or ``ndi.minimum_filter`` (``cv2.erode``) of
    integer labels, through OpenCV on their float32 copy (exact below 2**24; ndimage's default "reflect"
    border adds only values already in each window, as OpenCV's default border does)."""
    if labels.size and int(labels.max()) >= 2**24:
        return (ndi.maximum_filter if op is cv2.dilate else ndi.minimum_filter)(labels, size)
    return op(labels.astype(np.float32), np.ones((size, size), np.uint8)).astype(labels.dtype)


def _power_split(labels: np.ndarray, *, band: int = 3, iterations: int = 2) -> np.ndarray:
    """Re-split the pixels near contacts along the power lines of the particles' equivalent circles.

    Within ``band`` px of a boundary between two labels, a pixel goes to the label minimising the power
    distance ``|x - c|^2 - r^2`` (``c``: centroid, ``r``: equivalent radius). For touching disks the power
    line is their common tangent, where the watershed of a discrete distance transform only gets within a
    pixel or so. Two passes (the circles are re-measured after the first).
    """
    labels = labels.copy()
    n = int(labels.max())
    if n < 2:
        return labels
    big = n + 1
    size = 2 * band + 1
    # particles cut by the frame edge have no meaningful circle: their contacts are left as they are
    cut = np.zeros(big + 1, dtype=bool)
    cut[np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))] = True
    cut[0] = False
    h, w = labels.shape
    rows = np.repeat(np.arange(h, dtype=np.float64), w)  # each pixel's row and column, made once
    cols = np.tile(np.arange(w, dtype=np.float64), h)
    for _ in range(iterations):
        # ndi.sum_labels and ndi.center_of_mass of ones: sums of integers, exact in float64 in any order
        flat = labels.ravel()
        area = np.bincount(flat, minlength=n + 1)[1 : n + 1].astype(np.float64)
        with np.errstate(invalid="ignore", divide="ignore"):  # labels emptied by a merge give NaN: never chosen
            cy = np.bincount(flat, weights=rows, minlength=n + 1)[1:] / area
            cx = np.bincount(flat, weights=cols, minlength=n + 1)[1:] / area
        r2 = area / np.pi
        filled = np.where(labels == 0, big, labels)
        hi3, lo3 = _label_filter(cv2.dilate, labels, 3), _label_filter(cv2.erode, filled, 3)
        contact = (labels > 0) & (hi3 != lo3)
        contact &= lo3 != big
        contact |= (labels > 0) & (hi3 != labels) & (lo3 == labels)
        zone = cv2.dilate(contact.view(np.uint8), np.ones((size, size), np.uint8)).view(bool) & (labels > 0)
        yy, xx = np.nonzero(zone)
        if yy.size == 0:
            return labels
        cur = labels[yy, xx]
        best = cur.copy()

        def power(lab: np.ndarray, xx=xx, yy=yy, cx=cx, cy=cy, r2=r2) -> np.ndarray:
            k = lab - 1
            return (xx - cx[k]) ** 2 + (yy - cy[k]) ** 2 - r2[k]

        best_pow = power(best)
        for cand in (_label_filter(cv2.dilate, labels, size)[yy, xx], _label_filter(cv2.erode, filled, size)[yy, xx]):
            cand = np.where((cand > 0) & (cand != big) & ~cut[cand] & ~cut[cur], cand, cur)
            pw = power(cand)
            better = pw < best_pow
            best = np.where(better, cand, best)
            best_pow = np.where(better, pw, best_pow)
        if np.array_equal(best, cur):
            break
        labels[yy, xx] = best
    return labels


def _split(fg: np.ndarray, min_radius: float | None, split_depth: float) -> tuple[np.ndarray, float]:
    """Watershed labels of the foreground and the minimum radius used (in the level's pixels).

    Holes smaller than a disk of a quarter of ``min_radius`` are filled for the distance transform and the
    watershed; larger ones (pores between touching particles, regions enclosed by rings of particles, and
    large dark patches inside particles) are not, so they do not merge the particles around them. A
    particle cut in two around a large patch is put together again by :func:`_merge_split_particles`.
    The filled pixels go back to the background afterwards; each particle's own holes are filled per
    particle by the caller.
    """
    filled = ndi.binary_fill_holes(fg)
    holes, nh = ndi.label(filled & ~fg)
    size = np.bincount(holes.ravel())
    size[0] = 0
    del filled
    if min_radius is None:
        # the size estimate ignores holes above 1/1000 of the frame (regions enclosed by rings of particles)
        fill = size <= 1e-3 * fg.size
        fill[0] = False
        est = fg | fill[holes]
        inside = ndi.distance_transform_edt(est)[est]
        min_radius = 0.35 * float(np.percentile(inside, 99.5)) if inside.size else 1.0
        del est, inside
    work = fg
    if nh:
        fill = size <= np.pi * (0.25 * float(min_radius)) ** 2
        fill[0] = False
        work = fg | fill[holes]
    del holes
    dist = ndi.distance_transform_edt(work)
    h = max(1.0, split_depth * float(min_radius))
    peaks = h_maxima(dist, h)  # uint8, skimage's pixels (tracking._morphology)
    # maxima of one particle can come as several (diagonal or nearby) pixels: merge those closer than
    # half the smallest radius (the centres of two particles are at least twice that apart)
    peaks = cv2.dilate(peaks, _disk(max(1, int(0.25 * float(min_radius)))))
    markers, n = ndi.label(peaks > 0, structure=np.ones((3, 3)))
    logger.debug("watershed: %d markers (h = %.2f px)", n, h)
    labels = np.ascontiguousarray(_flood(dist, work, markers.astype(np.int32, copy=False)))
    labels[~fg] = 0
    labels = _merge_split_particles(labels, 0.95, 0.8)
    labels = _power_split(labels)
    return labels, float(min_radius)


def _morph_blocks(op, img: np.ndarray, kernel: np.ndarray, blocks: np.ndarray, f: int) -> np.ndarray:
    """``op(img, kernel)`` (``cv2.erode`` or ``cv2.dilate``, their default borders) of a full-resolution window
    whose pixels are ``blocks`` (coarse level, bool) repeated ``f`` times along each axis and cut to
    ``img.shape``: the same pixels, from the blocks (:func:`tracking._morphology.block_morphology`, 3 ms on a
    2400-dpi grain's window against 30 ms for OpenCV on the tiles where the result can differ from ``img``,
    and 40 ms on the whole window). Kernels that are not symmetric runs of ones go to OpenCV."""
    fast = block_morphology(blocks, f, img.shape, kernel, op is cv2.dilate)
    return fast if fast is not None else op(img, kernel)


def _split_contacts(fg, near, in_mine, in_other, *, with_distance: bool = False):
    """``near`` without the pixels that the neighbours get: a watershed of the full-resolution distance
    transform, restricted to the band between the eroded interiors (markers: their one-pixel rims), splits
    the shared pixels. With ``with_distance``: ``(near, distance)``."""
    k3 = np.ones((3, 3), np.uint8)
    rim_m = in_mine.view(bool) & ~cv2.erode(in_mine, k3).view(bool)
    rim_o = in_other.view(bool) & ~cv2.erode(in_other, k3).view(bool)
    region = (fg & ~(in_mine | in_other).view(bool)) | rim_m | rim_o
    dist = cv2.distanceTransform(fg.view(np.uint8), cv2.DIST_L2, 5)
    near &= _flood(dist, region, ((1, rim_m), (2, rim_o))) == 1
    return (near, dist) if with_distance else near


#: side of the tiles that hold the pixels a neighbour may claim, px (see :func:`_split_contacts_near`)
CONTACT_TILE_PX = 256


def _split_contacts_near(fg, near, in_mine, in_other, zone) -> np.ndarray:
    """:func:`_split_contacts` worked out only around ``zone`` (the pixels of ``near`` within the neighbours'
    reach, the only ones the split may give away): in the tiles of ``CONTACT_TILE_PX`` px that hold them, each
    group of such tiles computed on its bounding box grown by one tile. Elsewhere ``near`` is kept as it is,
    where the whole window's split also drops the pixels of ``in_mine`` (outside its flood's region): the
    same once joined with ``in_mine``, as :func:`_refine` joins them.

    The whole-window split spent most of its time on the band around every particle in the window (its
    distance transform over the whole window, the flood over the band; 0.15 s of a 2400-dpi grain's 0.65 s),
    where only the contacts matter. Within a grown box the distances of ``zone``'s pixels are the
    whole window's wherever they are below the tile's side (a source outside the box lies at least that far
    away); where one is not (a contact neck wider than a tile), the whole window is split. The flood is cut at
    the box's edge, a tile away from the pixels it decides: a path of the flood through the rest of the
    window, longer than a tile, could have changed one of them; on the 500 Mpx bench frame (73 grains) and
    in the tests no pixel changed."""
    t = CONTACT_TILE_PX
    h, w = zone.shape
    th, tw = -(-h // t), -(-w // t)
    if th <= 3 and tw <= 3:
        return _split_contacts(fg, near, in_mine, in_other)
    pad = np.zeros((th * t, tw * t), dtype=bool)
    pad[:h, :w] = zone
    tiles = pad.reshape(th, t, tw, t).any(axis=(1, 3))
    n, groups = cv2.connectedComponents(cv2.dilate(tiles.view(np.uint8), np.ones((3, 3), np.uint8)), connectivity=8)
    out = near.copy()
    for g in range(1, n):
        rows, cols = np.nonzero(groups == g)
        r0, r1, c0, c1 = rows.min() * t, min((rows.max() + 1) * t, h), cols.min() * t, min((cols.max() + 1) * t, w)
        box = (slice(r0, r1), slice(c0, c1))
        split, dist = _split_contacts(fg[box], near[box].copy(), in_mine[box], in_other[box], with_distance=True)
        if float(dist[zone[box]].max(initial=0.0)) >= 0.95 * t:
            return _split_contacts(fg, near, in_mine, in_other)
        core = (tiles & (groups == g))[rows.min() : rows.max() + 1, cols.min() : cols.max() + 1]
        mine = np.repeat(np.repeat(core, t, axis=0), t, axis=1)[: r1 - r0, : c1 - c0]
        np.copyto(out[box], split, where=mine)
    return out


def _flood(dist: np.ndarray, region: np.ndarray, seeds) -> np.ndarray:
    """``skimage.segmentation.watershed(-dist, markers, mask=region)`` (connectivity 1): the same labels,
    pixel for pixel. ``seeds``: the int32 markers, or pairs ``(label, where)`` that paint them.

    The public function converts, pads and copies every array over the whole window (float64 image, int8 mask,
    int32 markers: 0.5 s on a 2400-dpi grain's 8 Mpx window, where the flood itself visits only the band
    ``region``); here the padded arrays are filled only where the flood reads them (the image at the
    region's pixels, the rest left as allocated; the markers inside the region, as its ``markers * mask``)
    and handed to the same flood, ``watershed_raveled``, with the same raveled marker order and 4-neighbour
    offsets, so its heap runs through the same sequence.
    """
    h, w = region.shape
    mask = np.zeros((h + 2, w + 2), dtype=np.int8)
    mask[1:-1, 1:-1] = region
    image = np.empty((h + 2, w + 2), dtype=np.float64)
    with np.errstate(all="ignore"):  # the masked loop may touch the unfilled pixels (never read)
        np.negative(dist, out=image[1:-1, 1:-1], where=region)
    if isinstance(seeds, np.ndarray):
        out = np.zeros((h + 2, w + 2), dtype=np.int32)
        inner = out[1:-1, 1:-1]
        np.copyto(inner, seeds, where=region)
    else:  # a few labels: uint8 output (the flood copies labels, any integer type)
        out = np.zeros((h + 2, w + 2), dtype=np.uint8 if max(lab for lab, _ in seeds) < 256 else np.int32)
        inner = out[1:-1, 1:-1]
        for label, where in seeds:
            np.copyto(inner, label, where=where & region)
    offsets = np.array([-(w + 2), -1, 1, w + 2], dtype=np.intp)  # skimage's order for connectivity 1
    strides = np.array([w + 2, 1], dtype=np.intp)
    watershed_raveled(image.ravel(), np.flatnonzero(out), offsets, mask.ravel(), strides, 0.0, out.ravel(), False)
    return inner


def _refine(
    reader: FrameReader,
    coarse_labels: np.ndarray,
    region,
    f: int,
    threshold: float,
    sign: float,
    smooth: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[int, int]] | None:
    """Full-resolution mask of one coarse region: ``(mask, grey, smoothed, (x0, y0))`` of its window
    (``smoothed``: the grey window itself, unconverted, when ``smooth`` is 0)."""
    lab = region.label
    cr0, cc0, cr1, cc1 = region.bbox
    pad = 2
    cr0, cc0 = max(cr0 - pad, 0), max(cc0 - pad, 0)
    cr1, cc1 = min(cr1 + pad, coarse_labels.shape[0]), min(cc1 + pad, coarse_labels.shape[1])
    crop = coarse_labels[cr0:cr1, cc0:cc1]
    own = _fill_holes(crop == lab)
    code = np.where(own, 1, np.where(crop > 0, 2, 0)).astype(np.uint8)
    r0, c0 = cr0 * f, cc0 * f
    up = np.repeat(np.repeat(code, f, axis=0), f, axis=1)
    grey = reader.read(r0, r0 + up.shape[0], c0, c0 + up.shape[1])
    up = up[: grey.shape[0], : grey.shape[1]]
    sm = _smooth(grey, smooth) if smooth > 0 else grey
    # grey > threshold on the integers themselves: the same pixels as on their float32 copy
    fg = (sm > threshold) if sign > 0 else (sm < threshold)
    k = _disk(f + 1)
    mine = (up == 1).view(np.uint8)
    other = (up == 2).view(np.uint8)
    in_mine = _morph_blocks(cv2.erode, mine, k, own, f)
    in_other = _morph_blocks(cv2.erode, other, k, code == 2, f)
    near = _morph_blocks(cv2.dilate, mine, k, own, f).view(bool) & ~in_other.view(bool) & fg
    if in_other.any():
        zone = near & _morph_blocks(cv2.dilate, other, k, code == 2, f).view(bool)
        if zone.any():
            near = _split_contacts_near(fg, near, in_mine, in_other, zone)
    mask = _fill_and_keep_largest(in_mine.view(bool) | near)
    return mask, grey, sm, (c0, r0)


def _check_plausible(regions, f: int, thr: float, rmin: float, rmax: float | None, min_radius: float,
                     max_count: int, reader: FrameReader) -> None:
    """ValueError unless the regions kept look like particles: not more than ``max_count`` and a median radius
    of at least ``min_radius`` px (the message names the frame, threshold and radii used)."""
    if not regions:
        return
    radii = np.sqrt(np.array([reg.area for reg in regions], dtype=np.float64) * f * f / np.pi)
    med = float(np.median(radii))
    why = None
    if len(regions) > max_count:
        why = f"{len(regions)} regions, more than max_particles={max_count}"
    elif med < min_radius:
        why = f"{len(regions)} regions of median radius {med:.1f} px, below min_plausible_radius={min_radius:g} px"
    if why is not None:
        where = reader.path if reader.path is not None else "the frame"
        limit = "none" if rmax is None else f"{rmax:g} px"
        raise ValueError(f"segmentation of {where} is implausible: {why} (threshold {thr:.1f}, min radius "
                         f"{rmin:.1f} px, max radius {limit}; set segmentation.threshold, min_radius or "
                         "min_plausible_radius)")


# ---------------------------------------------------------------------------------------------- segment
def segment(
    frame: str | os.PathLike | np.ndarray | FrameReader,
    *,
    threshold: float | None = None,
    dark_particles: bool = False,
    smooth: float = 0.0,
    min_radius: float | None = None,
    max_radius: float | None = None,
    split_depth: float = 0.25,
    coarse_max_side: int = 2048,
    coarse_factor: int | None = None,
    kind_rule: KindRule = KindRule(),
    kinds: Mapping[int, str] | Sequence[str] | Callable[[Particle], str] | None = None,
    channel: int | None = None,
    min_plausible_radius: float = 5.0,
    max_particles: int = 100_000,
    threads: int | None = None,
) -> ParticleTable:
    """Find the particles of a reference frame.

    Parameters
    ----------
    frame : path, ndarray or FrameReader
        The reference frame (any size: huge TIFFs are read by windows).
    threshold : float or None
        Grey threshold between background and particles (frame grey units); ``None``: Otsu's threshold of
        the smoothed (coarse) frame.
    dark_particles : bool
        Particles darker than the background.
    smooth : float
        Gaussian sigma in px (of the working level) applied before thresholding; 0 disables it.
    min_radius, max_radius : float or None
        Keep regions whose area lies between disks of these radii (full-resolution px). ``min_radius``
        also sets the watershed's h-maxima depth. Default ``min_radius``: see the module docstring.
    split_depth : float
        h of the h-maxima markers as a fraction of ``min_radius``.
    coarse_max_side : int
        Frames whose longest side exceeds this are segmented on a block-mean level and refined.
    coarse_factor : int or None
        Force the block size of that level (1: full resolution).
    kind_rule : KindRule
        Default soft/rigid rule.
    kinds : mapping, sequence or callable, optional
        User kind table; overrides ``kind_rule``.
    channel : int or None
        Colour channel of RGB frames (default luma), when ``frame`` is a path.
    min_plausible_radius : float
        The segmentation is refused (ValueError) when the median radius of the regions kept is below this
        (full-resolution px): pure noise, or a threshold in the middle of the speckle, gives thousands of
        specks of a pixel or two. Checked before any region is refined, so the refusal is quick.
    max_particles : int
        The segmentation is refused when more regions than this are kept.
    threads : int or None
        Particles refined at full resolution at the same time (threads: OpenCV, NumPy and the watershed
        release the GIL; each thread reads its windows through its own reader of the file); None: numba's
        thread count. Fewer when their windows would take more than `REFINE_MEMORY_BYTES`. The table does
        not depend on it.

    Returns
    -------
    ParticleTable

    Raises
    ------
    ValueError
        An implausible segmentation, naming the threshold and radii it used.
    """
    reader = open_frame(frame, channel=channel)
    try:
        f = (
            int(coarse_factor)
            if coarse_factor is not None
            else coarse_factor_for(reader.shape, coarse_max_side)
        )
        if f < 1:
            raise ValueError(f"coarse_factor={coarse_factor!r}: must be >= 1")
        level = reader.downsample(f)
        sm = _smooth(level, smooth / f if f > 1 else smooth)
        thr = float(threshold_otsu(sm)) if threshold is None else float(threshold)
        sign = -1.0 if dark_particles else 1.0
        fg = (sign * (sm - thr)) > 0
        fg = cv2.morphologyEx(fg.astype(np.uint8), cv2.MORPH_OPEN, _disk(1)).astype(bool)
        labels, rmin_level = _split(fg, None if min_radius is None else min_radius / f, split_depth)
        rmin = rmin_level * f
        amin = np.pi * rmin**2
        amax = np.inf if max_radius is None else np.pi * float(max_radius) ** 2
        logger.info(
            "segment: %s px frame, level 1/%d, threshold %.1f, min radius %.1f px", reader.shape, f, thr, rmin
        )
        background = float(np.median(sm[~fg])) if (~fg).any() else thr
        regions = [reg for reg in regionprops(labels) if amin <= reg.area * f * f <= amax]
        _check_plausible(regions, f, thr, rmin, max_radius, min_plausible_radius, max_particles, reader)
        readers = ThreadReaders(frame, reader, channel)

        def particle_of(reg) -> Particle | None:
            if f == 1:
                r0, c0, r1, c1 = reg.bbox
                r0, c0 = max(r0 - CONTOUR_MARGIN, 0), max(c0 - CONTOUR_MARGIN, 0)
                r1, c1 = min(r1 + CONTOUR_MARGIN, labels.shape[0]), min(c1 + CONTOUR_MARGIN, labels.shape[1])
                own = _fill_holes(labels[r0:r1, c0:c1] == reg.label)
                return _make_particle(0, own, level[r0:r1, c0:c1], sm[r0:r1, c0:c1], thr, (c0, r0), reader.shape,
                                      background=background, sign=sign)
            mask, grey, smf, origin = _refine(readers.get(), labels, reg, f, thr, sign, smooth)
            return _make_particle(0, mask, grey, smf, thr, origin, reader.shape, background=background,
                                  sign=sign)

        # one region per task, kept in region order: the table does not depend on the number of threads;
        # as many windows at once as fit in REFINE_MEMORY_BYTES
        n_threads = max(1, min(len(regions), _threads(threads)))
        if f > 1 and regions:
            side = max(max(r.bbox[2] - r.bbox[0], r.bbox[3] - r.bbox[1]) + 4 for r in regions) * f
            fit = max(1, int(REFINE_MEMORY_BYTES // (_BYTES_PER_WINDOW_PX * side * side)))
            if fit < n_threads:
                logger.info("segment: %d windows refined at once (of %d threads) to stay within %.1f GB", fit,
                            n_threads, REFINE_MEMORY_BYTES / 1e9)
                n_threads = fit
        try:
            if n_threads == 1:
                made = [particle_of(reg) for reg in regions]
            else:
                with ThreadPoolExecutor(n_threads) as pool:
                    made = list(pool.map(particle_of, regions))
        finally:
            readers.close()
        found = [p for p in made if p is not None and amin <= p.area <= amax]
        del fg, made
        order = np.lexsort(
            (np.array([p.centroid[0] for p in found]), np.array([p.centroid[1] for p in found]))
        )
        found = [replace(found[i], id=j) for j, i in enumerate(order)]
        feats = np.array([p.grey_mean if kind_rule.feature == "mean" else p.grey_std for p in found])
        auto, split = classify(feats, kind_rule)
        found = [replace(p, kind=k) for p, k in zip(found, auto, strict=True)]
        table = ParticleTable(tuple(found), tuple(reader.shape), thr, f)
        if kinds is not None:
            table = table.with_kinds(kinds)
        logger.info(
            "segment: %d particles (%d rigid), kind split %s",
            len(table),
            sum(k == "rigid" for k in table.kinds),
            split,
        )
        return table
    finally:
        if not isinstance(frame, FrameReader):
            reader.close()
