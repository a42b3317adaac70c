"""Image sequences: fixed, incremental and automatic reference updating, in frame-0 (Lagrangian) coordinates.

Every frame ``k`` is correlated with a reference frame ``j`` at the points' current positions in frame
``j``, ``x_j = X + u_0j(X)``; the increment's shape function gives its value and gradient at exactly those
points (no separate interpolation of the increment field). The increments compose as

    u_0k(X) = u_0j(X) + u_jk(X + u_0j(X)),        F_0k = F_jk . F_0j,

and the reference mask is carried to frame ``j`` through the cumulative field. A point that fails stays
flagged (NaN values) and never picks up a neighbour's value; in ``"incremental"`` mode, and in ``"auto"`` mode
once the reference has moved past the frame where it failed, it is lost for good.

Frames may be whole images or :class:`Window` s cut from huge frames (a particle's ROI that follows it):
points and displacements are always in frame coordinates, each window knowing its origin.

:class:`SequenceCorrelator` does the work one frame at a time and can save and restore its state (a run that
resumes gives the same numbers); :func:`correlate_sequence` is the iterator over a whole sequence.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from dic.correlate import check_points, correlate_prepared
from dic.frames import read_image
from dic.image import Prepared, check_image
from dic.kernels.texture import box_sums
from dic.settings import Settings
from dic.status import Status
from dic.strain import green_lagrange, inverse_2x2, local_curvatures

log = logging.getLogger(__name__)

__all__ = ["FrameResult", "SequenceCorrelator", "Window", "correlate_sequence", "read_frame"]

MODES = ("fixed", "incremental", "auto", "mixed")
#: ``adaptive_shape``: the F statistic above which a point's quadratic subset replaces its affine one (the 99.9th
#: percentile of F(6, ~430) is 3.8: an affine subset that fits the field leaves it there 1 time in 1000)
ADAPTIVE_F = 4.0
#: ``adaptive_shape``: an affine subset whose centre the field's curvature would bias by more than this (px) is
#: correlated with the quadratic shape (`SequenceCorrelator._curved`). Not lower: the Laplacian from 12
#: neighbours of a field 0.03 px noisy on a 7 px grid puts ~0.03 px of noise into the predicted bias of a 21 px
#: subset, so that at 0.01 nearly every point took the 12-parameter shape and its noise (mechanical bench, κ 1,
#: 4 px/mm: 0.032 -> 0.049 px rms at light load); at 0.04 the light load is unchanged and the most loaded frame
#: goes 0.086 -> 0.079 px (κ 0.5: 0.118 -> 0.088)
ADAPTIVE_BIAS_PX = 0.04
#: ``switch_shape``: a grain goes over to the quadratic shape when the median over its points of the bias the
#: field's curvature would give an affine subset's centre (`SequenceCorrelator._predicted_bias`) exceeds this,
#: px. The median, not a point's: the curvature estimated from a 0.03 px noisy field puts ~0.03 px of noise into
#: each point's prediction (`ADAPTIVE_BIAS_PX`); a grain's median does not reach 0.04 on noise alone (the
#: mechanical bench's frames up to 2 kPa: 0.032-0.037 px rms with and without the switch), while a loaded soft
#: grain's does. There the quadratic subset's extra noise (0.053 against 0.028 px for 21 px subsets at 4 px/mm)
#: is the smaller error: on kappa 0.5's last frame an ideal affine 21 px subset on the exact field is biased by
#: 0.076 px at the median deep point and 0.19-0.21 px within 14 px of the edge, an ideal quadratic one by
#: 0.036-0.067 px rms
SWITCH_BIAS_PX = 0.04


@dataclass(frozen=True)
class Window:
    """An image cut from a larger frame: ``image[0, 0]`` is the frame pixel at ``origin = (x0, y0)``."""

    image: np.ndarray
    origin: tuple[float, float] = (0.0, 0.0)


@dataclass(frozen=True)
class FrameResult:
    """Cumulative result of one frame, at the reference points ``X`` of frame 0.

    Attributes
    ----------
    frame : int
        Index of the frame in the sequence (0 is the reference).
    points : ndarray of shape (N, 2)
        ``X``, the points in frame 0 (frame coordinates).
    u, v : ndarray of shape (N,)
        Cumulative displacement from frame 0, px (NaN where not converged).
    grad : ndarray of shape (N, 2, 2)
        Cumulative displacement gradient ``F_0k - I`` with respect to frame-0 coordinates.
    zncc : ndarray of shape (N,)
        ZNCC of the increment that produced the values.
    status : ndarray of shape (N,), int8
        :class:`dic.Status` of the increment; points lost in an earlier frame are ``NOT_COMPUTED``.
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


def read_frame(frame, *, name: str = "frame") -> Window:
    """A :class:`Window` from an array, a Window or an image file (read by :func:`dic.frames.read_image`:
    any format it reads, colour made grey by its rule)."""
    if isinstance(frame, Window):
        return Window(check_image(name, frame.image), tuple(float(o) for o in frame.origin))
    if isinstance(frame, np.ndarray):
        return Window(check_image(name, frame))
    if isinstance(frame, (str, os.PathLike)):
        return Window(check_image(f"{name} ({Path(frame).name})", read_image(frame, name=name)))
    raise TypeError(f"{name} must be an array, a Window or a file path, got {type(frame).__name__}")


# ------------------------------------------------------------------------------------------------ helpers
_NO_REACH = np.zeros((1, 1), np.uint8)  # box_sums: no excluded pixels


def _measurable(mask: np.ndarray | None, shape, local: np.ndarray, s: Settings) -> np.ndarray:
    """Points whose subset has enough valid pixels in frame 0 (frame 0 needs no correlation): the subset about
    the pixel nearest each point, counted directly (pixels outside the image count as invalid). Only the
    points' subsets are summed: a whole-window box filter of a 2400-dpi grain's mask cost ~0.14 s a grain."""
    c = np.rint(local).astype(np.int64)
    inside = (c[:, 0] >= 0) & (c[:, 0] < shape[1]) & (c[:, 1] >= 0) & (c[:, 1] < shape[0])
    out = np.zeros(len(c), bool)
    if not inside.any():
        return out
    h = s.subset // 2
    ci = c[inside]
    r0, r1 = np.clip(ci[:, 1] - h, 0, shape[0]), np.clip(ci[:, 1] + h + 1, 0, shape[0])
    c0, c1 = np.clip(ci[:, 0] - h, 0, shape[1]), np.clip(ci[:, 0] + h + 1, 0, shape[1])
    if mask is None:
        count = ((r1 - r0) * (c1 - c0)).astype(np.float64)
    else:
        count, _ = box_sums(np.ascontiguousarray(mask).view(np.uint8), _NO_REACH, r0, r1, c0, c1)
    out[inside] = count >= s.min_valid_fraction * (s.subset * s.subset)
    return out


def _composed(ref: _Reference, disp, grad, ok):
    """The cumulative state ``(u, F)`` of the points after an increment ``(disp, grad)`` from ``ref``'s
    state, NaN where not ``ok``."""
    u = np.where(ok[:, None], ref.u + disp, np.nan)
    F = np.where(ok[:, None, None], (grad + np.eye(2)) @ ref.F, np.nan)
    return u, F


def _move_mask(mask0, origin0, X, u, F, ok, shape, origin, reach: float) -> np.ndarray:
    """Frame-0 mask carried to a window (``shape``, ``origin``) of a later frame by the cumulative field.

    Each pixel ``x`` near the moved points is mapped back with the local affine inverse of its nearest
    converged point ``n``: ``X = X_n + F_n^-1 (x - x_n)``, and takes ``mask0`` there (nearest pixel).
    """
    out = np.zeros(shape, bool)
    if not ok.any():
        return out
    Xn, xn, Fn = X[ok], X[ok] + u[ok], F[ok]
    o = np.asarray(origin, dtype=np.float64)
    lo = np.floor(np.maximum(xn.min(0) - reach - o, 0)).astype(int)
    hi = np.ceil(np.minimum(xn.max(0) + reach - o, [shape[1] - 1, shape[0] - 1])).astype(int)
    if np.any(hi < lo):
        return out
    yy, xx = np.mgrid[lo[1] : hi[1] + 1, lo[0] : hi[0] + 1]
    pix = np.column_stack([xx.ravel(), yy.ravel()]).astype(np.float64) + o
    dist, j = cKDTree(xn).query(pix, distance_upper_bound=reach)
    near = np.isfinite(dist)
    j = j[near]
    # the inverse of each point that serves a pixel, once (not once per pixel it serves: the same bits, 30x
    # faster on a large window; a point that serves none is not inverted, whatever its F)
    used, which = np.unique(j, return_inverse=True)
    back = Xn[j] + np.einsum("nij,nj->ni", inverse_2x2(Fn[used])[which], pix[near] - xn[j])
    bi = np.rint(back - np.asarray(origin0, dtype=np.float64)).astype(int)
    rows0, cols0 = mask0.shape
    inside = (bi[:, 0] >= 0) & (bi[:, 0] < cols0) & (bi[:, 1] >= 0) & (bi[:, 1] < rows0)
    val = np.zeros(len(bi), bool)
    val[inside] = mask0[bi[inside, 1], bi[inside, 0]]
    flat = np.zeros(pix.shape[0], bool)
    flat[np.flatnonzero(near)] = val
    out[lo[1] : hi[1] + 1, lo[0] : hi[0] + 1] = flat.reshape(yy.shape)
    return out


def _update_measures(zncc: np.ndarray, F: np.ndarray) -> tuple[float, float]:
    """(5th percentile of ZNCC, 95th percentile of the largest |principal strain| of the increment).

    The principal strains of the symmetric 2 x 2 ``E`` (`dic.strain.green_lagrange`) in closed form, ``m +- r``
    with ``m = (E11 + E22) / 2``, ``r = hypot((E11 - E22) / 2, E12)``: the largest magnitude is ``|m| + r``
    (LAPACK's batched eigenvalues took 12 ms of a 43 000-point step)."""
    E = green_lagrange(F - np.eye(2))
    e11, e22, e12 = E[:, 0, 0], E[:, 1, 1], E[:, 0, 1]
    principal = np.abs(0.5 * (e11 + e22)) + np.hypot(0.5 * (e11 - e22), e12)
    return float(np.percentile(zncc, 5)), float(np.percentile(principal, 95))


class _Reference:
    """The current reference frame: its prepared window, mask there, and the points' cumulative state."""

    def __init__(self, index, window: Window, prepared: Prepared, mask, u, F, alive):
        self.index = index
        self.window = window
        self.prepared = prepared
        self.mask = mask
        self.u = u  # (N, 2) cumulative displacement from frame 0 to this frame (0 where not alive)
        self.F = F  # (N, 2, 2) cumulative deformation gradient (I where not alive)
        self.alive = alive  # points with a known state here


# -------------------------------------------------------------------------------------------- the engine
class SequenceCorrelator:
    """Correlate a sequence frame by frame (see :func:`correlate_sequence` for the parameters).

    ``step(frame, predicted=None)`` takes the next frame (array, :class:`Window` or path) and returns its
    :class:`FrameResult`. ``predicted``, optional ``(N, 6)`` rows ``(u, v, du/dx, du/dy, dv/dx, dv/dy)``,
    is a guess of the cumulative warp from frame 0 (e.g. a particle's rigid motion from the tracker); it
    replaces the previous frame's increment as the start of the correlation.
    """

    def __init__(
        self,
        first,
        points,
        *,
        settings: Settings | None = None,
        mask: np.ndarray | None = None,
        reference: str = "auto",
        update_zncc: float = 0.95,
        update_strain: float = 0.05,
        adaptive_shape: bool = False,
        switch_shape: bool = False,
    ):
        s = settings if settings is not None else Settings()
        if not isinstance(s, Settings):
            raise TypeError(f"settings must be a dic.Settings, got {type(s).__name__}")
        if reference not in MODES:
            raise ValueError(f"reference={reference!r}: must be one of {MODES}")
        w0 = read_frame(first, name="frames[0]")
        pts = check_points(points)
        if mask is not None:
            mask = np.asarray(mask)
            if mask.dtype != bool or mask.shape != w0.image.shape:
                raise ValueError(f"mask must be a boolean array of the first frame's shape {w0.image.shape}")
        self.settings = s
        self.mode = reference
        self.update_zncc = float(update_zncc)
        self.update_strain = float(update_strain)
        self.adaptive_shape = bool(adaptive_shape)
        self.switch_shape = bool(switch_shape)
        self.quadratic_from = -1  # switch_shape: the frame from which the grain is correlated quadratic
        self.points = pts
        self.mask0 = mask
        self.origin0 = w0.origin
        self.shape0 = w0.image.shape
        n = len(pts)
        alive = _measurable(mask, w0.image.shape, pts - np.asarray(w0.origin), s)
        self.ref = _Reference(0, w0, Prepared(w0.image, s.order), mask, np.zeros((n, 2)), _eye(n), alive)
        self.frame = 0
        self.last_inc: tuple[np.ndarray, np.ndarray] | None = None  # (disp, grad) of the last increment
        self.prev: tuple | None = None  # (index, window, u, F, ok) of the previous frame, for "auto"
        self.alt: _Reference | None = None  # "mixed": the reference of the points the main one has lost
        self._curved_memo: tuple | None = None  # (frame, prev) -> _curved() of that frame
        self._spacing: float | None = None  # the points' spacing, for _predicted_bias

    # ---------------------------------------------------------------------------------------- results
    def first_result(self) -> FrameResult:
        """Frame 0: zero displacement wherever a subset can be measured."""
        n = len(self.points)
        alive = self.ref.alive
        zero = np.where(alive, 0.0, np.nan)
        grad = np.where(alive[:, None, None], 0.0, np.nan) * np.ones((n, 2, 2))
        status = np.where(alive, int(Status.CONVERGED), int(Status.TOO_FEW_VALID)).astype(np.int8)
        return FrameResult(
            0,
            self.points,
            zero.copy(),
            zero.copy(),
            grad,
            np.where(alive, 1.0, np.nan),
            status,
            np.zeros(n, np.int32),
            np.where(alive, 0, -1),
        )

    def step(self, frame, predicted: np.ndarray | None = None) -> FrameResult:
        k = self.frame + 1
        w = read_frame(frame, name=f"frames[{k}]")
        if self.ref.window.origin == (0.0, 0.0) and w.origin == (0.0, 0.0) and w.image.shape != self.shape0:
            raise ValueError(f"frames[{k}] has shape {w.image.shape}, frame 0 has {self.shape0}")
        if self.switch_shape and self.settings.shape == "affine" and self._grain_curved():
            log.info("frame %d: the field bends (median predicted affine bias above %.2f px): quadratic subsets "
                     "from here on", k, SWITCH_BIAS_PX)
            self.settings, self.quadratic_from = replace(self.settings, shape="quadratic"), k
        s = self.settings
        cur = Prepared(w.image, s.order)
        pred = None if predicted is None else np.asarray(predicted, dtype=np.float64)
        if self.mode == "mixed":
            return self._step_mixed(k, w, cur, pred)
        inc = self._increment(cur, w.origin, pred)
        if self.mode == "auto" and self.prev is not None and self.ref.index != self.prev[0]:
            lost = self.prev[4] & (inc[0] != Status.CONVERGED)
            if lost.any():
                j, wj, uj, Fj, okj = self.prev
                log.info(
                    "frame %d: %d points lost against frame %d; redoing against frame %d",
                    k,
                    int(lost.sum()),
                    self.ref.index,
                    j,
                )
                self.ref = self._new_reference(j, wj, Prepared(wj.image, s.order), uj, Fj, okj)
                inc = self._increment(cur, w.origin, pred, use_last=False)
        status, zncc, iters, disp, grad = inc
        ok = status == Status.CONVERGED
        u, F = _composed(self.ref, disp, grad, ok)
        result = FrameResult(
            k,
            self.points,
            u[:, 0].copy(),
            u[:, 1].copy(),
            F - np.eye(2),
            zncc,
            status,
            iters,
            np.where(ok, self.ref.index, -1),
        )
        move = self.mode == "incremental"
        if self.mode == "auto" and ok.any():
            worst_zncc, worst_strain = _update_measures(zncc[ok], grad[ok] + np.eye(2))
            move = worst_zncc < self.update_zncc or worst_strain > self.update_strain
            if move:
                log.info(
                    "frame %d: reference moves from frame %d (zncc %.3f, strain increment %.3f)",
                    k,
                    self.ref.index,
                    worst_zncc,
                    worst_strain,
                )
        if move:
            self.ref = self._new_reference(k, w, cur, u, F, ok)
            # incremental: the last increment predicts the next (steady loading); after an "auto" move the
            # increment spans several frames, so the next frame starts afresh (FFT seeds)
            self.last_inc = (disp, grad) if self.mode == "incremental" else None
        else:
            self.last_inc = (disp, grad)
        self.prev = (k, w, u, F, ok)
        self.frame = k
        return result

    def skip(self) -> FrameResult:
        """A frame that cannot be correlated (e.g. the particle was not tracked there): every point is
        NOT_COMPUTED in it, and the reference state is kept for the next frame."""
        k = self.frame + 1
        n = len(self.points)
        nan = np.full(n, np.nan)
        self.frame = k
        self.prev = None
        return FrameResult(k, self.points, nan.copy(), nan.copy(), np.full((n, 2, 2), np.nan), nan.copy(),
                           np.full(n, int(Status.NOT_COMPUTED), np.int8), np.zeros(n, np.int32), np.full(n, -1))

    def _step_mixed(self, k: int, w: Window, cur: Prepared, pred) -> FrameResult:
        """``"mixed"``: each point keeps the oldest reference it still correlates with (:func:`correlate_sequence`)."""
        s = self.settings
        n = len(self.points)
        status, zncc, iters, disp, grad = self._increment(cur, w.origin, pred)
        ok = status == Status.CONVERGED
        u, F = _composed(self.ref, disp, grad, ok)
        refidx = np.where(ok, self.ref.index, -1)
        with np.errstate(invalid="ignore"):
            good = ok & (zncc >= self.update_zncc)
        self.last_inc = (np.where(ok[:, None], disp, np.nan), np.where(ok[:, None, None], grad, np.nan))

        def take(ref: _Reference, want: np.ndarray) -> np.ndarray:
            """Correlate the points ``want`` (all converged in the previous frame) against ``ref``, each starting
            from its own best estimate (this frame's value where it converged, else the previous frame's); keep
            each result that converges and correlates better than what the point has; returns the points whose
            result correlates to update_zncc."""
            uj, Fj = self.prev[2], self.prev[3]
            guess = np.column_stack([np.where(ok[:, None], u, uj), (np.where(ok[:, None, None], F, Fj)
                                                                    - np.eye(2)).reshape(-1, 4)])
            guess[~want] = 0.0
            st2, z2, it2, d2, g2 = self._increment(cur, w.origin, guess, ref=ref, only=want)
            ok2 = st2 == Status.CONVERGED
            with np.errstate(invalid="ignore"):
                better = want & ok2 & (~ok | (z2 > zncc))
            status[better], zncc[better], iters[better] = st2[better], z2[better], it2[better]
            u[better], F[better] = (a[better] for a in _composed(ref, d2, g2, better))
            refidx[better] = ref.index
            ok[better] = True
            with np.errstate(invalid="ignore"):
                return want & ok2 & (z2 >= self.update_zncc)

        weak = ~good & (self.prev[4] if self.prev is not None else np.zeros(n, bool))
        moved_alt = False
        if weak.any() and self.alt is not None and self.alt.index != self.ref.index:
            weak &= ~take(self.alt, weak & self.alt.alive)
        if weak.any() and self.prev is not None and self.prev[0] not in (
            self.ref.index, self.alt.index if self.alt is not None else -1
        ):
            j, wj, uj, Fj, okj = self.prev
            take(self._new_reference(j, wj, Prepared(wj.image, s.order), uj, Fj, okj), weak & okj)
            moved_alt = True
        on_main = refidx == self.ref.index
        result = FrameResult(k, self.points, u[:, 0].copy(), u[:, 1].copy(), F - np.eye(2), zncc.copy(),
                             status.copy(), iters.copy(), refidx.copy())
        if ok.any() and on_main[ok].mean() < 0.5:
            # most points have left the main reference: this frame becomes the reference of all
            log.info("frame %d: reference moves from frame %d (%d of %d points still on it)", k, self.ref.index,
                     int(on_main[ok].sum()), int(ok.sum()))
            self.ref, self.alt, self.last_inc = self._new_reference(k, w, cur, u, F, ok), None, None
        elif moved_alt:
            # the points that needed the previous frame go on from this one
            self.alt = self._new_reference(k, w, cur, u, F, ok)
        self.prev = (k, w, u, F, ok)
        self.frame = k
        return result

    # ----------------------------------------------------------------------------------------- internals
    def _new_reference(self, index, window: Window, prepared: Prepared, u, F, ok) -> _Reference:
        u0 = np.where(ok[:, None], u, 0.0)
        F0 = np.where(ok[:, None, None], F, np.eye(2))
        moved = None
        if self.mask0 is not None:
            moved = _move_mask(
                self.mask0,
                self.origin0,
                self.points,
                u0,
                F0,
                ok,
                window.image.shape,
                window.origin,
                reach=2.0 * self.settings.subset,
            )
        return _Reference(index, window, prepared, moved, u0, F0, ok.copy())

    def _increment(self, cur: Prepared, origin, predicted, use_last=True, ref: _Reference | None = None,
                   only: np.ndarray | None = None):
        """Correlate the reference (``ref``, default the current one) with ``cur`` at the points' positions in
        the reference frame (only the points ``only``, when given)."""
        ref = self.ref if ref is None else ref
        n = len(self.points)
        o_ref = np.asarray(ref.window.origin, dtype=np.float64)
        x_ref = self.points + ref.u  # frame coordinates in the reference frame
        local = x_ref - o_ref
        rows, cols = ref.prepared.shape
        inside = (
            (local[:, 0] >= 0) & (local[:, 0] <= cols - 1) & (local[:, 1] >= 0) & (local[:, 1] <= rows - 1)
        )
        todo = np.flatnonzero(ref.alive & inside & (True if only is None else only))
        status = np.full(n, int(Status.NOT_COMPUTED), np.int8)
        status[ref.alive & ~inside] = int(Status.OUT_OF_BOUNDS)
        zncc = np.full(n, np.nan)
        iters = np.zeros(n, np.int32)
        disp = np.full((n, 2), np.nan)
        grad = np.full((n, 2, 2), np.nan)
        if len(todo) == 0:
            return status, zncc, iters, disp, grad
        init = None
        if predicted is not None:
            # the increment that takes the reference state to the predicted cumulative warp
            Fp = predicted[todo, 2:].reshape(-1, 2, 2) + np.eye(2)
            Fj = Fp @ inverse_2x2(ref.F[todo])
            init = np.column_stack([predicted[todo, :2] - ref.u[todo], (Fj - np.eye(2)).reshape(-1, 4)])
        elif use_last and self.last_inc is not None:
            ld, lg = self.last_inc
            src = todo[np.isfinite(ld[todo, 0])]
            if len(src):  # start from the last increment where it converged, else from a neighbour's
                _, j = cKDTree(x_ref[src]).query(x_ref[todo])
                d = src[j]
                g = lg[d]
                init = np.column_stack(
                    [ld[d] + np.einsum("nij,nj->ni", g, x_ref[todo] - x_ref[d]), g.reshape(-1, 4)]
                )
        offset = np.asarray(origin, dtype=np.float64) - o_ref
        r = correlate_prepared(
            ref.prepared, cur, local[todo], settings=self.settings, mask=ref.mask, init=init, offset=offset
        )
        status[todo] = r.status
        zncc[todo] = r.zncc
        iters[todo] = r.iterations
        disp[todo] = r.displacement
        grad[todo] = r.grad
        if self.adaptive_shape and self.settings.shape == "affine":
            self._second_order(ref, cur, local, todo, offset, status, zncc, iters, disp, grad)
        return status, zncc, iters, disp, grad

    def _second_order(self, ref: _Reference, cur: Prepared, local, todo, offset, status, zncc, iters, disp, grad):
        """``adaptive_shape``: the points whose affine subset leaves more residual than the noise (ZNSSD
        ``2 (1 - zncc)`` above twice the frame's median) are correlated again with the quadratic shape from the
        affine result, which is kept where it reduces the residual significantly: the F statistic of the 6
        extra parameters on the subset's pixels, ``(z_q - z_a) (n - 12) / (6 (1 - z_q))``, above
        `ADAPTIVE_F`; and the points where the field bends enough to bias an affine centre (:meth:`_curved`),
        which keep the quadratic result wherever it converges. Where the strain varies within a subset (near a
        contact) an affine subset cannot follow the field; elsewhere its 6 parameters are less noisy than 12.
        In a chain of reference updates the curvature does the work: each increment's own misfit is small, so
        the residual criterion alone changed nothing on the mechanical bench (κ 0.5 and 1, 4 px/mm), and
        without its median filter (every point tried) it took the most loaded frame only from 0.118 to
        0.105 px rms where the cumulative curvature took it to 0.088."""
        ok = status[todo] == Status.CONVERGED
        if ok.sum() < 8:
            return
        resid = 1.0 - zncc[todo]
        floor = float(np.median(resid[ok]))
        curved = self._curved()
        bent = ok & curved[todo]
        cand = todo[ok & ((resid > 2.0 * floor) | bent)]
        if len(cand) == 0:
            return
        sq = replace(self.settings, shape="quadratic")
        init = np.column_stack([disp[cand], grad[cand].reshape(-1, 4)])
        q = correlate_prepared(ref.prepared, cur, local[cand], settings=sq, mask=ref.mask, init=init, offset=offset)
        n_px = float(self.settings.subset) ** 2
        with np.errstate(invalid="ignore", divide="ignore"):
            f = (q.zncc - zncc[cand]) * (n_px - 12.0) / (6.0 * np.maximum(1.0 - q.zncc, 1e-12))
        use = (q.status == Status.CONVERGED) & ((f > ADAPTIVE_F) | curved[cand])
        c = cand[use]
        status[c], zncc[c], iters[c] = q.status[use], q.zncc[use], q.iterations[use]
        disp[c], grad[c] = q.displacement[use], q.grad[use]

    def _curved(self) -> np.ndarray:
        """Points where the cumulative field bends enough within a subset that an affine subset's centre is
        biased by more than `ADAPTIVE_BIAS_PX` (:meth:`_predicted_bias`)."""
        with np.errstate(invalid="ignore"):
            return self._predicted_bias() > ADAPTIVE_BIAS_PX

    def _grain_curved(self) -> bool:
        """``switch_shape``: the median of :meth:`_predicted_bias` over the points where it is known exceeds
        `SWITCH_BIAS_PX`."""
        b = self._predicted_bias()
        b = b[np.isfinite(b)]
        return len(b) > 0 and float(np.median(b)) > SWITCH_BIAS_PX

    def _predicted_bias(self) -> np.ndarray:
        """The bias of an affine subset's centre by the cumulative field's curvature, px (NaN where not known):
        that of an affine fit to ``u = u0 + F x + x H x / 2`` over a square of half-side ``h`` is ``h^2 / 6``
        times the Laplacian of ``u``, which the residual does not show (it is a shift of the centre, not a
        misfit) and which a chain of increments accumulates. The Laplacian from a local quadratic fit to the
        previous frame's field within two grid steps (`dic.strain.local_curvatures`: a grid point's 12 nearest
        neighbours; at least 7 points, so that a point on a grain's edge has its fit too)."""
        key = (self.frame, id(self.prev))
        if self._curved_memo is not None and self._curved_memo[0] == key:  # one estimate per frame ("mixed"
            return self._curved_memo[1]  # correlates against up to three references)
        n = len(self.points)
        out = np.full(n, np.nan)
        self._curved_memo = (key, out)
        if self.prev is None:
            return out
        u, ok = self.prev[2], self.prev[4]
        if ok.sum() < 13:
            return out
        if self._spacing is None:  # the points' grid step (they do not change)
            self._spacing = float(np.median(cKDTree(self.points).query(self.points, k=2)[0][:, 1]))
        d2 = local_curvatures(self.points, u, radius=2.0 * self._spacing, valid=ok, min_points=7)
        lap = d2[:, :, 0] + d2[:, :, 2]  # (n, 2): the Laplacian of u and of v
        h = 0.5 * (self.settings.subset - 1)
        out[:] = (h * h / 6.0) * np.hypot(lap[:, 0], lap[:, 1])
        return out

    # ------------------------------------------------------------------------------------ save / restore
    def state(self) -> dict:
        """Arrays and numbers that, with the frames, let :meth:`restore` continue exactly from here."""
        st = {
            "frame": self.frame,
            "ref_index": self.ref.index,
            "ref_origin": np.asarray(self.ref.window.origin),
            "ref_u": self.ref.u,
            "ref_F": self.ref.F,
            "ref_alive": self.ref.alive,
            "has_last": self.last_inc is not None,
            "has_prev": self.prev is not None,
            "has_alt": self.alt is not None,
            "quadratic_from": self.quadratic_from,
        }
        if self.alt is not None:
            st["alt_index"] = self.alt.index
            st["alt_u"], st["alt_F"], st["alt_alive"] = self.alt.u, self.alt.F, self.alt.alive
        if self.last_inc is not None:
            st["last_disp"], st["last_grad"] = self.last_inc
        if self.prev is not None:
            st["prev_index"] = self.prev[0]
            st["prev_origin"] = np.asarray(self.prev[1].origin)
            st["prev_u"], st["prev_F"], st["prev_ok"] = self.prev[2], self.prev[3], self.prev[4]
        return st

    def restore(self, state: dict, window_of: Callable[[int], object]) -> None:
        """Continue from ``state`` (from :meth:`state`); ``window_of(k)`` gives frame ``k`` again."""
        self.quadratic_from = int(state.get("quadratic_from", -1))
        if self.quadratic_from >= 0:
            self.settings = replace(self.settings, shape="quadratic")
        s = self.settings
        ref_w = read_frame(window_of(int(state["ref_index"])), name=f"frames[{int(state['ref_index'])}]")
        u, F, alive = (np.asarray(state[k]) for k in ("ref_u", "ref_F", "ref_alive"))
        if int(state["ref_index"]) == 0:
            self.ref = _Reference(
                0, ref_w, Prepared(ref_w.image, s.order), self.mask0, u, F, alive.astype(bool)
            )
        else:
            self.ref = self._new_reference(
                int(state["ref_index"]), ref_w, Prepared(ref_w.image, s.order), u, F, alive.astype(bool)
            )
        self.frame = int(state["frame"])
        self.last_inc = (
            (np.asarray(state["last_disp"]), np.asarray(state["last_grad"])) if state["has_last"] else None
        )
        if state["has_prev"]:
            j = int(state["prev_index"])
            wj = read_frame(window_of(j), name=f"frames[{j}]")
            self.prev = (
                j,
                wj,
                np.asarray(state["prev_u"]),
                np.asarray(state["prev_F"]),
                np.asarray(state["prev_ok"]).astype(bool),
            )
        else:
            self.prev = None
        self.alt = None
        if state.get("has_alt", False):
            j = int(state["alt_index"])
            wj = read_frame(window_of(j), name=f"frames[{j}]")
            self.alt = self._new_reference(j, wj, Prepared(wj.image, s.order), np.asarray(state["alt_u"]),
                                           np.asarray(state["alt_F"]), np.asarray(state["alt_alive"]).astype(bool))


def _eye(n: int) -> np.ndarray:
    return np.broadcast_to(np.eye(2), (n, 2, 2)).copy()


def correlate_sequence(
    frames: Iterable,
    points,
    *,
    settings: Settings | None = None,
    mask: np.ndarray | None = None,
    reference: str = "auto",
    update_zncc: float = 0.95,
    update_strain: float = 0.05,
    adaptive_shape: bool = False,
    switch_shape: bool = False,
) -> Iterator[FrameResult]:
    """Follow ``points`` through a sequence of images; yield one :class:`FrameResult` per frame.

    Parameters
    ----------
    frames : iterable of ndarray, Window or path
        Frame 0 is the reference; frames are read one at a time. Windows may differ in size and origin.
    points : array_like of shape (N, 2)
        Points ``(x, y)`` in frame 0 (frame coordinates).
    settings : Settings, optional
    mask : ndarray of frame 0's shape, bool, optional
        Material in frame 0; it moves with the material to every later reference frame.
    reference : {"auto", "fixed", "incremental", "mixed"}
        ``"fixed"``: every frame against frame 0 (no drift; rigid grains, small strain).
        ``"incremental"``: frame k against frame k-1.
        ``"auto"``: keep the reference until the ZNCC of the converged points (their 5th percentile)
        drops below ``update_zncc``, or their strain increment (95th percentile of the largest principal
        Green-Lagrange strain of ``F_jk``, which ignores rotation) exceeds ``update_strain``; the frame
        where that happens becomes the next reference. Percentiles keep a few noisy edge points from
        moving the reference of all. If points that converged in frame k-1 fail against an older
        reference in frame k, frame k is redone against frame k-1.
        ``"mixed"``: each point keeps the oldest reference it still correlates with. Every frame is
        correlated against the main reference (frame 0 at first); the points that fail there or correlate
        below ``update_zncc`` (near a contact, where the strain varies within a subset) are correlated
        against a second reference, the frame from which they went on last, and the ones that fail there
        too against the previous frame, which becomes their second reference. The main reference moves
        only when fewer than half of the points are still on it. A reference change adds a link to a
        point's chain of increments, and each link its error: "auto" moves every point each time its worst
        5 % degrade; "mixed" moves only those.
    update_zncc, update_strain : float
        Thresholds of ``"auto"`` (``update_zncc`` also of ``"mixed"``).
    adaptive_shape : bool
        With ``settings.shape`` affine: points whose affine subset leaves a significant residual get the
        quadratic shape (:meth:`SequenceCorrelator._second_order`).
    switch_shape : bool
        With ``settings.shape`` affine: from the first frame where the field bends enough that the median
        point's affine subset would be biased by more than `SWITCH_BIAS_PX`, every point is correlated with
        the quadratic shape (one grain's decision, kept to the end; with ``"mixed"`` the points still on
        frame 0 are then measured from it quadratic, so the bias the affine frames had is not carried on).

    Yields
    ------
    FrameResult
    """
    it = iter(frames)
    try:
        first = next(it)
    except StopIteration:
        raise ValueError("frames is empty") from None
    seq = SequenceCorrelator(
        first,
        points,
        settings=settings,
        mask=mask,
        reference=reference,
        update_zncc=update_zncc,
        update_strain=update_strain,
        adaptive_shape=adaptive_shape,
        switch_shape=switch_shape,
    )
    yield seq.first_result()
    for frame in it:
        yield seq.step(frame)
