"""One particle through the whole sequence: the unit of work of ``dic-run --particles``.

A :class:`ParticleTask` holds everything one particle needs (its reference table entry, its tracked motion
in every frame, the frame paths and the settings) and :func:`correlate_particle` runs it: it reads only
the particle's windows, one frame at a time, so at most two ROIs (reference and current) and their
B-spline data are in memory, whatever the frame size. Tasks are independent: the run does them one after
the other, or sends them to a dask.distributed cluster, and gets the same numbers either way (the task is
deterministic and the results are written by the run, in particle order).

Soft grains go through the large-strain path (``sequence.soft_reference``, automatic reference updating by
default); rigid grains through a fixed reference (no drift, no large-strain machinery). Background pixels
are never correlated: the DIC points lie inside the particle's mask, ``grid.rim`` px from its edge
(:func:`tracking.roi.dic_points`).

A soft grain's visible edge is measured in every frame, in the window the DIC read (no second read): the
offsets from its field's outline (:func:`metrics.deformed_boundary`, ``continuous=True``) to the edge along
its normals (:func:`tracking.edges.edge_offsets`, at the segmentation's threshold), from which the metrics
take its shape (:func:`metrics.edge_outline`). Rigid grains keep the circle their whole field carries.

A frame where the tracker lost the particle (a soft grain squeezed past what one affine map of its
reference template follows, at heavy load) is not skipped when the particle's own field converged in the
frame before: the window is placed by that field's affine fit and the correlation goes on from its last
increment, with every check of an ordinary frame. The stored track still says the tracker lost it.
"""

from __future__ import annotations

import contextlib
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dic.frames import open_frame
from dic.sequence import SequenceCorrelator, Window
from dic.status import Status
from metrics.fields import deformed_boundary
from tracking import dic_points, extract_roi
from tracking.edges import edge_offsets
from tracking.motion import ParticleMotion
from tracking.segment import Particle
from tracking.track import TrackStatus

#: test hook: ``"INDEX:MARKER"`` makes the first process that runs particle INDEX die (``os._exit``) and leave
#: MARKER behind, to check that a cluster run survives a lost worker (the task is run again elsewhere)
KILL_ENV = "DIC_RUN_TEST_KILL_WORKER"


@dataclass(frozen=True)
class ParticleTask:
    """Inputs of one particle's correlation (picklable: it may travel to a worker)."""

    index: int  # position in the particle table
    particle: Particle  # reference table entry (mask, bbox, centroid, contour)
    frames: tuple[str, ...]
    translation: np.ndarray  # (T, 2) tracked t, px
    matrix: np.ndarray  # (T, 2, 2) tracked M
    track_status: np.ndarray  # (T,) TrackStatus codes
    config: object  # pipeline.config.RunConfig
    #: the segmentation's grey level between particles and background (NaN: no edges measured)
    threshold: float = float("nan")


@dataclass
class ParticleResult:
    """What one particle's task returns: its points and, per frame, its fields and timings."""

    index: int
    points: np.ndarray  # (P, 2) reference DIC points, frame px
    u: np.ndarray  # (T, P) px
    v: np.ndarray  # (T, P) px
    grad: np.ndarray  # (T, P, 2, 2) from the subset shape functions
    zncc: np.ndarray  # (T, P)
    status: np.ndarray  # (T, P) dic.Status
    reference: np.ndarray  # (T, P) reference frame of the last increment (-1: none)
    iterations: np.ndarray  # (T, P)
    seconds_io: np.ndarray  # (T,) reading the ROI
    seconds_dic: np.ndarray  # (T,) correlating it
    edge: np.ndarray | None = None  # (T, M) float32 edge offsets along the contour's normals, px (NaN: none
    # seen); None where they are not measured (a rigid grain, metrics.edges off)
    seconds_edge: np.ndarray | None = None  # (T,) finding the edge


@contextlib.contextmanager
def small_pages():
    """numpy's large arrays without transparent huge pages while the block runs (restored after).

    A run allocates and frees arrays of tens of MB per particle and frame (a 2400-dpi grain's window in
    float64); numpy asks the kernel for huge pages for each, and where memory is fragmented the kernel
    compacts it on the spot: stalls of 0.2-0.6 s on one allocation in ten on the 2-core test machine
    (~30 % of the time of preparing a 2895 x 2895 px window, none with ordinary pages). A process-wide numpy
    switch, so the run turns it (and each task, for dask workers), not the library."""
    core = getattr(np, "_core", None) or np.core
    switch = getattr(core.multiarray, "_set_madvise_hugepage", None)
    if switch is None:
        yield
        return
    before = switch(False)
    try:
        yield
    finally:
        switch(before)


def _motion(task: ParticleTask, k: int) -> ParticleMotion | None:
    if k == 0:
        return None
    if task.track_status[k] != TrackStatus.OK:
        return None
    mo = ParticleMotion(np.asarray(task.particle.centroid, dtype=np.float64), task.translation[k], task.matrix[k])
    return mo if mo.is_valid else None


#: fewest converged points of the last frame that place a window the tracker could not (:func:`_field_motion`)
FIELD_MOTION_POINTS = 6


def _field_motion(particle: Particle, points: np.ndarray, res: ParticleResult, j: int) -> ParticleMotion | None:
    """The particle's affine motion in frame ``j`` from its own DIC field there: the least-squares
    ``u(X) = t + (M - I)(X - c)`` over its converged points (None with fewer than `FIELD_MOTION_POINTS` or
    a degenerate fit)."""
    ok = (res.status[j] == Status.CONVERGED) & np.isfinite(res.u[j]) & np.isfinite(res.v[j])
    if int(ok.sum()) < FIELD_MOTION_POINTS:
        return None
    c = np.asarray(particle.centroid, dtype=np.float64)
    d = points[ok] - c
    A = np.column_stack([np.ones(len(d)), d])
    sol, _, rank, _ = np.linalg.lstsq(A, np.column_stack([res.u[j][ok], res.v[j][ok]]), rcond=None)
    if rank < 3:
        return None
    mo = ParticleMotion(c, sol[0].copy(), np.eye(2) + sol[1:].T)
    return mo if mo.is_valid else None


def _read_window(task: ParticleTask, k: int, mo: ParticleMotion | None, margin: int) -> Window:
    """The particle's window in frame ``k``, placed by the motion ``mo`` (None: the reference's)."""
    reader = open_frame(task.frames[k])
    try:
        roi = extract_roi(reader, task.particle, mo, correct="none", margin=margin)
    finally:
        reader.close()
    o = roi.to_frame[:2, 2]
    return Window(roi.image, (float(o[0]), float(o[1])))


def _start(mo: ParticleMotion, points: np.ndarray) -> np.ndarray:
    """Start of every point from the tracked motion ``mo``: rows ``(u, v, du/dx, du/dy, dv/dx, dv/dy)``."""
    return np.column_stack([mo.displacement(points), mo.gradient(len(points)).reshape(-1, 4)])


def correlate_particle(task: ParticleTask) -> ParticleResult:
    """Correlate one particle in every frame (see the module docstring)."""
    with small_pages():
        return _correlate_particle(task)


def _correlate_particle(task: ParticleTask) -> ParticleResult:
    _maybe_die(task.index)
    cfg = task.config
    n = len(task.frames)
    t = time.perf_counter()
    reader = open_frame(task.frames[0])
    try:
        roi = extract_roi(reader, task.particle, None, correct="none", margin=cfg.grid.roi_margin)
    finally:
        reader.close()
    origin = roi.to_frame[:2, 2].copy()
    points, inner = dic_points(roi.mask, origin, cfg.grid.step, cfg.grid.rim)
    io0 = time.perf_counter() - t
    p = len(points)
    res = ParticleResult(
        task.index, points,
        u=np.full((n, p), np.nan), v=np.full((n, p), np.nan), grad=np.full((n, p, 2, 2), np.nan),
        zncc=np.full((n, p), np.nan), status=np.zeros((n, p), np.int8), reference=np.full((n, p), -1, np.int32),
        iterations=np.zeros((n, p), np.int32), seconds_io=np.zeros(n), seconds_dic=np.zeros(n),
        seconds_edge=np.zeros(n),
    )
    res.seconds_io[0] = io0
    if p == 0:
        return res
    edges = task.particle.kind == "soft" and np.isfinite(task.threshold)
    if edges:  # nothing stored for a rigid grain, or with metrics.edges off
        res.edge = np.full((n, len(task.particle.contour)), np.nan, np.float32)
    sign = -1.0 if cfg.segmentation.dark_particles else 1.0
    mode = cfg.sequence.soft_reference if task.particle.kind == "soft" else cfg.sequence.rigid_reference
    t = time.perf_counter()
    w0 = Window(roi.image, (float(origin[0]), float(origin[1])))
    corr = SequenceCorrelator(w0, points, settings=cfg.dic,
                              mask=inner, reference=mode, update_zncc=cfg.sequence.update_zncc,
                              update_strain=cfg.sequence.update_strain,
                              adaptive_shape=cfg.sequence.adaptive_shape and task.particle.kind == "soft",
                              switch_shape=cfg.sequence.switch_shape and task.particle.kind == "soft")
    _store(res, 0, corr.first_result())
    res.seconds_dic[0] = time.perf_counter() - t
    if edges:
        _edge(task, res, 0, w0, sign)
    del roi, w0
    for k in range(1, n):
        t = time.perf_counter()
        mo = _motion(task, k)
        start = None if mo is None else _start(mo, points)
        if mo is None:
            # the tracker lost the particle here (a soft grain squeezed past what one affine map of its
            # template follows, say): the window is placed by the particle's own field in the last frame,
            # and the correlation goes on from its last increment; its checks decide what converges
            mo = _field_motion(task.particle, points, res, k - 1)
        w = None if mo is None else _read_window(task, k, mo, cfg.grid.roi_margin)
        res.seconds_io[k] = time.perf_counter() - t
        t = time.perf_counter()
        fr = corr.skip() if w is None else corr.step(w, predicted=start)
        _store(res, k, fr)
        res.seconds_dic[k] = time.perf_counter() - t
        if edges and w is not None:
            _edge(task, res, k, w, sign)
    return res


def _edge(task: ParticleTask, res: ParticleResult, k: int, w: Window, sign: float) -> None:
    """Frame k's edge offsets of the particle's field outline (module docstring), where it has one."""
    t = time.perf_counter()
    ok = res.status[k] == Status.CONVERGED
    if int(ok.sum()) >= 3:
        outline = deformed_boundary(task.particle.contour, res.points, res.u[k], res.v[k], status=res.status[k],
                                    continuous=True)
        res.edge[k] = edge_offsets(w.image, w.origin, outline, task.threshold, sign=sign)
    res.seconds_edge[k] = time.perf_counter() - t


def _store(res: ParticleResult, k: int, fr) -> None:
    res.u[k], res.v[k], res.grad[k] = fr.u, fr.v, fr.grad
    res.zncc[k], res.status[k], res.reference[k], res.iterations[k] = fr.zncc, fr.status, fr.reference, fr.iterations


def _maybe_die(index: int) -> None:
    hook = os.environ.get(KILL_ENV)
    if not hook:
        return
    target, marker = hook.split(":", 1)
    if int(target) == index and not Path(marker).exists():
        Path(marker).write_text(f"killed by {KILL_ENV} in process {os.getpid()}\n")
        os._exit(1)
