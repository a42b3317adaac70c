"""``dic-run --particles``: frames -> particles -> tracks -> per-particle DIC -> observables -> laws -> figures.

The story of :func:`run_particles`:

1. check every input up front (frames exist, are readable and of one size; the force log parses), before
   any work is done or any file written;
2. segment the reference frame and classify soft/rigid (:mod:`tracking`), track every particle through
   the frames (rigid motion, read by windows);
3. for every frame and particle: cut the particle's ROI around its tracked position, and correlate it
   (:class:`dic.sequence.SequenceCorrelator`) starting from the tracked motion; soft grains use the
   large-strain path (automatic reference updating), rigid grains a fixed reference; background pixels
   are never correlated;
4. per frame: strain (least-squares window), C and its von Mises measure, deformed boundaries, area,
   perimeter, asphericity, packing fraction, contacts and coordination (:mod:`metrics`); the frame is
   written and marked complete together with the correlators' state, so ``--resume`` continues exactly;
5. at the end: force log -> stress, jamming point, the letter's laws and figures, a CSV and a report.

This module wires the layers; it computes nothing itself beyond bookkeeping.
"""

from __future__ import annotations

import json
import logging
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import ndimage

import metrics
from dic.sequence import SequenceCorrelator, Window
from dic.status import Status
from dic.strain import least_squares_gradient, right_cauchy_green, von_mises
from pipeline.config import RunConfig
from pipeline.store import Store, particle_key, put
from tracking import Tracks, extract_roi, open_frame, segment, track
from tracking.track import TrackStatus

log = logging.getLogger("pipeline")

#: set by tests to simulate an interruption (Ctrl-C) after this many frames have been written
STOP_AFTER_ENV = "DIC_RUN_STOP_AFTER_FRAMES"


@dataclass
class _Particle:
    """One particle's part of the run."""

    index: int
    pid: int
    kind: str
    points: np.ndarray  # (P, 2) reference DIC points, frame px
    contour: np.ndarray  # (M, 2) reference contour, frame px
    diameter: float
    correlator: SequenceCorrelator | None


# ------------------------------------------------------------------------------------------------ inputs
def check_frames(frames: Sequence) -> tuple[list[str], tuple[int, int]]:
    """Every frame exists, is readable and has the first frame's size; else ValueError naming it."""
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
            time_scale=cfg.force.time_scale, force_scale=cfg.force.force_scale,
        )
    except (ValueError, OSError) as e:
        raise ValueError(f"force log {p}: {e}") from e
    ff = metrics.frame_forces(flog, _force_windows(cfg, flog, n_frames))
    if np.all(ff.n_samples == 0):
        raise ValueError(f"force log {p}: no sample falls in the frames' relaxed windows (check force.frame_times)")
    return ff


# --------------------------------------------------------------------------------------------- particles
def _dic_points(mask: np.ndarray, origin: np.ndarray, step: int, rim: float) -> tuple[np.ndarray, np.ndarray]:
    """Grid points (frame px) inside the mask eroded by ``rim`` px, and that eroded mask."""
    inner = ndimage.distance_transform_edt(mask) > rim
    ys, xs = np.nonzero(inner)
    if len(xs) == 0:
        return np.empty((0, 2)), inner
    gx = (xs + int(origin[0])) % step == 0
    gy = (ys + int(origin[1])) % step == 0
    keep = gx & gy
    pts = np.column_stack([xs[keep], ys[keep]]).astype(np.float64) + origin
    return pts, inner


def _predicted(tracks: Tracks, k: int, i: int, pts: np.ndarray) -> np.ndarray | None:
    t = tracks.translation[k, i]
    M = tracks.matrix[k, i]
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(M))):
        return None
    c = tracks.centers[i]
    u = t + (pts - c) @ (M - np.eye(2)).T
    return np.column_stack([u, np.broadcast_to((M - np.eye(2)).ravel(), (len(pts), 4))])


class _Progress:
    """Two tqdm bars on a terminal (frames, and particles within the frame); plain log lines otherwise
    (one per frame; one per particle at DEBUG level)."""

    def __init__(self, total: int, start: int, n_particles: int, enabled: bool | None):
        tty = sys.stderr.isatty() if enabled is None else enabled
        self.frames = self.particles = None
        if tty:
            from tqdm import tqdm

            self.frames = tqdm(total=total, initial=start, desc="frames", unit="frame", position=0, leave=True)
            self.particles = tqdm(total=n_particles, desc="particles", unit="particle", position=1, leave=False)
        self.total = total
        self.n_particles = n_particles

    def particle(self, k: int, j: int, pid: int) -> None:
        if self.particles is not None:
            if j == 0:
                self.particles.reset(total=self.n_particles)
            self.particles.update(1)
        else:
            log.debug("frame %d: particle %d (%d/%d)", k, pid, j + 1, self.n_particles)

    def frame(self, k: int, text: str) -> None:
        if self.frames is not None:
            self.frames.update(1)
            self.frames.set_postfix_str(text)
        else:
            log.info("frame %d/%d: %s", k, self.total - 1, text)

    def close(self) -> None:
        for bar in (self.particles, self.frames):
            if bar is not None:
                bar.close()


# -------------------------------------------------------------------------------------------------- run
def run_particles(
    frames: Sequence,
    out: Path,
    *,
    config: RunConfig | None = None,
    force: Path | None = None,
    resume: bool = False,
    progress: bool | None = None,
) -> Path:
    """Run the whole experiment; return the path of the HDF5 output (see :mod:`pipeline.store`)."""
    cfg = config if config is not None else RunConfig()
    t_start = time.perf_counter()
    paths, shape = check_frames(frames)
    forces = read_force(force, cfg, len(paths)) if force is not None else None
    out = Path(out)
    if out.exists() and not resume:
        raise ValueError(f"output {out} exists: use --resume to continue it, or remove it")
    if resume and out.exists():
        store = Store.reopen(out, config=cfg.to_dict(), frames=paths)
        store.drop_incomplete()
    else:
        out.parent.mkdir(parents=True, exist_ok=True)
        store = Store.create(out, config=cfg.to_dict(), frames=paths)
    try:
        _run(store, paths, shape, cfg, forces, progress, t_start)
    finally:
        store.close()
    return out


def _segment_and_track(store: Store, paths, cfg: RunConfig):
    sc = cfg.segmentation
    kinds = None
    if sc.kinds is not None:
        table = np.loadtxt(sc.kinds, delimiter=",", dtype=str, ndmin=2)
        kinds = {int(r[0]): str(r[1]).strip() for r in table if r[0].strip().isdigit()}
    t = time.perf_counter()
    particles = segment(paths[0], threshold=sc.threshold, dark_particles=sc.dark_particles,
                        min_radius=sc.min_radius, max_radius=sc.max_radius, kinds=kinds)
    t_seg = time.perf_counter() - t
    if len(particles) == 0:
        raise ValueError(f"no particle found in {paths[0]} (check segmentation.threshold)")
    if not store.f.attrs.get("tracked", False):  # a run stopped before its tracks were written: redo them
        for name in ("particles", "tracks"):
            if name in store.f:
                del store.f[name]
    g = store.f.get("particles")
    if g is not None:  # resuming: the segmentation is deterministic, check it
        if not np.array_equal(g["centroid"][()], particles.centroids):
            raise ValueError("--resume: the reference frame's segmentation differs from the stored one")
        tg = store.f["tracks"]
        tracks = Tracks(ids=particles.ids, kinds=particles.kinds, centers=particles.centroids,
                        translation=tg["translation"][()], matrix=tg["matrix"][()], zncc=tg["zncc"][()],
                        status=tg["status"][()], frames=tuple(paths))
        return particles, tracks, 0.0, 0.0
    log.info("segmented %d particles (%d soft, %d rigid) in %.1f s", len(particles),
             particles.kinds.count("soft"), particles.kinds.count("rigid"), t_seg)
    g = store.f.create_group("particles")
    put(g, "id", particles.ids, "1", "particle id (index in this table)")
    put(g, "kind", np.array(particles.kinds), "1", "soft or rigid")
    put(g, "centroid", particles.centroids, "px", "reference centroid (x, y)")
    put(g, "radius", particles.radii, "px", "equivalent radius sqrt(area / pi)")
    put(g, "area", particles.areas, "px^2", "reference mask area")
    put(g, "bbox", particles.bboxes, "px", "reference bounding box (x0, y0, x1, y1), half-open")
    cg = g.create_group("contours")
    for p in particles:
        put(cg, particle_key(p.id), p.contour, "px", "reference contour (x, y)")
    t = time.perf_counter()
    tracks = track(paths, particles, settings=cfg.tracking)
    t_track = time.perf_counter() - t
    log.info("tracked %d particles through %d frames in %.1f s", len(particles), len(paths), t_track)
    tg = store.f.create_group("tracks")
    put(tg, "translation", tracks.translation, "px", "rigid translation t of each particle: x = c + t + M (X - c)")
    put(tg, "matrix", tracks.matrix, "1", "matrix M of the tracked motion (rotation; affine for soft grains)")
    put(tg, "zncc", tracks.zncc, "1", "correlation of the tracked particle")
    put(tg, "status", tracks.status, "1", "tracking.TrackStatus code")
    store.f.attrs["seconds_segmentation"] = t_seg
    store.f.attrs["seconds_tracking"] = t_track
    store.f.flush()
    store.f.attrs["tracked"] = True
    store.f.flush()
    return particles, tracks, t_seg, t_track


def _setup_particles(store: Store, particles, paths, cfg: RunConfig) -> list[_Particle]:
    out = []
    pg = store.f["particles"].require_group("points")
    reader = open_frame(paths[0])
    try:
        for i, p in enumerate(particles):
            roi = extract_roi(reader, p, None, correct="none", margin=cfg.grid.roi_margin)
            origin = roi.to_frame[:2, 2].copy()
            pts, inner = _dic_points(roi.mask, origin, cfg.grid.step, cfg.grid.rim)
            mode = cfg.sequence.soft_reference if p.kind == "soft" else cfg.sequence.rigid_reference
            corr = None
            if len(pts):
                corr = SequenceCorrelator(Window(roi.image, (float(origin[0]), float(origin[1]))), pts,
                                          settings=cfg.dic, mask=inner, reference=mode,
                                          update_zncc=cfg.sequence.update_zncc,
                                          update_strain=cfg.sequence.update_strain)
            if particle_key(p.id) not in pg:
                put(pg, particle_key(p.id), pts, "px", "reference DIC points (x, y)")
            out.append(_Particle(i, p.id, p.kind, pts, p.contour, 2.0 * p.radius, corr))
    finally:
        reader.close()
    return out


def _roi_window(reader, particle, tracks: Tracks, k: int, cfg: RunConfig) -> Window | None:
    if tracks.status[k, particle.id] != TrackStatus.OK and k > 0:
        return None
    motion = tracks.motion(k, particle.id) if k > 0 else None
    roi = extract_roi(reader, particle, motion, correct="none", margin=cfg.grid.roi_margin)
    o = roi.to_frame[:2, 2]
    return Window(roi.image, (float(o[0]), float(o[1])))


def _run(store: Store, paths, shape, cfg: RunConfig, forces, progress, t_start) -> None:
    particles, tracks, _, _ = _segment_and_track(store, paths, cfg)
    parts = _setup_particles(store, particles, paths, cfg)
    done = store.complete_frames()
    start = 0
    if done:
        last = done[-1]
        if done != list(range(last + 1)):
            raise ValueError(f"--resume: frames {done} are not a complete prefix")
        readers: dict[int, object] = {}

        def window_of(k, part):
            if k not in readers:
                readers[k] = open_frame(paths[k])
            return _roi_window(readers[k], particles[part.index], tracks, k, cfg)

        for part in parts:
            if part.correlator is None:
                continue
            st = store.load_state(last, part.index)
            if st is None:
                raise ValueError(f"--resume: frame {last} holds no state for particle {part.pid}")
            part.correlator.restore(st, window_of=lambda k, part=part: window_of(k, part))
        for r in readers.values():
            r.close()
        start = last + 1
        log.info("resuming after frame %d of %d", last, len(paths) - 1)
    stop_after = int(os.environ.get(STOP_AFTER_ENV, "0") or 0)
    bar = _Progress(len(paths), start, len(parts), progress)
    written = 0
    try:
        for k in range(start, len(paths)):
            t0 = time.perf_counter()
            reader = open_frame(paths[k])
            results = []
            try:
                for j, part in enumerate(parts):
                    results.append(_correlate(part, particles[part.index], reader, tracks, k, cfg))
                    bar.particle(k, j, part.pid)
            finally:
                reader.close()
            grp = store.new_frame(k)
            obs = _frame_metrics(grp, parts, results, cfg, k)
            for part in parts:
                if part.correlator is not None:
                    store.save_state(grp, part.index, part.correlator.state())
            dt = time.perf_counter() - t0
            grp.attrs["seconds"] = dt
            grp.attrs["seconds_per_particle"] = dt / max(len(parts), 1)
            store.mark_complete(grp)
            bar.frame(k, f"phi={obs['phi']:.4f} Z={obs['Z']:.2f} <vm> soft={obs['vm_mean_soft']:.4f} "
                         f"{dt:.1f} s")
            written += 1
            if stop_after and written >= stop_after and k < len(paths) - 1:
                raise KeyboardInterrupt(f"stopped after {written} frames ({STOP_AFTER_ENV})")
    finally:
        bar.close()
    from pipeline.report import finish

    finish(store, parts, cfg, forces, time.perf_counter() - t_start)


def _correlate(part: _Particle, particle, reader, tracks: Tracks, k: int, cfg: RunConfig):
    if part.correlator is None:
        return None
    if k == 0:
        return part.correlator.first_result()
    w = _roi_window(reader, particle, tracks, k, cfg)
    if w is None:
        return part.correlator.skip()
    return part.correlator.step(w, predicted=_predicted(tracks, k, part.index, part.points))


def _frame_metrics(grp, parts: list[_Particle], results, cfg: RunConfig, k: int) -> dict:
    """Per-particle fields and per-frame observables of frame k, written to ``grp``."""
    pg = grp.create_group("particles")
    boundaries, stats_soft, asph_soft = [], [], []
    areas = np.full(len(parts), np.nan)
    for part, res in zip(parts, results, strict=True):
        g = pg.create_group(particle_key(part.pid))
        if res is None:
            boundaries.append(np.full((3, 2), np.nan))
            continue
        ok = res.converged
        grad_ls = least_squares_gradient(part.points, res.displacement, window=cfg.grid.strain_window, valid=ok)
        C = right_cauchy_green(grad_ls)
        vm = von_mises(C)
        put(g, "u", res.u, "px", "cumulative displacement along x from frame 0 (Lagrangian)")
        put(g, "v", res.v, "px", "cumulative displacement along y from frame 0 (Lagrangian)")
        put(g, "grad", grad_ls, "1", "displacement gradient [[du/dx, du/dy], [dv/dx, dv/dy]], least-squares window")
        put(g, "grad_subset", res.grad, "1", "displacement gradient from the subset shape functions")
        put(g, "C", C, "1", "right Cauchy-Green tensor F^T F")
        put(g, "von_mises", vm, "1", "von Mises measure of C (1 at rest)")
        put(g, "zncc", res.zncc, "1", "ZNCC of the last increment")
        put(g, "status", res.status, "1", "dic.Status code (0 = converged; values NaN otherwise)")
        put(g, "reference", res.reference, "1", "frame the last increment was measured against (-1: none)")
        n_ok = int(ok.sum())
        if n_ok >= 3:
            boundary = metrics.deformed_boundary(part.contour, part.points, res.u, res.v, status=res.status)
        else:
            boundary = np.full((len(part.contour), 2), np.nan)
        put(g, "boundary", boundary, "px", "deformed boundary (x, y)")
        if np.all(np.isfinite(boundary)):
            s_, p_, a_ = (float(v[0]) for v in metrics.shape_descriptors([boundary]))
        else:  # too few converged points to place the boundary: flagged, the frame's phi and Z become NaN
            log.warning("frame %d: particle %d has %d converged points of %d; no boundary", k, part.pid, n_ok, len(ok))
            s_ = p_ = a_ = float("nan")
        areas[part.index] = s_
        g.attrs["area"], g.attrs["perimeter"], g.attrs["asphericity"] = s_, p_, a_
        g.attrs["converged_fraction"] = n_ok / max(len(ok), 1)
        st = metrics.particle_strain(grad_ls, status=np.where(np.isfinite(vm), 0, int(Status.NOT_COMPUTED)))
        g.attrs["vm_mean"], g.attrs["vm_std"] = st.mean, st.std
        boundaries.append(boundary)
        if part.kind == "soft":
            stats_soft.append(st)
            asph_soft.append(a_)
    valid_b = [b for b in boundaries if np.all(np.isfinite(b))]
    box = _box(cfg, valid_b, k)
    obs = {"frame": k, "n_particles": len(parts), "n_lost": len(parts) - len(valid_b)}
    obs["phi"] = metrics.packing_fraction(areas, box) if len(valid_b) == len(parts) else float("nan")
    obs["box"] = np.array([box.x_min, box.x_max, box.y_min, box.y_max])
    diam = np.array([p.diameter for p in parts])
    if len(valid_b) == len(parts):
        contacts = metrics.find_contacts(boundaries, box=box, tolerance=cfg.metrics.contact_tolerance, diameters=diam)
        coord = metrics.coordination(contacts)
        obs["Z"], obs["Z_no_rattlers"] = coord.z, coord.z_no_rattlers
        obs["n_contacts"] = coord.n_contacts
        obs["rel_contact_length"] = float(np.mean(contacts.relative_lengths)) if len(contacts.pairs) else 0.0
        cg = grp.create_group("contacts")
        put(cg, "pairs", contacts.pairs, "1", "particle indices (i, j) in contact")
        put(cg, "lengths", contacts.lengths, "px", "contact length l")
        put(cg, "relative_lengths", contacts.relative_lengths, "1", "l over the mean diameter of the pair")
        put(cg, "wall_particles", contacts.wall_particles, "1", "particle of each wall contact")
        put(cg, "walls", np.array(contacts.walls, dtype=str), "1", "wall of each wall contact")
        put(cg, "wall_lengths", contacts.wall_lengths, "px", "length of each wall contact")
    else:
        obs["Z"] = obs["Z_no_rattlers"] = obs["rel_contact_length"] = float("nan")
        obs["n_contacts"] = -1
    pooled = metrics.frame_strain(stats_soft) if stats_soft else None
    obs["vm_mean_soft"] = pooled.mean if pooled is not None else float("nan")
    obs["vm_std_soft"] = pooled.std if pooled is not None else float("nan")
    obs["asphericity_soft"] = float(np.nanmean(asph_soft)) if asph_soft else float("nan")
    og = grp.create_group("observables")
    for key, value in obs.items():
        og.attrs[key] = value
    og.attrs["units"] = json.dumps({"phi": "1", "box": "px", "Z": "1", "vm_mean_soft": "1", "vm_std_soft": "1",
                                    "asphericity_soft": "1", "rel_contact_length": "1"})
    return obs


def _box(cfg: RunConfig, boundaries, k: int) -> metrics.Box:
    m = cfg.metrics
    if m.box is not None:
        x0, x1, y0, y1 = (float(v) for v in m.box)
        b = metrics.Box(x0, x1, y0, y1)
        if m.piston_step:
            wall = m.piston_wall
            pos = getattr(b, wall) + (-1 if wall.endswith("max") else 1) * m.piston_step * k
            b = b.with_piston(pos, wall=wall)
        return b
    pts = np.vstack(boundaries)
    return metrics.Box(float(pts[:, 0].min()), float(pts[:, 0].max()), float(pts[:, 1].min()),
                       float(pts[:, 1].max()))
