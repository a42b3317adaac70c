"""``dic-run --particles``: frames -> particles -> tracks -> per-particle DIC -> observables -> laws -> figures.

The story of :func:`run_particles`:

1. check every input up front (frames exist, are readable and of one size; the force log parses and can
   be matched to the frames), before any work is done or any file written;
2. segment the reference frame and classify soft/rigid (:mod:`tracking`), track every particle through
   the frames (rigid motion, read by windows);
3. correlate every particle through the whole sequence, one task per particle
   (:func:`pipeline.tasks.correlate_particle`: its ROI window in each frame, started from the tracked
   motion), here one after the other or on a dask.distributed cluster (``executor``); each particle's
   fields are written and the particle marked done as its task returns, so ``--resume`` skips it;
4. per frame: strain (least-squares window), C and its von Mises measure, deformed boundaries, area,
   perimeter, asphericity, packing fraction, contacts and coordination, all from
   :func:`metrics.frame_observables`; the frame is stored (:class:`pipeline.store.Store`, which owns the file)
   and marked complete last;
5. at the end: force log -> stress, jamming point, the letter's laws and figures, a CSV and a report.

Particle-major order keeps memory bounded by one particle's ROIs (not by the frame or the number of
particles), which is what lets a 500 Mpx frame run on a laptop and a cluster share the particles.

This module wires the layers; it computes nothing itself beyond bookkeeping.
"""

from __future__ import annotations

import logging
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import metrics
from dic.frames import check_pixels, chunked_copy, open_frame, striped_compressed
from pipeline.config import RunConfig
from pipeline.store import Store, check_run_file, fingerprint
from pipeline.tasks import ParticleResult, ParticleTask, correlate_particle, small_pages
from tracking import Tracks, segment, track

log = logging.getLogger("pipeline")

#: set by tests to simulate an interruption (Ctrl-C) after this many particles have been written
STOP_AFTER_ENV = "DIC_RUN_STOP_AFTER_PARTICLES"


@dataclass
class _Particle:
    """One particle's part of the run (what the per-frame metrics need)."""

    index: int
    pid: int
    grain: metrics.Grain  # kind, reference DIC points and contour, diameter (frame px)

    @property
    def kind(self) -> str:
        return self.grain.kind

    @property
    def points(self) -> np.ndarray:
        return self.grain.points


# ------------------------------------------------------------------------------------------------ inputs
def check_frames(frames: Sequence) -> tuple[list[str], tuple[int, int]]:
    """Every frame exists, is readable, has the first frame's size and measurable pixels
    (:func:`dic.frames.check_pixels`: finite, not all one value); else ValueError naming it."""
    paths = [str(p) for p in frames]
    if len(paths) < 2:
        raise ValueError(f"need at least 2 frames, got {len(paths)}")
    shape = None
    for p in paths:
        if not Path(p).is_file():
            raise ValueError(f"frame not found: {p}")
        try:
            reader = open_frame(p)
        except Exception as e:  # noqa: BLE001 - any reader failure is reported with the file's name
            raise ValueError(f"frame unreadable: {p} ({e})") from e
        try:
            s = tuple(reader.shape[:2])
            if min(s) < 1:
                raise ValueError(f"frame {p} is empty ({s[1]} x {s[0]} px)")
            try:
                check_pixels(reader)
            except (OSError, MemoryError, RuntimeError) as e:  # truncated or corrupt data past the header
                raise ValueError(f"frame unreadable: {p} ({e})") from e
        finally:
            reader.close()
        if shape is None:
            shape = s
        elif s != shape:
            raise ValueError(f"frame {p} has size {s[1]} x {s[0]} px, the first frame {shape[1]} x {shape[0]} px")
    return paths, shape


def _force_windows(cfg: RunConfig, log_: metrics.ForceLog, n_frames: int) -> np.ndarray:
    if cfg.force.frame_times is not None:
        t = np.asarray(cfg.force.frame_times, dtype=np.float64)
        if len(t) != n_frames:
            raise ValueError(f"force.frame_times has {len(t)} times for {n_frames} frames")
        return metrics.windows_before_frames(t, duration=cfg.force.window)
    # one frame at the end of each equal part of the log (documented default)
    bounds = np.linspace(log_.time[0], log_.time[-1], n_frames + 1)
    return metrics.windows_end_of_steps(bounds, duration=min(cfg.force.window, 0.5 * np.diff(bounds).min()))


def read_force(path: Path, cfg: RunConfig, n_frames: int) -> metrics.FrameForces:
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"force log not found: {p}")
    try:
        flog = metrics.read_force_log(
            p, time_column=cfg.force.time_column,
            force_columns=None if cfg.force.force_columns is None else list(cfg.force.force_columns),
            time_scale=cfg.force.time_scale, force_scale=cfg.force.force_scale, require_increasing=True,
        )
    except (ValueError, OSError, IndexError) as e:
        msg = str(e)
        raise ValueError(f"force log {p}: {msg.removeprefix(f'{p}: ')}") from e
    t = flog.time
    if t[0] < 0:
        raise ValueError(f"force log {p}: negative time {t[0]:g} s (times are s from the start of the log)")
    if len(t) < 2 or t[-1] <= t[0]:
        raise ValueError(f"force log {p}: needs samples at two times at least, got {len(t)} over {t[-1] - t[0]:g} s")
    windows = _force_windows(cfg, flog, n_frames)
    ff = metrics.frame_forces(flog, windows)
    for k, (a, b) in enumerate(windows):
        if not (t[0] <= b <= t[-1]) or ff.n_samples[k] == 0:
            raise ValueError(f"force log {p} ({t[0]:g} to {t[-1]:g} s) does not cover frame {k}'s window "
                             f"[{a:g}, {b:g}] s (check force.frame_times and force.window)")
    return ff


# --------------------------------------------------------------------------------------------- progress
class _Progress:
    """A tqdm bar on a terminal, plain log lines otherwise."""

    def __init__(self, desc: str, unit: str, total: int, start: int, enabled: bool | None):
        tty = sys.stderr.isatty() if enabled is None else enabled
        self.bar = None
        if tty:
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=start, desc=desc, unit=unit, leave=True)
        self.desc, self.total, self.done = desc, total, start

    def update(self, text: str) -> None:
        self.done += 1
        if self.bar is not None:
            self.bar.update(1)
            self.bar.set_postfix_str(text)
        else:
            log.info("%s %d/%d: %s", self.desc, self.done, self.total, text)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


# -------------------------------------------------------------------------------------------------- run
def run_particles(
    frames: Sequence,
    out: Path,
    *,
    config: RunConfig | None = None,
    force: Path | None = None,
    resume: bool = False,
    redo_changed: bool = False,
    progress: bool | None = None,
    executor=None,
) -> Path:
    """Run the whole experiment; return the path of the HDF5 output (see :mod:`pipeline.store`).

    ``executor``: None runs the particles here, one after the other; a ``dask.distributed.Client`` runs
    them as tasks on its cluster (same results). ``resume`` continues an interrupted run over the same inputs
    (:meth:`pipeline.store.Store.reopen` compares their fingerprints; ``redo_changed`` takes a changed force log).
    """
    with small_pages():
        return _run_particles(frames, out, config=config, force=force, resume=resume, redo_changed=redo_changed,
                              progress=progress, executor=executor)


def _run_particles(frames, out, *, config, force, resume, redo_changed, progress, executor) -> Path:
    cfg = config if config is not None else RunConfig()
    t_start = time.perf_counter()
    out = Path(out)
    paths, forces, kinds = check_inputs(frames, out, config=cfg, force=force, resume=resume)
    particles, t_seg = _segment(paths, cfg, kinds)  # an implausible segmentation is refused before any writing
    prints = [fingerprint(p) for p in paths]
    force_print = fingerprint(force, sampled=False) if force is not None else None
    if resume and out.exists():
        store = Store.reopen(out, config=cfg.to_dict(), frames=paths, fingerprints=prints, force=force_print,
                             force_path=force, redo_changed=redo_changed)
        store.drop_incomplete()
    else:
        out.parent.mkdir(parents=True, exist_ok=True)
        store = Store.create(out, config=cfg.to_dict(), frames=paths, fingerprints=prints, force=force_print)
    try:
        _run(store, _readable(paths, out, progress), cfg, forces, particles, t_seg, progress, executor, t_start)
    except (ValueError, OSError) as e:
        raise ValueError(f"{e} [{out} keeps the particles and frames finished so far: continue it with --resume "
                         "once the cause is fixed, or remove it]") from e
    finally:
        store.close()
    return out


def _readable(paths: list[str], out: Path, progress) -> list[str]:
    """The frames as the tasks read them: a striped compressed TIFF (a scanner's file, where every particle's
    window would decode full-width strips) is transcoded once to a tiled copy in ``<out stem>_frames/`` beside
    the output (:func:`dic.frames.chunked_copy`; ``--resume`` reuses it), other frames are read in place."""
    with open_frame(paths[0]) as reader:
        if not striped_compressed(reader):  # frames of one run come from one scanner: the first tells
            return paths
    cache = out.with_name(out.stem + "_frames")
    log.info("frames are striped and compressed: transcoding each once to a tiled copy in %s", cache)
    bar = _Progress("transcoding", "frame", len(paths), 0, progress)
    done = []
    try:
        for p in paths:
            t = time.perf_counter()
            done.append(str(chunked_copy(p, cache)))
            bar.update(f"{Path(p).name} in {time.perf_counter() - t:.1f} s")
    finally:
        bar.close()
    return done


def check_inputs(frames: Sequence, out: Path, *, config: RunConfig, force: Path | None = None,
                 resume: bool = False) -> tuple[list[str], metrics.FrameForces | None, dict[int, str] | None]:
    """Every check of :func:`run_particles` made before any work (the segmentation's plausibility aside):
    the output location, the frames, the force log and the kinds table. Returns the frame paths, the frames'
    forces (None without a log) and the kinds table (None without one); ValueError naming the culprit."""
    check_output(Path(out), resume=resume)
    paths, shape = check_frames(frames)
    check_box(config.metrics.box, shape)
    forces = read_force(force, config, len(paths)) if force is not None else None
    return paths, forces, read_kinds(config.segmentation.kinds)


def check_box(box, shape: tuple[int, int]) -> None:
    """``metrics.box`` (px of the reference frame) lies at least half inside the frames of ``shape``; else
    ValueError (a box in mm, or of another image, would give a meaningless packing fraction)."""
    if box is None:
        return
    x0, x1, y0, y1 = (float(v) for v in box)
    h, w = shape
    ix = max(0.0, min(x1, w - 0.5) - max(x0, -0.5))
    iy = max(0.0, min(y1, h - 0.5) - max(y0, -0.5))
    area = (x1 - x0) * (y1 - y0)
    if not area > 0 or ix * iy < 0.5 * area:
        raise ValueError(f"metrics.box={[x0, x1, y0, y1]}: the box (px: x_min, x_max, y_min, y_max) lies mostly "
                         f"outside the {w} x {h} px frames")


def check_output(out: Path, *, resume: bool) -> None:
    """The output can be written (a new file in a writable folder, or with ``resume`` an existing run file),
    checked before anything is read or written; else ValueError naming it."""
    if out.is_dir():
        raise ValueError(f"--out {out} is a directory: give the path of the run file (e.g. {out / 'run.h5'})")
    if out.exists():
        if not resume:
            raise ValueError(f"output {out} exists: use --resume to continue it, or remove it")
        if not out.is_file():
            raise ValueError(f"--out {out} is not a regular file")
        try:
            check_run_file(out)
        except ValueError as e:
            raise ValueError(f"--resume: {e}") from e
        if not os.access(out, os.R_OK | os.W_OK):
            raise ValueError(f"--resume: {out} cannot be written (permission denied)")
        return
    parent = out.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise ValueError(f"--out {out}: {parent} is a file, not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"--out {out}: cannot write in {parent} (permission denied)")


def read_kinds(path: str | None) -> dict[int, str] | None:
    """The ``segmentation.kinds`` table (``id,kind`` rows, a header allowed), or None; ValueError naming the
    file and the line that cannot be read."""
    if path is None:
        return None
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"segmentation.kinds: file not found: {p}")
    kinds: dict[int, str] = {}
    try:
        lines = p.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"segmentation.kinds {p}: {e}") from e
    for n, line in enumerate(lines, 1):
        cells = [c.strip() for c in line.split(",")]
        if not line.strip() or (n == 1 and not cells[0].isdigit()):
            continue
        if len(cells) != 2 or not cells[0].isdigit() or cells[1] not in ("soft", "rigid"):
            raise ValueError(f"segmentation.kinds {p}: line {n} is not 'id,soft' or 'id,rigid': {line[:60]!r}")
        kinds[int(cells[0])] = cells[1]
    return kinds


def segment_reference(frame, cfg: RunConfig, kinds: dict[int, str] | None = None):
    """The run's segmentation of its reference frame, with the ``[segmentation]`` settings of ``cfg``."""
    sc = cfg.segmentation
    return segment(frame, threshold=sc.threshold, dark_particles=sc.dark_particles, min_radius=sc.min_radius,
                   max_radius=sc.max_radius, kinds=kinds, min_plausible_radius=sc.min_plausible_radius,
                   max_particles=sc.max_particles)


def _segment(paths, cfg: RunConfig, kinds):
    t = time.perf_counter()
    particles = segment_reference(paths[0], cfg, kinds)
    t_seg = time.perf_counter() - t
    if len(particles) == 0:
        raise ValueError(f"no particle found in {paths[0]} (check segmentation.threshold)")
    box = cfg.metrics.box
    if box is not None:
        x0, x1, y0, y1 = (float(v) for v in box)
        c = particles.centroids
        inside = (c[:, 0] >= x0) & (c[:, 0] <= x1) & (c[:, 1] >= y0) & (c[:, 1] <= y1)
        if inside.mean() < 0.5 or float(np.sum(particles.areas)) > (x1 - x0) * (y1 - y0):
            raise ValueError(f"metrics.box={[x0, x1, y0, y1]}: holds {int(inside.sum())} of the {len(particles)} "
                             f"particles of {paths[0]} (their area {float(np.sum(particles.areas)):.0f} px^2, the "
                             f"box's {(x1 - x0) * (y1 - y0):.0f} px^2): give the box in px of the reference frame")
    return particles, t_seg


def _segment_and_track(store: Store, paths, cfg: RunConfig, particles, t_seg: float):
    if not store.tracked:  # a run stopped before its tracks were written: redo them
        store.drop_tracks()
    if store.has_particles():  # resuming: the segmentation is deterministic, check it
        if not np.array_equal(store.centroids(), particles.centroids):
            raise ValueError("--resume: the reference frame's segmentation differs from the stored one")
        tracks = Tracks(ids=particles.ids, kinds=particles.kinds, centers=particles.centroids, **store.tracks(),
                        frames=tuple(paths))
        return particles, tracks
    log.info("segmented %d particles (%d soft, %d rigid) in %.1f s", len(particles),
             particles.kinds.count("soft"), particles.kinds.count("rigid"), t_seg)
    store.write_particles(particles)
    t = time.perf_counter()
    tracks = track(paths, particles, settings=cfg.tracking)
    t_track = time.perf_counter() - t
    log.info("tracked %d particles through %d frames in %.1f s", len(particles), len(paths), t_track)
    store.write_tracks(tracks, seconds_segmentation=t_seg, seconds_tracking=t_track)
    return particles, tracks


def _tasks(particles, tracks: Tracks, paths, cfg: RunConfig) -> list[ParticleTask]:
    return [
        ParticleTask(i, p, tuple(paths), tracks.translation[:, i].copy(), tracks.matrix[:, i].copy(),
                     tracks.status[:, i].copy(), cfg,
                     threshold=float(particles.threshold) if cfg.metrics.edges else float("nan"))
        for i, p in enumerate(particles)
    ]


def _correlate_all(store: Store, tasks: list[ParticleTask], progress, executor) -> None:
    todo = [t for t in tasks if not store.particle_done(t.particle.id)]
    if len(todo) < len(tasks):
        log.info("resuming: %d of %d particles already correlated", len(tasks) - len(todo), len(tasks))
    stop_after = int(os.environ.get(STOP_AFTER_ENV, "0") or 0)
    bar = _Progress("particles", "particle", len(tasks), len(tasks) - len(todo), progress)
    written = 0

    def done(res: ParticleResult) -> None:
        nonlocal written
        store.write_particle(res, tasks[res.index].particle.id)
        ok = np.mean(res.status[-1] == 0) if res.status.size else float("nan")
        bar.update(f"particle {res.index} ({tasks[res.index].particle.kind}): {res.points.shape[0]} points, "
                   f"{ok:.0%} converged in the last frame, {res.seconds_dic.sum():.1f} s")
        written += 1
        if stop_after and written >= stop_after and written < len(todo):
            raise KeyboardInterrupt(f"stopped after {written} particles ({STOP_AFTER_ENV})")

    try:
        if executor is None:
            for t in todo:
                done(correlate_particle(t))
        else:
            from dask.distributed import as_completed

            futures = executor.map(correlate_particle, todo, pure=False)
            try:
                for fut in as_completed(futures):
                    done(fut.result())
            finally:  # what is left when a task failed or the run was stopped (a finished one logs a cancel)
                for fut in futures:
                    if not fut.done():
                        fut.cancel()
    finally:
        bar.close()


def _run(store: Store, paths, cfg: RunConfig, forces, particles, t_seg, progress, executor, t_start) -> None:
    particles, tracks = _segment_and_track(store, paths, cfg, particles, t_seg)
    tasks = _tasks(particles, tracks, paths, cfg)
    t = time.perf_counter()
    _correlate_all(store, tasks, progress, executor)
    store.set_attrs(seconds_correlation_wall=time.perf_counter() - t)
    parts = [_Particle(i, p.id, metrics.Grain(p.kind, store.points(p.id), p.contour, 2.0 * p.radius))
             for i, p in enumerate(particles)]
    done = set(store.complete_frames())
    bar = _Progress("frames", "frame", len(paths), len(done), progress)
    try:
        for k in range(len(paths)):
            if k in done:
                continue
            t0 = time.perf_counter()
            unloaded, pressed = _load_state(forces, cfg, k)
            obs = _frame_metrics(store, parts, cfg, k, unloaded=unloaded, pressed=pressed)
            store.write_frame(k, obs, [p.pid for p in parts], seconds_metrics=time.perf_counter() - t0)
            bar.update(f"frame {k}: phi={obs.phi:.4f} Z={obs.Z:.2f} <vm> soft={obs.vm_mean_soft:.4f}")
    finally:
        bar.close()
    from pipeline.report import finish

    finish(store, parts, cfg, forces, time.perf_counter() - t_start)


def _load_state(forces, cfg: RunConfig, k: int) -> tuple[bool, bool]:
    """(unloaded, pressed) of frame k: its piston force at most, or above, ``metrics.unloaded_force`` (both
    False without a force log, with the gate off or without a finite force:
    `metrics.MetricsSettings.unloaded_force`)."""
    floor = cfg.metrics.unloaded_force
    if forces is None or not floor > 0 or k >= len(forces.mean):
        return False, False
    f = float(forces.mean[k])
    return bool(np.isfinite(f) and f <= floor), bool(np.isfinite(f) and f > floor)


def _frame_metrics(store: Store, parts: list[_Particle], cfg: RunConfig, k: int, *,
                   unloaded: bool = False, pressed: bool = False) -> metrics.FrameObservables:
    """The observables of frame k (:func:`metrics.frame_observables`) from its stored displacements."""
    edges = ("edge_offset",) if cfg.metrics.edges else ()
    fields = [store.fields(k, p.pid, ("u", "v", "status", "grad_subset"), optional=edges) for p in parts]
    return metrics.frame_observables(
        [p.grain for p in parts],
        [np.column_stack([f["u"], f["v"]]) for f in fields],
        [f["status"] for f in fields],
        strain_window=cfg.grid.strain_window,
        settings=cfg.metrics,
        frame=k,
        unloaded=unloaded,
        pressed=pressed,
        subset_size=cfg.dic.subset,
        grid_step=cfg.grid.step,
        subset_gradients=[f["grad_subset"] for f in fields],
        edge_offsets=[f.get("edge_offset") for f in fields],
    )
