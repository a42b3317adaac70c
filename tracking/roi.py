"""Per-particle regions of interest cut from a frame: what the DIC engine receives.

For particle ``i`` in frame ``k`` with motion ``x = c + t + M (X - c)`` (from :func:`tracking.track.track`),
:func:`extract_roi` returns a :class:`ParticleROI`: a window, the particle's mask in it, and the maps between
ROI pixel coordinates and frame coordinates. Three ways to cut it (``correct=``):

``"none"``
    The frame window around the particle where it is now (its moved bounding box plus ``margin``), pixels
    untouched; ROI -> frame is a translation.
``"translation"``
    A window of the reference ROI's size moved by the centroid's displacement rounded to whole pixels:
    pixels untouched, the particle sits where it sat in the reference ROI to within half a pixel.
``"rigid"``
    The letter's correction of translation and rotation: the ROI is resampled (cubic B-spline,
    ``scipy.ndimage.map_coordinates``) on the reference ROI's grid carried by the particle's rigid motion
    (for soft particles: the rotation of ``M``, not its stretch), so the particle appears as in the
    reference, up to its deformation. float32.

The reference ROI is ``extract_roi(reference_frame, particle)`` (no motion): bounding box plus ``margin``.
The DIC starting guess comes from :meth:`ParticleROI.init_displacement` (in frame or ROI coordinates), the
DIC points inside the particle from :func:`dic_points`.
Coordinates are ``(x, y)`` with ``y`` down (DESIGN.md); ROI pixel ``[i, j]`` is at ROI point ``(j, i)``.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage as ndi

from dic.frames import FrameReader, open_frame
from tracking.motion import ParticleMotion
from tracking.segment import Particle, ParticleTable

__all__ = ["CORRECTIONS", "ParticleROI", "dic_points", "extract_roi", "extract_rois"]

CORRECTIONS = ("none", "translation", "rigid")


@dataclass(frozen=True, eq=False)
class ParticleROI:
    """A particle's window in one frame.

    Attributes
    ----------
    particle : int
        Particle id.
    image : ndarray of shape (h, w)
        The window (frame dtype; float32 for ``correct="rigid"``).
    mask : ndarray of bool, shape (h, w)
        Pixels of the particle: the reference mask carried by the (full) motion.
    to_frame : ndarray of shape (3, 3)
        Homogeneous map of ROI points ``(x, y)`` to frame points.
    motion : ParticleMotion
        Motion reference -> this frame.
    correct : str
        How the ROI was cut (see the module docstring).
    valid : ndarray of bool, shape (h, w)
        False where the ROI lies outside the frame (those pixels are 0).
    """

    particle: int
    image: np.ndarray
    mask: np.ndarray
    to_frame: np.ndarray
    motion: ParticleMotion
    correct: str
    valid: np.ndarray

    @property
    def origin(self) -> np.ndarray:
        """Frame point of ROI pixel ``[0, 0]``."""
        return self.to_frame[:2, 2].copy()

    def roi_to_frame(self, points: np.ndarray) -> np.ndarray:
        """Frame coordinates of ROI points ``(N, 2)``."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        return p @ self.to_frame[:2, :2].T + self.to_frame[:2, 2]

    def frame_to_roi(self, points: np.ndarray) -> np.ndarray:
        """ROI coordinates of frame points ``(N, 2)``."""
        x = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        L = self.to_frame[:2, :2]
        return (x - self.to_frame[:2, 2]) @ np.linalg.inv(L).T

    def init_displacement(
        self, points: np.ndarray, *, reference_roi: ParticleROI | None = None, affine: bool = True
    ) -> np.ndarray:
        """Starting displacement for the DIC engine at reference points.

        Parameters
        ----------
        points : ndarray of shape (N, 2)
            Reference points: frame coordinates of the reference frame, or, with ``reference_roi``, that
            ROI's coordinates.
        reference_roi : ParticleROI, optional
            The particle's reference ROI; the displacement is then ``roi_point_here - point`` in ROI px
            (what a DIC run between the two ROI images needs).
        affine : bool
            Use the full ``M`` (soft particles tracked with the affine model); False: its rotation only.

        Returns
        -------
        ndarray of shape (N, 2)
            Lagrangian ``(u, v)`` in px.
        """
        mo = self.motion if affine else self.motion.rigid_part()
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if reference_roi is None:
            return mo.displacement(p)
        X = reference_roi.roi_to_frame(p)
        return self.frame_to_roi(mo.apply(X)) - p

    def init_gradient(
        self, n: int, *, reference_roi: ParticleROI | None = None, affine: bool = True
    ) -> np.ndarray:
        """Starting displacement gradient ``(n, 2, 2)`` matching :meth:`init_displacement`."""
        mo = self.motion if affine else self.motion.rigid_part()
        G = mo.matrix
        if reference_roi is not None:
            G = np.linalg.inv(self.to_frame[:2, :2]) @ G @ reference_roi.to_frame[:2, :2]
        return np.broadcast_to(G - np.eye(2), (int(n), 2, 2)).copy()


def _carried_mask(particle: Particle, motion: ParticleMotion, to_frame: np.ndarray, shape) -> np.ndarray:
    """Reference mask seen through ``motion``, sampled on the ROI grid (nearest)."""
    x0, y0 = particle.bbox[:2]
    # ROI point -> frame -> reference point -> mask pixel
    H = np.linalg.inv(motion.homogeneous()) @ to_frame
    H = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]]) @ H
    m = particle.mask.astype(np.uint8)
    out = cv2.warpAffine(
        m,
        H[:2].astype(np.float64),
        (int(shape[1]), int(shape[0])),
        flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=0,
    )
    return out.astype(bool)


def extract_roi(
    frame: str | os.PathLike | np.ndarray | FrameReader,
    particle: Particle,
    motion: ParticleMotion | None = None,
    *,
    correct: str = "none",
    margin: int = 16,
) -> ParticleROI:
    """Cut one particle's ROI from a frame (read by window).

    Parameters
    ----------
    frame : path, ndarray or FrameReader
    particle : Particle
        From the reference :class:`~tracking.segment.ParticleTable`.
    motion : ParticleMotion, optional
        The particle's motion to this frame (``Tracks.motion(k, i)``); None: the reference (identity).
    correct : {"none", "translation", "rigid"}
        See the module docstring.
    margin : int
        px around the particle's bounding box.

    Returns
    -------
    ParticleROI
    """
    if correct not in CORRECTIONS:
        raise ValueError(f"correct={correct!r}: must be one of {CORRECTIONS}")
    c = np.asarray(particle.centroid, dtype=np.float64)
    motion = ParticleMotion.identity(c) if motion is None else motion
    if not motion.is_valid:
        raise ValueError(f"particle {particle.id}: motion is not finite (not tracked in this frame?)")
    reader = open_frame(frame)
    try:
        x0, y0, x1, y1 = particle.bbox
        m = int(margin)
        bx0, by0, bx1, by1 = x0 - m, y0 - m, x1 + m, y1 + m
        h, w = by1 - by0, bx1 - bx0
        if correct == "none":
            corners = np.array(
                [[bx0, by0], [bx1 - 1, by0], [bx0, by1 - 1], [bx1 - 1, by1 - 1]], dtype=np.float64
            )
            moved = motion.apply(corners)
            ox, oy = int(np.floor(moved[:, 0].min())), int(np.floor(moved[:, 1].min()))
            w, h = int(np.ceil(moved[:, 0].max())) + 1 - ox, int(np.ceil(moved[:, 1].max())) + 1 - oy
            to_frame = np.array([[1.0, 0, ox], [0, 1.0, oy], [0, 0, 1.0]])
        elif correct == "translation":
            tx, ty = (int(round(v)) for v in motion.translation)
            ox, oy = bx0 + tx, by0 + ty
            to_frame = np.array([[1.0, 0, ox], [0, 1.0, oy], [0, 0, 1.0]])
        else:
            to_frame = motion.rigid_part().homogeneous() @ np.array(
                [[1.0, 0, bx0], [0, 1.0, by0], [0, 0, 1.0]]
            )
        if correct in ("none", "translation"):
            image = reader.read(oy, oy + h, ox, ox + w, fill=0)
            valid = np.zeros((h, w), dtype=bool)
            valid[
                max(-oy, 0) : max(min(h, reader.shape[0] - oy), 0),
                max(-ox, 0) : max(min(w, reader.shape[1] - ox), 0),
            ] = True
        else:
            image, valid = _resample(reader, to_frame, (h, w))
        mask = _carried_mask(particle, motion, to_frame, (h, w)) & valid
        return ParticleROI(particle.id, image, mask, to_frame, motion, correct, valid)
    finally:
        if not isinstance(frame, FrameReader):
            reader.close()


def _resample(
    reader: FrameReader, to_frame: np.ndarray, shape: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """Frame sampled at ``to_frame`` of every ROI pixel (cubic B-spline); float32 and validity."""
    h, w = shape
    jj, ii = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    pts = np.column_stack([jj.ravel(), ii.ravel()]) @ to_frame[:2, :2].T + to_frame[:2, 2]
    pad = 12  # the B-spline prefilter is global: 12 px make the window edge effects negligible (< 1e-6)
    wx0, wy0 = int(np.floor(pts[:, 0].min())) - pad, int(np.floor(pts[:, 1].min())) - pad
    wx1, wy1 = int(np.ceil(pts[:, 0].max())) + pad + 1, int(np.ceil(pts[:, 1].max())) + pad + 1
    win = reader.read(wy0, wy1, wx0, wx1, fill=0).astype(np.float64)
    coef = ndi.spline_filter(win, order=3, mode="mirror")
    vals = ndi.map_coordinates(
        coef, [pts[:, 1] - wy0, pts[:, 0] - wx0], order=3, prefilter=False, mode="mirror"
    )
    valid = (
        (pts[:, 0] >= 0)
        & (pts[:, 1] >= 0)
        & (pts[:, 0] <= reader.shape[1] - 1)
        & (pts[:, 1] <= reader.shape[0] - 1)
    )
    vals[~valid] = 0.0
    return vals.reshape(h, w).astype(np.float32), valid.reshape(h, w)


def extract_rois(
    frame: str | os.PathLike | np.ndarray | FrameReader,
    particles: ParticleTable,
    motions: list[ParticleMotion | None] | None = None,
    *,
    correct: str = "none",
    margin: int = 16,
) -> Iterator[ParticleROI]:
    """Yield the ROI of every particle with a valid motion in one frame (the frame opened once).

    ``motions[i]`` is particle ``i``'s motion (e.g. ``[tracks.motion(k, i) for i in range(n)]``); None or a
    non-finite motion skips the particle. ``motions=None``: the reference frame.
    """
    reader = open_frame(frame)
    try:
        for i, p in enumerate(particles):
            mo = None if motions is None else motions[i]
            if motions is not None and (mo is None or not mo.is_valid):
                continue
            yield extract_roi(reader, p, mo, correct=correct, margin=margin)
    finally:
        if not isinstance(frame, FrameReader):
            reader.close()


def dic_points(mask: np.ndarray, origin, step: int, rim: float) -> tuple[np.ndarray, np.ndarray]:
    """DIC points inside a particle: the nodes of the frame's ``step`` px grid that lie inside ``mask``
    eroded by ``rim`` px, and that eroded mask (the DIC mask: the rim mixes particle and background in the
    deformed frames).

    Parameters
    ----------
    mask : ndarray of bool, shape (h, w)
        The particle in its ROI (e.g. :attr:`ParticleROI.mask` of the reference ROI).
    origin : (float, float)
        Frame point ``(x, y)`` of ROI pixel ``[0, 0]`` (whole pixels): the grid is the frame's, so that
        neighbouring particles' points share one lattice.
    step : int
        Grid spacing, px.
    rim : float
        Band along the particle's edge (and the ROI's border) left out, px.

    Returns
    -------
    points : ndarray of shape (P, 2)
        Frame coordinates ``(x, y)``.
    inner : ndarray of bool, shape (h, w)
        The eroded mask.
    """
    if int(step) < 1:
        raise ValueError(f"step={step!r}: must be >= 1")
    origin = np.asarray(origin, dtype=np.float64)
    # distance to the nearest background pixel (OpenCV's exact L2 transform: ~20x faster than scipy's EDT on
    # a 2400-dpi grain's 9 Mpx ROI); the ROI's border counts as background
    m = np.pad(np.asarray(mask, dtype=np.uint8), 1)
    inner = cv2.distanceTransform(m, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1] > rim
    # the frame's grid nodes in the ROI, read off the eroded mask (row-major order, as np.nonzero gives)
    step = int(step)
    x0, y0 = (-int(origin[0])) % step, (-int(origin[1])) % step
    ys, xs = np.nonzero(inner[y0::step, x0::step])
    if len(xs) == 0:
        return np.empty((0, 2)), inner
    pts = np.column_stack([xs * step + x0, ys * step + y0]).astype(np.float64) + origin
    return pts, inner
