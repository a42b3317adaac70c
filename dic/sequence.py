"""Image sequences: fixed, incremental and automatic reference updating, in frame-0 (Lagrangian) coordinates.

Every frame ``k`` is correlated with a reference frame ``j`` at the points' current positions in frame
``j``, ``x_j = X + u_0j(X)``; the increment's shape function gives its value and gradient at exactly those
points (no separate interpolation of the increment field). The increments compose as

    u_0k(X) = u_0j(X) + u_jk(X + u_0j(X)),        F_0k = F_jk . F_0j,

and the reference mask is carried to frame ``j`` through the cumulative field. A point that fails stays
flagged (NaN values) and never picks up a neighbour's value; in ``"incremental"`` mode, and in ``"auto"`` mode
once the reference has moved past the frame where it failed, it is lost for good.

Frames are read lazily: at most the reference and the current frame are held (prepared) in memory.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from dic.correlate import Result, correlate_prepared
from dic.image import Prepared, check_image
from dic.settings import Settings
from dic.status import Status

log = logging.getLogger(__name__)

__all__ = ["FrameResult", "correlate_sequence", "read_frame"]

MODES = ("fixed", "incremental", "auto")


@dataclass(frozen=True)
class FrameResult:
    """Cumulative result of one frame, at the reference points ``X`` of frame 0.

    Attributes
    ----------
    frame : int
        Index of the frame in the sequence (0 is the reference).
    points : ndarray of shape (N, 2)
        ``X``, the points in frame 0.
    u, v : ndarray of shape (N,)
        Cumulative displacement from frame 0, px (NaN where not converged).
    grad : ndarray of shape (N, 2, 2)
        Cumulative displacement gradient ``F_0k - I`` with respect to frame-0 coordinates.
    zncc : ndarray of shape (N,)
        ZNCC of the increment that produced the values.
    status : ndarray of shape (N,), int8
        :class:`dic.Status` of the increment (or of the loss of the point).
    iterations : ndarray of shape (N,), int32
    reference : ndarray of shape (N,), int
        Frame each value's last increment was measured against (-1 where no value).
    """

    frame: int
    points: np.ndarray
    u: np.ndarray
    v: np.ndarray
    grad: np.ndarray
    zncc: np.ndarray
    status: np.ndarray
    iterations: np.ndarray
    reference: np.ndarray

    @property
    def converged(self) -> np.ndarray:
        return self.status == Status.CONVERGED

    @property
    def displacement(self) -> np.ndarray:
        return np.column_stack([self.u, self.v])

    @property
    def positions(self) -> np.ndarray:
        """Current positions ``X + u`` in frame ``frame``."""
        return self.points + self.displacement


def read_frame(frame, *, name: str = "frame") -> np.ndarray:
    """An image from an array or a file path (TIFF through tifffile, others through OpenCV), grey only."""
    if isinstance(frame, np.ndarray):
        return check_image(name, frame)
    if isinstance(frame, (str, os.PathLike)):
        p = Path(frame)
        if not p.is_file():
            raise FileNotFoundError(f"{name}: no such file {p}")
        if p.suffix.lower() in (".tif", ".tiff"):
            import tifffile

            img = tifffile.imread(p)
        else:
            import cv2

            img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
            if img is None:
                raise ValueError(f"{name}: cannot read image file {p}")
        return check_image(f"{name} ({p.name})", img)
    raise TypeError(f"{name} must be an array or a file path, got {type(frame).__name__}")


def _measurable(mask: np.ndarray | None, shape, pts: np.ndarray, s: Settings) -> np.ndarray:
    """Points whose subset has enough valid pixels in the reference (frame 0 needs no correlation)."""
    valid = np.ones(shape, np.float64) if mask is None else mask.astype(np.float64)
    frac = ndimage.uniform_filter(valid, s.subset, mode="constant")
    c = np.rint(pts).astype(int)
    return frac[c[:, 1], c[:, 0]] >= s.min_valid_fraction


def _move_mask(mask0: np.ndarray, X: np.ndarray, u: np.ndarray, F: np.ndarray, ok: np.ndarray, reach: float):
    """Frame-0 mask carried to the current frame through the cumulative field at the points.

    Each pixel ``x`` near the moved points is mapped back with the local affine inverse of its nearest
    converged point ``n``: ``X = X_n + F_n^-1 (x - x_n)``, and takes ``mask0`` there (nearest pixel).
    """
    rows, cols = mask0.shape
    out = np.zeros_like(mask0)
    if not ok.any():
        return out
    Xn, xn, Fn = X[ok], X[ok] + u[ok], F[ok]
    lo = np.floor(np.maximum(xn.min(0) - reach, 0)).astype(int)
    hi = np.ceil(np.minimum(xn.max(0) + reach, [cols - 1, rows - 1])).astype(int)
    yy, xx = np.mgrid[lo[1] : hi[1] + 1, lo[0] : hi[0] + 1]
    pix = np.column_stack([xx.ravel(), yy.ravel()]).astype(np.float64)
    dist, j = cKDTree(xn).query(pix, distance_upper_bound=reach)
    near = np.isfinite(dist)
    j = j[near]
    Finv = np.linalg.inv(Fn[j])
    back = Xn[j] + np.einsum("nij,nj->ni", Finv, pix[near] - xn[j])
    bi = np.rint(back).astype(int)
    inside = (bi[:, 0] >= 0) & (bi[:, 0] < cols) & (bi[:, 1] >= 0) & (bi[:, 1] < rows)
    val = np.zeros(len(bi), bool)
    val[inside] = mask0[bi[inside, 1], bi[inside, 0]]
    flat = np.zeros(pix.shape[0], bool)
    flat[np.flatnonzero(near)] = val
    out[lo[1] : hi[1] + 1, lo[0] : hi[0] + 1] = flat.reshape(yy.shape)
    return out


class _Reference:
    """The current reference frame: its prepared image, mask and the points' cumulative state there."""

    def __init__(self, index, prepared, mask, u, F, alive):
        self.index = index
        self.prepared = prepared
        self.mask = mask
        self.u = u  # (N, 2) cumulative displacement from frame 0 to this frame
        self.F = F  # (N, 2, 2) cumulative deformation gradient
        self.alive = alive  # points with a known state here


def correlate_sequence(
    frames: Iterable,
    points,
    *,
    settings: Settings | None = None,
    mask: np.ndarray | None = None,
    reference: str = "auto",
    update_zncc: float = 0.95,
    update_strain: float = 0.05,
) -> Iterator[FrameResult]:
    """Follow ``points`` through a sequence of images; yield one :class:`FrameResult` per frame.

    Parameters
    ----------
    frames : iterable of ndarray or path
        Frame 0 is the reference; read one at a time.
    points : array_like of shape (N, 2)
        Points ``(x, y)`` in frame 0.
    settings : Settings, optional
    mask : ndarray of shape (rows, cols), bool, optional
        Material in frame 0; it moves with the material to every later reference frame.
    reference : {"auto", "fixed", "incremental"}
        ``"fixed"``: every frame against frame 0 (no drift; rigid grains, small strain).
        ``"incremental"``: frame k against frame k-1.
        ``"auto"``: keep the reference until the ZNCC of the converged points (their 5th percentile)
        drops below ``update_zncc``, or their strain increment (95th percentile of the largest principal
        Green-Lagrange strain of ``F_jk``, which ignores rotation) exceeds ``update_strain``; the frame
        where that happens becomes the next reference. Percentiles keep a few noisy edge points from
        moving the reference of all. If points that converged in frame k-1 fail
        against an older reference in frame k, frame k is redone against frame k-1.
    update_zncc, update_strain : float
        Thresholds of ``"auto"``.

    Yields
    ------
    FrameResult
    """
    s = settings if settings is not None else Settings()
    if reference not in MODES:
        raise ValueError(f"reference={reference!r}: must be one of {MODES}")
    it = iter(frames)
    try:
        first = next(it)
    except StopIteration:
        raise ValueError("frames is empty") from None
    img0 = read_frame(first, name="frames[0]")
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"points must have shape (N, 2) holding (x, y), got {pts.shape}")
    n = len(pts)
    if mask is not None:
        mask = np.asarray(mask)
        if mask.dtype != bool or mask.shape != img0.shape:
            raise ValueError(f"mask must be a boolean array of shape {img0.shape}")
    eye = np.broadcast_to(np.eye(2), (n, 2, 2)).copy()
    alive0 = _measurable(mask, img0.shape, pts, s)
    ref = _Reference(0, Prepared(img0, s.order), mask, np.zeros((n, 2)), eye, alive0)
    status0 = np.where(alive0, int(Status.CONVERGED), int(Status.TOO_FEW_VALID)).astype(np.int8)
    zero = np.where(alive0, 0.0, np.nan)
    yield FrameResult(
        0,
        pts,
        zero.copy(),
        zero.copy(),
        np.where(alive0[:, None, None], 0.0, np.nan) * np.ones((n, 2, 2)),
        np.where(alive0, 1.0, np.nan),
        status0,
        np.zeros(n, np.int32),
        np.where(alive0, 0, -1),
    )
    mask0 = mask
    prev = None  # (index, source, u, F, ok) of the previous frame, for "auto"'s fallback
    last_inc = None  # increment of the previous frame against the current reference: the next start
    for k, source in enumerate(it, start=1):
        img = read_frame(source, name=f"frames[{k}]")
        if img.shape != img0.shape:
            raise ValueError(f"frames[{k}] has shape {img.shape}, frame 0 has {img0.shape}")
        cur = Prepared(img, s.order)
        res, inc = _increment(ref, cur, pts, s, last_inc)
        if reference == "auto" and prev is not None and ref.index != prev[0]:
            lost = prev[4] & ~(res.status == Status.CONVERGED)
            if lost.any():
                log.info(
                    "frame %d: %d points lost against frame %d; redoing against frame %d",
                    k,
                    int(lost.sum()),
                    ref.index,
                    prev[0],
                )
                ref = _new_reference(
                    prev[0], Prepared(read_frame(prev[1]), s.order), mask0, pts, prev[2], prev[3], prev[4], s
                )
                res, inc = _increment(ref, cur, pts, s, None)
        ok = res.status == Status.CONVERGED
        F_inc = inc.grad + np.eye(2)
        u = np.where(ok[:, None], ref.u + inc.displacement, np.nan)
        F = np.where(ok[:, None, None], F_inc @ ref.F, np.nan)
        yield FrameResult(
            k,
            pts,
            u[:, 0].copy(),
            u[:, 1].copy(),
            F - np.eye(2),
            res.zncc,
            res.status,
            res.iterations,
            np.where(ok, ref.index, -1),
        )
        move = reference == "incremental"
        if reference == "auto" and ok.any():
            worst_zncc, worst_strain = _update_measures(res.zncc[ok], F_inc[ok])
            move = worst_zncc < update_zncc or worst_strain > update_strain
            if move:
                log.info(
                    "frame %d: reference moves from frame %d (zncc %.3f, strain increment %.3f)",
                    k,
                    ref.index,
                    worst_zncc,
                    worst_strain,
                )
        if move:
            ref = _new_reference(k, cur, mask0, pts, u, F, ok, s)
            # incremental: the last increment predicts the next (steady loading); after an "auto" move
            # the increment spans several frames, so the next frame starts afresh (FFT seeds)
            last_inc = inc if reference == "incremental" else None
        else:
            last_inc = inc
        prev = (k, source if not isinstance(source, np.ndarray) else img, u, F, ok)


def _update_measures(zncc: np.ndarray, F: np.ndarray) -> tuple[float, float]:
    """(5th percentile of ZNCC, 95th percentile of the largest |principal strain| of the increment)."""
    E = 0.5 * (np.swapaxes(F, 1, 2) @ F - np.eye(2))
    principal = np.abs(np.linalg.eigvalsh(E)).max(axis=1)
    return float(np.percentile(zncc, 5)), float(np.percentile(principal, 95))


def _new_reference(index, prepared, mask0, pts, u, F, ok, s: Settings) -> _Reference:
    moved = None
    if mask0 is not None:
        moved = _move_mask(
            mask0, pts, np.nan_to_num(u), np.where(ok[:, None, None], F, np.eye(2)), ok, reach=2.0 * s.subset
        )
    return _Reference(index, prepared, moved, np.nan_to_num(u), np.where(ok[:, None, None], F, np.eye(2)), ok)


def _increment(ref: _Reference, cur: Prepared, pts, s: Settings, last_inc):
    """Correlate the reference with the current frame at the points' positions in the reference.

    Returns the per-point result (status, zncc, iterations over all N points) and the increment as a
    :class:`Result`-like record (displacement and gradient at the positions, NaN where failed).
    """
    n = len(pts)
    rows, cols = ref.prepared.shape
    x_ref = pts + ref.u
    inside = (x_ref[:, 0] >= 0) & (x_ref[:, 0] <= cols - 1) & (x_ref[:, 1] >= 0) & (x_ref[:, 1] <= rows - 1)
    todo = np.flatnonzero(ref.alive & inside)
    # points lost earlier stay NOT_COMPUTED; points carried out of the frame are OUT_OF_BOUNDS
    status = np.full(n, int(Status.NOT_COMPUTED), np.int8)
    status[ref.alive & ~inside] = int(Status.OUT_OF_BOUNDS)
    zncc = np.full(n, np.nan)
    iters = np.zeros(n, np.int32)
    disp = np.full((n, 2), np.nan)
    grad = np.full((n, 2, 2), np.nan)
    if len(todo):
        init = None
        if last_inc is not None:
            # start from the previous frame's increment where it converged, else from a neighbour's
            prev_ok = np.isfinite(last_inc.disp[todo, 0])
            if prev_ok.any():
                src = todo[prev_ok]
                _, j = cKDTree(x_ref[src]).query(x_ref[todo])
                d = src[j]
                g = last_inc.grad[d]
                dd = np.einsum("nij,nj->ni", g, x_ref[todo] - x_ref[d])
                init = np.column_stack([last_inc.disp[d] + dd, g.reshape(-1, 4)])
        r: Result = correlate_prepared(ref.prepared, cur, x_ref[todo], settings=s, mask=ref.mask, init=init)
        status[todo] = r.status
        zncc[todo] = r.zncc
        iters[todo] = r.iterations
        disp[todo] = r.displacement
        grad[todo] = r.grad
    return _Inc(status, zncc, iters), _IncField(disp, grad)


@dataclass(frozen=True)
class _Inc:
    status: np.ndarray
    zncc: np.ndarray
    iterations: np.ndarray


@dataclass(frozen=True)
class _IncField:
    disp: np.ndarray
    grad: np.ndarray

    @property
    def displacement(self) -> np.ndarray:
        return self.disp
