"""Rigid motion of every particle in every frame, relative to the reference frame.

Method (per particle, per frame):

1. **Prediction** from the previous frames: linear extrapolation of the translation and of ``M`` (when that
   fails, once more from the last frame's motion: a grain that jumped in a rearrangement and stopped; see
   :mod:`tracking.motion`) from the last two successfully tracked frames (the last one alone when there is
   only one, identity at the start).
   From the third frame on, the prediction is tried first by the final IC-GN alone (step 5); when that
   converges with a correlation of at least ``predicted_zncc`` the searches of steps 3-4 are skipped (a
   steadily moving particle costs one window read and one IC-GN), and the frame's coarse level is made only
   if some particle needs it.
2. **Out of frame**: when less than ``min_inside`` of the predicted contour lies inside the frame, the
   particle is flagged ``OUT_OF_FRAME`` and skipped.
3. **Coarse level** (frames longer than ``coarse_max_side``): on block-mean images of the reference and
   current frames, a normalised-correlation search of the particle's window (reach ``max_jump`` radii),
   then ECC registration (Evangelidis & Psarakis, ``cv2.findTransformECC``) of the translation only, the
   mask slightly dilated so the particle's silhouette contributes. On a strongly reduced level the speckle
   is averaged away: the silhouette shows the translation, not the rotation of a round particle, so the
   predicted rotation is kept for the finer levels.
4. **Full resolution**: a window of at most ``max_window`` px around the centroid is read from the current
   frame only; ECC runs on a Gaussian pyramid of that window (``cv2.pyrDown``) from the coarsest level
   (side ~``min_level_side``) down to full resolution, restricted to the particle's mask eroded by
   ``erode`` of its radius. Rigid particles use the Euclidean model (translation + rotation); soft ones the
   affine model, whose polar rotation is reported (and whose full ``M`` is kept as a DIC starting guess).
   When the first level correlates poorly (below ``search_below``), a few rotations around the prediction
   (``rotation_search_deg``) are tried and the best one kept.
5. **Finish**: the engine's IC-GN (:func:`dic.register.register_prepared`: the DIC kernel, ZNSSD, cubic
   B-spline, with the particle's mask as one subset of at most ``max_points`` pixels; its reference side
   prepared once, :class:`dic.register.WindowReference`) refines the affine map
   at full resolution; rigid particles keep its polar rotation (about the centroid), soft ones the whole
   map. ECC interpolates bilinearly, which biases sub-pixel results on speckle by a few hundredths of a
   pixel; the B-spline IC-GN does not.
6. **Checks**: an ECC level that fails is skipped (the next level goes on from the current map); IC-GN
   failure -> ``DIVERGED``; final correlation below ``min_zncc`` -> ``LOW_CORRELATION``;
   a result further than ``max_jump`` radii from the prediction -> ``JUMPED``. A soft particle that fails
   them is tried once more: the final IC-GN from the prediction on its core only (the mask within
   ``1 - core_erode`` of its radius of its centroid, or of the template's half side for a grain wider than
   ``max_window``: a grain squeezed between its neighbours deforms most at its contacts, and its whole mask
   no longer fits one affine map; its core still does). Flagged particles get NaN
   for that frame; the others go on, and a flagged particle is tried again in the next frame from its last
   good motion.
7. **Recovery**: a particle that steps 1-6 lose (not one that leaves the frame) moved further than their
   searches reach: in an avalanche grains jump by a radius or more between two piston steps. Its template's
   SIFT keypoints (Lowe 2004, as :mod:`dic.features`) are matched to a region of ``recover_reach`` radii
   around its last pose (block-averaged to ``recover_max_side``), a rotation-translation-scale map is fitted
   by RANSAC, and steps 4-5 run from it (with the last pose's stretch; a soft grain that fails them, from its
   core as in step 6). The result counts when it correlates
   to ``recover_zncc``, lies within a quarter radius of the features' estimate and within the reach, and
   does not sit on another tracked particle (two grains cannot overlap by half their radii); the particle's
   next prediction then starts from there (a jump is not a velocity). Each particle carries its own speckle,
   so a match of its whole template is unambiguous where the correlation is that high.

ECC maximises the zero-normalised correlation under a parametric warp; it is insensitive to brightness and
contrast changes and converges from further away than the IC-GN, which is why it approaches. Reference: G. D. Evangelidis and E. Z. Psarakis, "Parametric image alignment using enhanced
correlation coefficient maximization", IEEE TPAMI 30 (2008) 1858, doi:10.1109/TPAMI.2008.113.

Only windows are read: a frame costs its coarse level (read band by band, when used) plus one window per
particle; images become float32 per window, in window-local coordinates (DESIGN.md).
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from enum import IntEnum

import cv2
import numpy as np

from dic.features import ratio_matches, sift_keypoints
from dic.frames import FrameReader, ThreadReaders, open_frame
from dic.register import WindowReference, register_prepared
from dic.rotation import polar_angle, polar_rotation, rotation_matrix
from tracking._morphology import deeper_than
from tracking.motion import ParticleMotion
from tracking.segment import ParticleTable, coarse_factor_for

__all__ = ["TrackStatus", "TrackSettings", "Tracks", "track"]

logger = logging.getLogger(__name__)

Frame = str | os.PathLike | np.ndarray | FrameReader


class TrackStatus(IntEnum):
    """Outcome of tracking one particle in one frame."""

    OK = 0
    LOW_CORRELATION = 1
    DIVERGED = 2
    JUMPED = 3
    OUT_OF_FRAME = 4


@dataclass(frozen=True, kw_only=True)
class TrackSettings:
    """Options of :func:`track` (lengths in full-resolution px unless said otherwise).

    Parameters
    ----------
    coarse_max_side : int
        Frames whose longest side is above this are first registered on a block-mean level whose longest
        side is at most this.
    max_window : int
        Side of the largest full-resolution window read per particle (centred on its centroid).
    min_level_side : int
        The pyramid's coarsest level has a window side of about this many px.
    search_margin : int
        Margin around the particle's window for the motion left after prediction (px at full resolution).
    erode : float
        Template mask = particle mask eroded by this fraction of the radius (at least 2 px).
    affine_soft : bool
        Track soft particles with the affine model (rotation reported = polar rotation).
    min_zncc : float
        Lowest accepted final correlation.
    max_jump : float
        Largest accepted distance between prediction and result, in particle radii.
    min_inside : float
        Smallest fraction of the predicted contour inside the frame to attempt tracking.
    rotation_search_deg : float
        Half-range of the rotation search (0 disables it).
    search_below : float
        Run the rotation search when the first ECC level correlates below this.
    max_iterations : int
        Iterations of the final IC-GN (the ECC levels use half, at least 10).
    tolerance : float
        The final IC-GN stops when an update moves the border of the particle's subset by less than this (px).
    max_points : int
        The final IC-GN uses at most this many mask pixels (a regular subsample).
    gauss_size : int
        ECC's Gaussian pre-filter (odd kernel size in px, OpenCV's default is 5).
    threads : int or None
        Particles tracked at the same time in a frame (threads); None: numba's thread count. The tracks do
        not depend on it.
    predicted_zncc : float
        From a particle's third frame on (two tracked frames to extrapolate from), the final IC-GN runs
        first from the prediction alone; when it converges with at least this correlation the searches
        (coarse level, pyramid ECC, rotations) are skipped. 1 always searches.
    predicted_points : int
        The IC-GN from the prediction alone uses at most this many mask pixels (a regular subsample): it
        starts within a fraction of a pixel, and a particle's pose from 50 000 pixels is good to ~1e-3 px and
        ~1e-4 deg (``bench/bench_tracking_memory.py``); its cost is a tenth of a frame's searches.
    core_erode : float
        A soft particle that the searches lose is tried once more from its prediction on its core, the mask
        within ``1 - core_erode`` of its radius of its centroid (step 6); 0 disables it.
    recover_reach : float
        A particle that neither the prediction nor its last pose finds (a jump in a rearrangement, beyond
        the searches' ``search_margin`` and ``max_jump``) is looked for within this many radii of its last
        pose by feature matching (step 7 of the module's method); 0 disables it.
    recover_zncc : float
        Lowest final correlation of a particle found by that search (the ordinary ``min_zncc`` is for a
        result near its prediction; a far one must correlate better).
    recover_max_side : int
        The search region is block-averaged to at most this many px per side.
    """

    coarse_max_side: int = 2048
    max_window: int = 1024
    min_level_side: int = 96
    search_margin: int = 24
    erode: float = 0.06
    affine_soft: bool = True
    min_zncc: float = 0.6
    max_jump: float = 0.5
    min_inside: float = 0.9
    rotation_search_deg: float = 3.0
    search_below: float = 0.7
    max_iterations: int = 40
    tolerance: float = 1e-4
    max_points: int = 200_000
    gauss_size: int = 5
    predicted_zncc: float = 0.9
    predicted_points: int = 50_000
    core_erode: float = 0.35
    recover_reach: float = 3.0
    recover_zncc: float = 0.8
    recover_max_side: int = 2048
    threads: int | None = None

    def __post_init__(self) -> None:
        if self.threads is not None and int(self.threads) < 1:
            raise ValueError(f"TrackSettings.threads={self.threads!r}: must be >= 1 or None")
        for name in ("coarse_max_side", "max_window", "min_level_side", "max_iterations", "gauss_size",
                     "predicted_points", "recover_max_side"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"TrackSettings.{name}={getattr(self, name)!r}: must be >= 1")
        if self.gauss_size % 2 == 0:
            raise ValueError(f"TrackSettings.gauss_size={self.gauss_size!r}: must be odd")
        if not 0 <= self.predicted_zncc <= 1:
            raise ValueError(f"TrackSettings.predicted_zncc={self.predicted_zncc!r}: must be in [0, 1]")
        if not 0 <= self.core_erode < 1:
            raise ValueError(f"TrackSettings.core_erode={self.core_erode!r}: must be in [0, 1)")
        if not self.recover_reach >= 0 or not 0 <= self.recover_zncc <= 1:
            raise ValueError(f"TrackSettings: recover_reach={self.recover_reach!r} must be >= 0 and "
                             f"recover_zncc={self.recover_zncc!r} in [0, 1]")
        if self.search_margin < 0 or self.rotation_search_deg < 0 or not 0 < self.min_inside <= 1:
            raise ValueError("TrackSettings: search_margin, rotation_search_deg >= 0 and 0 < min_inside <= 1")


@dataclass(frozen=True, eq=False)
class Tracks:
    """Motion of every particle in every frame (frame 0 of the arrays is the first frame given).

    Attributes
    ----------
    ids : ndarray of shape (N,)
    kinds : tuple of str
    centers : ndarray of shape (N, 2)
        Reference centroids ``c``.
    translation : ndarray of shape (T, N, 2)
        ``t`` per frame (NaN where not tracked).
    matrix : ndarray of shape (T, N, 2, 2)
        ``M`` per frame (rotation, or affine for soft particles with ``affine_soft``).
    zncc : ndarray of shape (T, N)
        Final ECC correlation (1 in the reference frame).
    status : ndarray of shape (T, N)
        :class:`TrackStatus` codes (int8).
    frames : tuple of str
        The frames, as given (arrays appear as ``"<array>"``).
    """

    ids: np.ndarray
    kinds: tuple[str, ...]
    centers: np.ndarray
    translation: np.ndarray
    matrix: np.ndarray
    zncc: np.ndarray
    status: np.ndarray
    frames: tuple[str, ...] = field(default=())

    @property
    def centroid(self) -> np.ndarray:
        """``(T, N, 2)`` centroid positions ``c + t``."""
        return self.centers[None] + self.translation

    @property
    def angle(self) -> np.ndarray:
        """``(T, N)`` polar rotation of ``M``, degrees."""
        return polar_angle(self.matrix)

    @property
    def ok(self) -> np.ndarray:
        """``(T, N)`` True where the status is OK."""
        return self.status == TrackStatus.OK

    def motion(self, frame: int, particle: int) -> ParticleMotion:
        """The :class:`ParticleMotion` of ``particle`` (index) in ``frame``."""
        return ParticleMotion(
            self.centers[particle].copy(),
            self.translation[frame, particle].copy(),
            self.matrix[frame, particle].copy(),
        )


# ------------------------------------------------------------------------------------------------- ECC
def _ecc(template, image, W0, motion, mask, iterations, eps, gauss) -> tuple[float, np.ndarray]:
    """``cv2.findTransformECC`` (the approach) with a copy of ``W0``; returns ``(rho, W)``; raises ``cv2.error``."""
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, int(iterations), float(eps))
    rho, W = cv2.findTransformECC(
        template, image, np.asarray(W0, dtype=np.float32).copy(), motion, crit, mask, int(gauss)
    )
    return float(rho), W


# --------------------------------------------------------------------------------------------- geometry
def _T(origin_x: float, origin_y: float, scale: float) -> np.ndarray:
    """Local pixel -> frame coordinates of a window (origin = frame coords of local pixel [0, 0])."""
    return np.array([[scale, 0.0, origin_x], [0.0, scale, origin_y], [0.0, 0.0, 1.0]])


def _warp_from(H: np.ndarray, T_in: np.ndarray, T_tm: np.ndarray) -> np.ndarray:
    return (np.linalg.inv(T_in) @ H @ T_tm)[:2]


def _frame_from(W: np.ndarray, T_in: np.ndarray, T_tm: np.ndarray) -> np.ndarray:
    W3 = np.vstack([np.asarray(W, dtype=np.float64), [0.0, 0.0, 1.0]])
    return T_in @ W3 @ np.linalg.inv(T_tm)


def _with_linear(W: np.ndarray, centre: np.ndarray, A: np.ndarray) -> np.ndarray:
    """The warp with linear part ``A`` that sends ``centre`` where ``W`` does."""
    W = np.asarray(W, dtype=np.float64)
    q = W[:, :2] @ centre + W[:, 2]
    return np.column_stack([A, q - A @ centre])


def _split_stretch(W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(R, U)`` with ``W[:, :2] = R U``, ``R`` the polar rotation."""
    A = np.asarray(W, dtype=np.float64)[:, :2]
    R = polar_rotation(A)
    return R, R.T @ A


def _ecc_euclidean(tm, tl, cl, W0, mask, centre, iterations, s):
    """Euclidean ECC from ``W0`` with its stretch taken out about ``centre``, then put back."""
    R0, U = _split_stretch(W0)
    rho, W = _ecc(
        tl, cl, _with_linear(W0, centre, R0), cv2.MOTION_EUCLIDEAN, mask, iterations, 1e-5, s.gauss_size
    )
    W = np.asarray(W, dtype=np.float64)
    return rho, _with_linear(W, centre, W[:, :2] @ U)


def _predict(history: list[tuple[int, np.ndarray, np.ndarray]], k: int, c: np.ndarray) -> ParticleMotion:
    if not history:
        return ParticleMotion.identity(c)
    k1, t1, M1 = history[-1]
    if len(history) == 1:
        return ParticleMotion(c, t1.copy(), M1.copy())
    k0, t0, M0 = history[-2]
    a = (k - k1) / float(k1 - k0)
    t = t1 + a * (t1 - t0)
    # extrapolate the rotation angle and the stretch separately (keeps M a proper rotation for rigid ones)
    th1, th0 = float(polar_angle(M1)), float(polar_angle(M0))
    U1 = rotation_matrix(th1).T @ M1
    U0 = rotation_matrix(th0).T @ M0
    M = rotation_matrix(th1 + a * (th1 - th0)) @ (U1 + a * (U1 - U0))
    return ParticleMotion(c, t, M)


# ---------------------------------------------------------------------------------------- per particle
@dataclass
class _Template:
    """Reference data of one particle, prepared once."""

    index: int
    center: np.ndarray
    radius: float
    rigid: bool
    contour: np.ndarray  # (K, 2) subsampled, frame coords
    image: np.ndarray  # full-res template window (native dtype)
    mask: np.ndarray  # uint8 eroded mask on it
    origin: tuple[int, int]  # (x0, y0) of the window
    coarse_image: np.ndarray | None = None
    coarse_mask: np.ndarray | None = None
    coarse_origin: tuple[int, int] | None = None  # coarse pixel (col, row) of [0, 0]
    registration: WindowReference | None = None  # the final IC-GN's reference side, made on first use
    core_registrations: dict = field(default_factory=dict)  # erosion -> the same on the core (`core_reference`)
    features: dict = field(default_factory=dict)  # reduction factor -> (points, descriptors) for _recover

    def reference(self) -> WindowReference:
        """The final IC-GN's reference (B-spline nodes and gradients of ``image`` on ``mask``), made once: each
        frame then prepares only its own window."""
        if self.registration is None:
            centre = self.center - np.array(self.origin, dtype=np.float64)
            self.registration = WindowReference(self.image, self.mask > 0, centre, compact=True)
        return self.registration

    def core_reference(self, erode: float) -> WindowReference | None:
        """The final IC-GN's reference on the particle's core: its mask within ``1 - erode`` of its radius of
        its centroid (None when too few pixels remain). A soft grain pressed by its neighbours deforms most near its
        contacts, at the rim; its core still moves nearly affinely when the whole grain no longer does."""
        if erode not in self.core_registrations:  # made once per erosion (None: too few pixels, also kept)
            # the mask within (1 - erode) of the radius of the centroid; the radius is the window's half side
            # where that is smaller (a grain wider than max_window: its template is its middle)
            centre = self.center - np.array(self.origin, dtype=np.float64)
            hgt, wid = self.mask.shape
            reach = min(self.radius, centre[0], wid - 1 - centre[0], centre[1], hgt - 1 - centre[1])
            yy, xx = np.ogrid[:hgt, :wid]
            core = (self.mask > 0) & ((xx - centre[0]) ** 2 + (yy - centre[1]) ** 2 <= ((1 - erode) * reach) ** 2)
            self.core_registrations[erode] = (WindowReference(self.image, core, centre, compact=True)
                                              if int(np.count_nonzero(core)) >= 64 else None)
        return self.core_registrations[erode]


def _prepare(particle, reader: FrameReader, coarse: np.ndarray | None, f: int, s: TrackSettings) -> _Template:
    x0, y0, x1, y1 = particle.bbox
    mask = particle.mask
    pad = int(s.search_margin)
    cx, cy = (int(round(v)) for v in particle.centroid)
    half = s.max_window // 2
    wx0, wy0 = max(x0 - pad, cx - half), max(y0 - pad, cy - half)
    wx1, wy1 = min(x1 + pad, cx + half), min(y1 + pad, cy + half)
    H, W = reader.shape
    wx0, wy0, wx1, wy1 = max(wx0, 0), max(wy0, 0), min(wx1, W), min(wy1, H)
    image = reader.read(wy0, wy1, wx0, wx1)
    m = np.zeros((wy1 - wy0, wx1 - wx0), dtype=np.uint8)
    # place the particle mask (clipped to the window)
    a0, a1 = max(y0, wy0), min(y1, wy1)
    b0, b1 = max(x0, wx0), min(x1, wx1)
    m[a0 - wy0 : a1 - wy0, b0 - wx0 : b1 - wx0] = mask[a0 - y0 : a1 - y0, b0 - x0 : b1 - x0]
    e = max(2, int(round(s.erode * particle.radius)))
    # the erosion by a disk of e px as a distance threshold (O(pixels) whatever e: cv2.erode with the 171 px
    # ellipse of a 2400-dpi grain took 0.15 s a particle, 11 s of a 73-grain run's first tracked frame); the
    # window's own edge does not erode (cv2.erode's default border): the mask is padded with particle there
    padded = np.pad(m, e + 1, constant_values=1)
    m = deeper_than(padded.view(bool), e)[e + 1 : -(e + 1), e + 1 : -(e + 1)].view(np.uint8)
    if m.sum() < 16:
        m = np.zeros_like(m)
        m[a0 - wy0 : a1 - wy0, b0 - wx0 : b1 - wx0] = mask[a0 - y0 : a1 - y0, b0 - x0 : b1 - x0]
    # the contour points that are the particle's own edge (not where the frame cuts it) tell when it leaves
    cont = np.asarray(particle.contour, dtype=np.float64)
    own = (cont[:, 0] > 0.5) & (cont[:, 1] > 0.5) & (cont[:, 0] < W - 1.5) & (cont[:, 1] < H - 1.5)
    if own.sum() >= 8:
        cont = cont[own]
    step = max(1, len(cont) // 256)
    tmpl = _Template(
        index=particle.id,
        center=np.asarray(particle.centroid, dtype=np.float64),
        radius=float(particle.radius),
        rigid=particle.kind == "rigid",
        contour=cont[::step],
        image=image,
        mask=m,
        origin=(wx0, wy0),
    )
    if coarse is not None:
        cpad = max(4, pad // f + 3)
        ca0, cb0 = max(y0 // f - cpad, 0), max(x0 // f - cpad, 0)
        ca1, cb1 = min(-(-y1 // f) + cpad, coarse.shape[0]), min(-(-x1 // f) + cpad, coarse.shape[1])
        full = np.zeros(((ca1 - ca0) * f, (cb1 - cb0) * f), dtype=np.uint8)
        oy, ox = y0 - ca0 * f, x0 - cb0 * f
        full[oy : oy + mask.shape[0], ox : ox + mask.shape[1]] = mask[
            : full.shape[0] - oy, : full.shape[1] - ox
        ]
        cm = cv2.resize(full.astype(np.float32), (cb1 - cb0, ca1 - ca0), interpolation=cv2.INTER_AREA) > 0.5
        cm = cv2.dilate(cm.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5)))
        tmpl.coarse_image = coarse[ca0:ca1, cb0:cb1].copy()
        tmpl.coarse_mask = cm
        tmpl.coarse_origin = (cb0, ca0)
    return tmpl


def _read_input(
    reader: FrameReader, origin: tuple[int, int], shape: tuple[int, int]
) -> tuple[np.ndarray, tuple]:
    """Window of ``shape`` at ``origin`` (x, y), moved inside the frame when possible."""
    h, w = shape
    H, W = reader.shape
    x0, y0 = origin
    if W >= w:
        x0 = min(max(x0, 0), W - w)
    if H >= h:
        y0 = min(max(y0, 0), H - h)
    return reader.read(y0, y0 + h, x0, x0 + w, fill=0), (x0, y0)


def _inside_fraction(points: np.ndarray, shape: tuple[int, int]) -> float:
    if len(points) == 0:
        return 1.0
    ok = (
        (points[:, 0] >= 0)
        & (points[:, 1] >= 0)
        & (points[:, 0] <= shape[1] - 1)
        & (points[:, 1] <= shape[0] - 1)
    )
    return float(ok.mean())


def _coarse_step(
    tm: _Template, coarse_cur: np.ndarray, H: np.ndarray, f: int, s: TrackSettings
) -> np.ndarray:
    """Refine the frame map ``H`` on the coarse level (Euclidean ECC); returns ``H`` unchanged on failure."""
    h = (f - 1) / 2.0
    cb0, ca0 = tm.coarse_origin
    T_tm = _T(f * cb0 + h, f * ca0 + h, f)
    c = tm.center
    d = (H @ np.array([c[0], c[1], 1.0]))[:2] - c
    shape = tm.coarse_image.shape
    ox, oy = cb0 + int(round(d[0] / f)), ca0 + int(round(d[1] / f))
    # translation search first: on a strongly reduced level the speckle is averaged away and ECC's basin
    # shrinks to a few coarse px, but the silhouette still gives a sharp correlation peak (a piston step
    # moves particles near it by ~47 px, 4 coarse px at 1/13); the search reaches max_jump radii
    shift = _coarse_match(tm.coarse_image, coarse_cur, ox, oy, int(np.ceil(s.max_jump * tm.radius / f)) + 2)
    if shift is not None:
        H = _T(f * shift[0], f * shift[1], 1.0) @ H
        ox, oy = ox + shift[0], oy + shift[1]
    Hc, Wc = coarse_cur.shape
    ox = min(max(ox, 0), max(Wc - shape[1], 0))
    oy = min(max(oy, 0), max(Hc - shape[0], 0))
    cur = np.zeros(shape, dtype=np.float32)
    part = coarse_cur[oy : oy + shape[0], ox : ox + shape[1]]
    cur[: part.shape[0], : part.shape[1]] = part
    T_in = _T(f * ox + h, f * oy + h, f)
    W0 = _warp_from(H, T_in, T_tm)
    # translation only on the coarse level: the silhouette of a round particle does not show its rotation
    # (a Euclidean fit there turns it by ~1 deg at random, ~30 px at the rim of a 2400-dpi grain); the
    # predicted rotation and stretch are kept, and the finer levels measure them
    try:
        rho, W = _ecc(
            tm.coarse_image.astype(np.float32),
            cur,
            W0.astype(np.float32),
            cv2.MOTION_TRANSLATION,
            tm.coarse_mask,
            max(10, s.max_iterations // 2),
            1e-5,
            s.gauss_size,
        )
        W = np.asarray(W, dtype=np.float64)
    except cv2.error as exc:
        logger.debug("particle %d: coarse ECC failed (%s)", tm.index, str(exc).splitlines()[-1])
        return H
    if not np.isfinite(rho) or rho < s.min_zncc:
        return H
    return _frame_from(W, T_in, T_tm)


def _coarse_match(tmpl: np.ndarray, cur: np.ndarray, ox: int, oy: int, reach: int) -> tuple[int, int] | None:
    """Integer shift (coarse px) of ``tmpl`` placed at ``(ox, oy)`` in ``cur`` that maximises the normalised
    correlation within ``reach``; None when the window leaves the frame or the peak is not clear (< 0.5)."""
    h, w = tmpl.shape
    y0, x0 = oy - reach, ox - reach
    y1, x1 = oy + h + reach, ox + w + reach
    if y0 < 0 or x0 < 0 or y1 > cur.shape[0] or x1 > cur.shape[1] or float(tmpl.std()) == 0.0:
        return None
    score = cv2.matchTemplate(cur[y0:y1, x0:x1].astype(np.float32), tmpl.astype(np.float32), cv2.TM_CCOEFF_NORMED)
    _, top, _, (bx, by) = cv2.minMaxLoc(score)
    if top < 0.5:
        return None
    return bx - reach, by - reach


def _register(
    tm: _Template, reader: FrameReader, H: np.ndarray, s: TrackSettings
) -> tuple[np.ndarray, float, TrackStatus]:
    """Pyramid ECC then full-resolution IC-GN from the frame map ``H``; returns ``(H, zncc, status)``."""
    hgt, wid = tm.image.shape
    ox, oy = tm.origin
    mid = np.array([ox + (wid - 1) / 2.0, oy + (hgt - 1) / 2.0, 1.0])
    d = (H @ mid)[:2] - mid[:2]
    cur, (ix, iy) = _read_input(reader, (ox + int(round(d[0])), oy + int(round(d[1]))), (hgt, wid))
    levels = max(0, int(np.floor(np.log2(max(min(hgt, wid), 1) / float(s.min_level_side)))))
    rigid = tm.rigid or not s.affine_soft
    motion = cv2.MOTION_EUCLIDEAN if rigid else cv2.MOTION_AFFINE
    tmpl_pyr = [tm.image.astype(np.float32)]
    cur_pyr = [cur.astype(np.float32)]
    for _ in range(levels):
        tmpl_pyr.append(cv2.pyrDown(tmpl_pyr[-1]))
        cur_pyr.append(cv2.pyrDown(cur_pyr[-1]))
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
    # approach: ECC on the pyramid levels (level 0 only when there is no other)
    for level in range(levels, 0 if levels else -1, -1):
        sc = 2.0**level
        T_tm, T_in = _T(ox, oy, sc), _T(ix, iy, sc)
        tl, cl = tmpl_pyr[level], cur_pyr[level]
        m = np.ascontiguousarray(tm.mask[:: 2**level, :: 2**level][: tl.shape[0], : tl.shape[1]])
        if level:
            m = cv2.erode(m, kernel)
        if int(m.sum()) < 16:
            continue
        W0 = _warp_from(H, T_in, T_tm)
        centre = (np.linalg.inv(T_tm) @ np.array([tm.center[0], tm.center[1], 1.0]))[:2]
        iters = max(10, s.max_iterations // 2)
        top = level == levels
        if top:
            W0 = _match_shift(tm, tl, cl, W0, T_tm, s.search_margin / sc + 2, s.rotation_search_deg)
        # Euclidean first (robust), then the affine model for soft particles, kept if it correlates better
        try:
            rho, W = _ecc_euclidean(tm, tl, cl, W0, m, centre, iters, s)
        except cv2.error as exc:
            rho, W = -1.0, None
            logger.debug(
                "particle %d: ECC failed at level %d (%s)", tm.index, level, str(exc).splitlines()[-1]
            )
        if top and s.rotation_search_deg > 0 and rho < s.search_below:
            rho, W = _rotation_search(tm, tl, cl, m, W0, T_tm, cv2.MOTION_EUCLIDEAN, s, rho, W)
        if W is None or not rho >= s.min_zncc:
            # the levels only approach: a level that does not correlate (a textureless pyramid level, where
            # the fit drifts) is skipped and the next goes on from the current map; the final IC-GN decides
            logger.debug("particle %d: no registration at level %d (zncc %.3f); going on from the current map",
                         tm.index, level, rho)
            continue
        if motion == cv2.MOTION_AFFINE:
            try:
                rho_a, W_a = _ecc(tl, cl, W, motion, m, iters, 1e-5, s.gauss_size)
                if rho_a > rho:
                    rho, W = rho_a, np.asarray(W_a, dtype=np.float64)
            except cv2.error:
                pass
        H = _frame_from(W, T_in, T_tm)
    return _finish(tm, cur, (ix, iy), H, rigid, s)


def _finish(tm: _Template, cur: np.ndarray, at: tuple[int, int], H: np.ndarray, rigid: bool, s: TrackSettings,
            points: int | None = None, reference: WindowReference | None = None):
    """The engine's IC-GN (ZNSSD, cubic B-spline) at full resolution from the frame map ``H``, the particle as
    one subset of at most ``points`` pixels (default ``max_points``), on ``cur`` (the current frame's window at
    ``at``); a rigid particle keeps the rotation of the fitted affine map (its polar rotation), about the
    centroid. Returns ``(H, zncc, status)``."""
    ox, oy = tm.origin
    ix, iy = at
    T_tm, T_in = _T(ox, oy, 1.0), _T(ix, iy, 1.0)
    W0 = _warp_from(H, T_in, T_tm).astype(np.float64)
    centre = tm.center - np.array([ox, oy], dtype=np.float64)
    reg = register_prepared(
        tm.reference() if reference is None else reference,
        cur,
        W0,
        max_iterations=s.max_iterations,
        tolerance=s.tolerance,
        max_pixels=s.max_points if points is None else points,
    )
    if not reg.converged:
        logger.debug("particle %d: IC-GN %s after %d iterations", tm.index, reg.status.name, reg.iterations)
        return H, reg.zncc, TrackStatus.DIVERGED
    W = _with_linear(reg.warp, centre, polar_rotation(reg.warp[:, :2])) if rigid else reg.warp
    return _frame_from(W, T_in, T_tm), reg.zncc, TrackStatus.OK


def _match_shift(
    tm: _Template,
    tl: np.ndarray,
    cl: np.ndarray,
    W0: np.ndarray,
    T_tm: np.ndarray,
    margin: float,
    max_deg: float,
) -> np.ndarray:
    """Coarse search: normalised correlation (``cv2.matchTemplate``) of the square inscribed in the particle,
    turned by a few angles within ``max_deg`` of the prediction, over ``margin`` px around the predicted
    position. Returns ``W0`` with the best shift and rotation, or ``W0`` itself when the prediction scores
    as well (within 0.1)."""
    centre = (np.linalg.inv(T_tm) @ np.array([tm.center[0], tm.center[1], 1.0]))[:2]
    half = int(0.6 * tm.radius / T_tm[0, 0])
    mg = int(np.ceil(margin))
    cx, cy = int(round(centre[0])), int(round(centre[1]))
    if half < 4 or cy - half < 0 or cx - half < 0 or cy + half >= tl.shape[0] or cx + half >= tl.shape[1]:
        return W0
    W0 = np.asarray(W0, dtype=np.float64)
    q = W0[:, :2] @ np.array([cx, cy], dtype=np.float64) + W0[:, 2]
    qx, qy = int(round(q[0])), int(round(q[1]))
    y0, x0 = qy - half - mg, qx - half - mg
    y1, x1 = qy + half + mg + 1, qx + half + mg + 1
    if y0 < 0 or x0 < 0 or y1 > cl.shape[0] or x1 > cl.shape[1]:
        return W0
    region = cl[y0:y1, x0:x1]
    # the template patch as the prediction sees it (rotated by W0's linear part), then turned by each angle
    step = np.degrees(1.0 / (half * np.sqrt(2.0)))
    n = int(np.ceil(max_deg / step)) if max_deg > 0 else 0
    best = (-2.0, 0.0, 0, 0)
    here = -2.0
    side = 2 * half + 1
    for k in range(-n, n + 1):
        a = k * step
        # patch pixel (u, v) (centred) -> template point: centre + (W0_lin R(a))^-1-free form: sample the
        # template where the predicted map, turned by a about the centre, sends the patch grid
        L = W0[:, :2] @ rotation_matrix(a)
        Linv = np.linalg.inv(L)
        M = np.zeros((2, 3))
        M[:, :2] = Linv
        M[:, 2] = centre - Linv @ np.array([half, half], dtype=np.float64)
        patch = cv2.warpAffine(tl, M, (side, side), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
        if float(patch.std()) == 0.0:
            continue
        score = cv2.matchTemplate(region, patch, cv2.TM_CCOEFF_NORMED)
        _, top, _, (bx, by) = cv2.minMaxLoc(score)
        if k == 0:
            here = float(score[mg, mg])
        if top > best[0]:
            best = (float(top), a, bx, by)
    top, a, bx, by = best
    logger.debug(
        "particle %d: match %.3f at (%+d, %+d) and %+.2f deg, %.3f at the prediction",
        tm.index,
        top,
        bx - mg,
        by - mg,
        a,
        here,
    )
    if top < here + 0.1 and here > 0.5:  # the prediction is as good: keep it
        return W0
    # new map: template point p -> q_new + L (p - centre), with q_new the matched position of the centre
    L = W0[:, :2] @ rotation_matrix(a)
    q_new = np.array([x0 + bx + half, y0 + by + half], dtype=np.float64)
    return np.column_stack([L, q_new - L @ centre])


def _rotation_search(tm, tl, cl, m, W0, T_tm, motion, s, rho, W):
    """Try rotations about the centroid around the prediction; keep the best correlation."""
    centre = (np.linalg.inv(T_tm) @ np.array([tm.center[0], tm.center[1], 1.0]))[:2]
    r_level = max(tm.radius / T_tm[0, 0], 4.0)
    step = np.degrees(1.0 / r_level)
    n = int(np.ceil(s.rotation_search_deg / step))
    best_rho, best_W = rho, W
    W03 = np.vstack([W0.astype(np.float64), [0, 0, 1]])
    for k in range(-n, n + 1):
        if k == 0:
            continue
        R = np.eye(3)
        R[:2, :2] = rotation_matrix(k * step)
        R[:2, 2] = centre - R[:2, :2] @ centre
        Wc = (W03 @ R)[:2].astype(np.float32)
        try:
            r, Wk = _ecc(tl, cl, Wc, motion, m, 30, 1e-4, s.gauss_size)
        except cv2.error:
            continue
        if r > best_rho:
            best_rho, best_W = r, Wk
    logger.debug("particle %d: rotation search -> zncc %.3f", tm.index, best_rho)
    return best_rho, best_W


# ---------------------------------------------------------------------------------------------- track
def _name(frame: Frame) -> str:
    if isinstance(frame, np.ndarray):
        return "<array>"
    if isinstance(frame, FrameReader):
        return str(frame.path) if frame.path is not None else "<array>"
    return os.fspath(frame)


def track(
    frames: Sequence[Frame],
    particles: ParticleTable,
    *,
    reference: int | Frame = 0,
    settings: TrackSettings = TrackSettings(),
    channel: int | None = None,
) -> Tracks:
    """Track the translation and rotation of every particle through a sequence.

    Parameters
    ----------
    frames : sequence of path, ndarray or FrameReader
        The frames, in order (e.g. :func:`dic.frames.frame_list`).
    particles : ParticleTable
        Particles of the reference frame (:func:`tracking.segment.segment`).
    reference : int or frame
        Index of the reference frame in ``frames`` (its motion is the identity), or the reference frame
        itself when it is not in ``frames``.
    settings : TrackSettings
    channel : int or None
        Colour channel for RGB frames (default luma).

    Returns
    -------
    Tracks
    """
    s = settings
    n, T = len(particles), len(frames)
    ref_index = reference if isinstance(reference, (int, np.integer)) else None
    ref_frame = frames[int(ref_index)] if ref_index is not None else reference
    ref = open_frame(ref_frame, channel=channel)
    translation = np.full((T, n, 2), np.nan)
    matrix = np.full((T, n, 2, 2), np.nan)
    zncc = np.full((T, n), np.nan)
    status = np.full((T, n), TrackStatus.OK, dtype=np.int8)
    try:
        if tuple(ref.shape) != tuple(particles.frame_shape):
            raise ValueError(
                f"reference frame {ref.shape} differs from the segmented one {particles.frame_shape}"
            )
        f = coarse_factor_for(ref.shape, s.coarse_max_side)
        coarse_ref = ref.downsample(f) if f > 1 else None
        templates = [_prepare(p, ref, coarse_ref, f, s) for p in particles]
        del coarse_ref
        histories: list[list] = [[] for _ in range(n)]
        order = (
            range(T) if ref_index is None else [*range(int(ref_index), T), *range(int(ref_index) - 1, -1, -1)]
        )
        for k in order:
            t0 = time.perf_counter()
            if ref_index is not None and k == int(ref_index) - 1:
                # going backwards from the reference: start again from the identity
                histories = [[(int(ref_index), np.zeros(2), np.eye(2))] for _ in range(n)]
            if ref_index is not None and k == int(ref_index):
                translation[k] = 0.0
                matrix[k] = np.eye(2)
                zncc[k] = 1.0
                for i in range(n):
                    histories[i].append((k, np.zeros(2), np.eye(2)))
                continue
            cur = open_frame(frames[k], channel=channel)
            readers = ThreadReaders(frames[k], cur, channel)
            try:
                if tuple(cur.shape) != tuple(ref.shape):
                    raise ValueError(f"frame {k} has shape {cur.shape}, the reference {ref.shape}")
                coarse_cur = _Lazy(lambda cur=cur: cur.downsample(f).astype(np.float32) if f > 1 else None)
                preds = [_predict(histories[i], k, tm.center) for i, tm in enumerate(templates)]
                known = [len(h) >= 2 for h in histories]

                def one(i, k=k, preds=preds, known=known, readers=readers, coarse_cur=coarse_cur, histories=histories):
                    tm, cur_i = templates[i], readers.get()
                    out = _track_one(tm, cur_i, coarse_cur, preds[i], f, s, predicted=known[i])
                    if out[0] != TrackStatus.OK and known[i]:
                        # a grain that jumped (a rearrangement) and then stops is lost by the extrapolation:
                        # try again (with the searches) from where it was in the last frame
                        back = _predict(histories[i][-1:], k, tm.center)
                        out = _track_one(tm, cur_i, coarse_cur, back, f, s)
                    if out[0] not in (TrackStatus.OK, TrackStatus.OUT_OF_FRAME) and not tm.rigid and s.core_erode > 0:
                        core = _track_core(tm, cur_i, _predict(histories[i], k, tm.center), s)
                        if core[0] == TrackStatus.OK:
                            out = core
                    if out[0] not in (TrackStatus.OK, TrackStatus.OUT_OF_FRAME) and s.recover_reach > 0:
                        # lost beyond the searches: look for it by its features around its last pose
                        rec = _recover(tm, cur_i, _predict(histories[i][-1:], k, tm.center), s)
                        if rec[0] == TrackStatus.OK:
                            return (*rec, True)
                    return (*out, False)

                # particles are independent: a thread each (the kernels and OpenCV release the GIL), results
                # kept in particle order, so the tracks do not depend on the number of threads
                with ThreadPoolExecutor(max(1, min(n, _threads(s)))) as pool:
                    outcomes = list(pool.map(one, range(n)))
                outcomes = _unclaimed(outcomes, templates)
                n_recovered = sum(1 for o in outcomes if o[3])
                for i, tm in enumerate(templates):
                    st, H, rho, recovered = outcomes[i]
                    status[k, i] = st
                    if st == TrackStatus.OK:
                        mo = ParticleMotion.from_homogeneous(H, tm.center)
                        translation[k, i] = mo.translation
                        matrix[k, i] = mo.matrix
                        zncc[k, i] = rho
                        if recovered:  # a jump is not a velocity: the next frame starts from here
                            histories[i] = []
                        histories[i].append((k, mo.translation, mo.matrix))
                        del histories[i][:-2]
                    elif np.isfinite(rho):
                        zncc[k, i] = rho
            finally:
                readers.close()
                if not isinstance(frames[k], FrameReader):
                    cur.close()
            n_searched = coarse_cur.calls
            bad = int(np.sum(status[k] != TrackStatus.OK))
            logger.info(
                "frame %d/%d: %d particles tracked, %d flagged, %d searched, %d recovered (%.2f s)",
                k + 1,
                T,
                n - bad,
                bad,
                n_searched,
                n_recovered,
                time.perf_counter() - t0,
            )
    finally:
        if not isinstance(ref_frame, FrameReader):
            ref.close()
    return Tracks(
        ids=particles.ids,
        kinds=particles.kinds,
        centers=particles.centroids,
        translation=translation,
        matrix=matrix,
        zncc=zncc,
        status=status,
        frames=tuple(_name(fr) for fr in frames),
    )


def _unclaimed(outcomes: list, templates: list[_Template]) -> list:
    """Outcomes with every recovered particle (``outcomes[i][3]``) whose centroid lies within half the sum of
    the radii of another tracked particle's flagged ``JUMPED``: two grains cannot overlap that much, and the
    one found far from its last pose is the likelier mistake."""
    rec = [i for i, o in enumerate(outcomes) if o[3]]
    if not rec:
        return outcomes
    pos = np.full((len(outcomes), 2), np.nan)
    for i, o in enumerate(outcomes):
        if o[0] == TrackStatus.OK:
            pos[i] = ParticleMotion.from_homogeneous(o[1], templates[i].center).centroid
    radius = np.array([tm.radius for tm in templates])
    out = list(outcomes)
    for i in rec:
        d = np.hypot(*(pos - pos[i]).T)
        d[i] = np.inf
        if np.any(d < 0.5 * (radius + radius[i])):
            logger.debug("particle %d: recovered onto another particle; flagged", templates[i].index)
            out[i] = (TrackStatus.JUMPED, None, outcomes[i][2], False)
    return out


def _from_prediction(tm: _Template, cur: FrameReader, H: np.ndarray, s: TrackSettings,
                     reference: WindowReference | None = None):
    """The final IC-GN alone, from the predicted map ``H`` (no search), on ``reference`` (default the whole
    particle's); ``(H, zncc, status)``."""
    hgt, wid = tm.image.shape
    ox, oy = tm.origin
    mid = np.array([ox + (wid - 1) / 2.0, oy + (hgt - 1) / 2.0, 1.0])
    d = (H @ mid)[:2] - mid[:2]
    win, at = _read_input(cur, (ox + int(round(d[0])), oy + int(round(d[1]))), (hgt, wid))
    return _finish(tm, win, at, H, tm.rigid or not s.affine_soft, s, points=s.predicted_points,
                   reference=reference)


def _track_core(tm: _Template, cur: FrameReader, pred: ParticleMotion, s: TrackSettings, **checks):
    """A soft particle that the searches lose while it barely moves (its whole mask no longer deforms
    affinely: a grain squeezed between its neighbours): the final IC-GN from the prediction ``pred`` on its
    core (:meth:`_Template.core_reference`), with the ordinary checks (``checks``: :func:`_checked`'s
    stricter limits, for a recovery). ``(status, H, zncc)``."""
    ref = tm.core_reference(s.core_erode)
    if ref is None:
        return TrackStatus.DIVERGED, None, float("nan")
    H, rho, st = _from_prediction(tm, cur, pred.homogeneous(), s, reference=ref)
    out = _checked(tm, cur, pred, s, H, rho, st, **checks)
    if out[0] == TrackStatus.OK:
        logger.debug("particle %d: tracked on its core (zncc %.3f)", tm.index, rho)
    return out


def _checked(tm: _Template, cur: FrameReader, pred: ParticleMotion, s: TrackSettings, H, rho: float,
             st: TrackStatus, *, min_zncc: float | None = None, max_jump: float | None = None):
    """Step 6's checks of a registration ``(H, rho, st)`` from the prediction ``pred``: ``(status, H, zncc)``
    with ``H`` None unless OK. ``min_zncc`` and ``max_jump`` (radii) default to the settings'."""
    if st != TrackStatus.OK:
        return st, None, rho
    if not np.isfinite(rho) or rho < (s.min_zncc if min_zncc is None else min_zncc):
        return TrackStatus.LOW_CORRELATION, None, rho
    got = ParticleMotion.from_homogeneous(H, tm.center)
    if np.hypot(*(got.translation - pred.translation)) > (s.max_jump if max_jump is None else max_jump) * tm.radius:
        return TrackStatus.JUMPED, None, rho
    if _inside_fraction(got.apply(tm.contour), cur.shape) < s.min_inside:
        return TrackStatus.OUT_OF_FRAME, None, rho
    return TrackStatus.OK, H, rho


def _recover(tm: _Template, cur: FrameReader, last: ParticleMotion, s: TrackSettings):
    """Find a particle lost by the searches (step 7): SIFT keypoints of its template matched to a region of
    ``recover_reach`` radii around its last pose ``last`` (Lowe's ratio test), a rotation-translation-scale map
    fitted robustly (RANSAC), then the ordinary registration (:func:`_register`) from that map, with the
    stretch of the last pose. ``(status, H, zncc)``; the result must correlate to ``recover_zncc``, agree with
    the feature map to a quarter radius and lie within the reach."""
    nan = float("nan")
    reach = s.recover_reach * tm.radius
    c_last = last.centroid
    half = reach + 1.2 * tm.radius
    Hf, Wf = cur.shape
    x0, y0 = max(int(c_last[0] - half), 0), max(int(c_last[1] - half), 0)
    x1, y1 = min(int(np.ceil(c_last[0] + half)) + 1, Wf), min(int(np.ceil(c_last[1] + half)) + 1, Hf)
    if x1 - x0 < 16 or y1 - y0 < 16:
        return TrackStatus.OUT_OF_FRAME, None, nan
    g = max(1, int(np.ceil(max(x1 - x0, y1 - y0) / float(s.recover_max_side))))
    if g not in tm.features:
        img, m = tm.image, tm.mask
        if g > 1:  # the region's block mean (as FrameReader.downsample), the mask's blocks wholly inside it
            hh, ww = img.shape[0] // g * g, img.shape[1] // g * g
            img = cv2.resize(img[:hh, :ww], (ww // g, hh // g), interpolation=cv2.INTER_AREA)
            m = m[:hh, :ww].reshape(hh // g, g, ww // g, g).min(axis=(1, 3))
        pts, desc = sift_keypoints(img, m > 0)
        tm.features[g] = (pts * g + (g - 1) / 2.0 + np.array(tm.origin, dtype=np.float64), desc)
    src_all, d1 = tm.features[g]
    dst_all, d2 = sift_keypoints(cur.downsample(g, band_rows=1024, window=(y0, y1, x0, x1)))
    qi, ti = ratio_matches(d1, d2, 0.8)
    if len(qi) < 6:
        logger.debug("particle %d: recovery matched %d keypoints", tm.index, len(qi))
        return TrackStatus.DIVERGED, None, nan
    src = src_all[qi]
    dst = dst_all[ti] * g + (g - 1) / 2.0 + np.array([x0, y0], dtype=np.float64)
    A, inl = cv2.estimateAffinePartial2D(src.astype(np.float32), dst.astype(np.float32),
                                         ransacReprojThreshold=2.0 * g, maxIters=2000)
    n_in = 0 if inl is None else int(inl.sum())
    if A is None or n_in < 6:
        logger.debug("particle %d: recovery has %d consistent matches", tm.index, n_in)
        return TrackStatus.DIVERGED, None, nan
    A = np.asarray(A, dtype=np.float64)
    c = tm.center
    found = A[:, :2] @ c + A[:, 2]
    R_last = polar_rotation(last.matrix)
    M = polar_rotation(A[:, :2]) @ (R_last.T @ last.matrix)
    start = ParticleMotion(c, found - c, M)
    # step 6's checks, with the recovery's correlation and a quarter radius from the features' estimate; a
    # squeezed soft grain that also jumped and fails them is tried on its core from the features' map, as in step 6
    checks = {"min_zncc": max(s.min_zncc, s.recover_zncc), "max_jump": 0.25}
    st, H, rho = _checked(tm, cur, start, s, *_register(tm, cur, start.homogeneous(), s), **checks)
    if st != TrackStatus.OK and not tm.rigid and s.core_erode > 0:
        st_c, H_c, rho_c = _track_core(tm, cur, start, s, **checks)
        if st_c == TrackStatus.OK:
            st, H, rho = st_c, H_c, rho_c
    got = ParticleMotion.from_homogeneous(H, c) if st == TrackStatus.OK else None
    if st == TrackStatus.OK and np.hypot(*(got.centroid - c_last)) > reach + 0.5 * tm.radius:
        st = TrackStatus.JUMPED
    if st != TrackStatus.OK:
        logger.debug("particle %d: features place it %.1f px from its last pose (%d of %d matches); the "
                     "registration from there: %s, zncc %.3f", tm.index, np.hypot(*(found - c_last)), n_in,
                     len(qi), st.name, rho)
        return st, None, rho
    logger.debug("particle %d: recovered %.1f px from its last pose (%d of %d matches, zncc %.3f)", tm.index,
                 np.hypot(*(got.centroid - c_last)), n_in, len(qi), rho)
    return TrackStatus.OK, H, rho


class _Lazy:
    """A value made on the first call (the frame's coarse level, needed only by the particles that search);
    ``calls`` counts the calls. Thread-safe."""

    def __init__(self, make):
        self.make, self.calls, self.done, self.value = make, 0, False, None
        self.lock = threading.Lock()

    def __call__(self):
        with self.lock:
            self.calls += 1
            if not self.done:
                self.value, self.done = self.make(), True
            return self.value


def _threads(s: TrackSettings) -> int:
    """Threads tracking the particles of a frame: ``TrackSettings.threads``, or numba's thread count."""
    if s.threads:
        return int(s.threads)
    import numba

    return int(numba.get_num_threads())


def _track_one(tm: _Template, cur: FrameReader, coarse_cur, pred: ParticleMotion, f: int, s: TrackSettings,
               predicted: bool = False):
    """Track one particle in one frame from the prediction ``pred``; ``coarse_cur()`` gives the frame's coarse
    level (made on first use). ``predicted``: ``pred`` extrapolates tracked motion, so the final IC-GN is tried
    from it first, and the searches run only when it does not converge to ``predicted_zncc``."""
    if _inside_fraction(pred.apply(tm.contour), cur.shape) < s.min_inside:
        return TrackStatus.OUT_OF_FRAME, None, float("nan")
    H = pred.homogeneous()
    st = None
    if predicted and s.predicted_zncc < 1.0:
        Hp, rho, st = _from_prediction(tm, cur, H, s)
        if st == TrackStatus.OK and np.isfinite(rho) and rho >= s.predicted_zncc:
            H = Hp
        else:
            logger.debug("particle %d: the prediction alone gives zncc %.3f; searching", tm.index, rho)
            st = None
    if st is None:
        coarse = coarse_cur()
        if coarse is not None:
            H = _coarse_step(tm, coarse, H, f, s)
        H, rho, st = _register(tm, cur, H, s)
    return _checked(tm, cur, pred, s, H, rho, st)
