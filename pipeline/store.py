"""The HDF5 output of a run: its one owner. Every read and write of a run file goes through :class:`Store`.

:data:`LAYOUT` is the one table of the file's contents: every dataset and attribute, with its shape, unit
and description. Datasets are written with their ``units`` and ``description`` attributes taken from it
(a name the table does not list cannot be written), and the README's "Output (HDF5)" table is generated
from it (``python -m pipeline.readme README.md`` rewrites that section; a test checks they agree).

Particles are correlated first (each particle through every frame, marked ``done`` once all its frames are
written), then the frames' metrics; a frame is complete only once its ``complete`` attribute is True,
which is written last, after every particle's fields and the frame's observables, and flushed: a reader
(or ``--resume``) never takes a partial frame for a complete one. Placeholders in paths: ``KKKKK`` a frame
index (5 digits), ``NNNN`` a particle id (4 digits), ``NAME`` a fit; shapes use ``T`` frames, ``N``
particles, ``P`` points of a particle, ``M`` contour points, ``C`` contacts, ``W`` wall contacts.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

import dic

__all__ = ["Item", "LAYOUT", "Store", "check_run_file", "fingerprint", "frame_key", "particle_key", "readme_table"]


@dataclass(frozen=True)
class Item:
    """One dataset (``attr`` empty) or attribute of the layout."""

    where: str  #: the dataset's group, or the object holding the attribute
    name: str
    shape: str
    units: str
    description: str
    attr: bool = False

    @property
    def path(self) -> str:
        return f"{self.where.rstrip('/')}/{self.name}" if not self.attr else self.where


def _d(where: str, rows: Iterable[tuple[str, str, str, str]]) -> list[Item]:
    return [Item(where, n, shape, units, desc) for n, shape, units, desc in rows]


def _a(where: str, rows: Iterable[tuple[str, str, str]]) -> list[Item]:
    return [Item(where, n, "", units, desc, attr=True) for n, units, desc in rows]


ROOT, PARTICLES, CONTOURS, POINTS, TRACKS = "/", "/particles", "/particles/contours", "/particles/points", "/tracks"
FRAME, FIELDS = "/frames/KKKKK", "/frames/KKKKK/particles/NNNN"
OBSERVABLES, CONTACTS, SUMMARY, FIT = "/frames/KKKKK/observables", "/frames/KKKKK/contacts", "/summary", "/fits/NAME"

#: per-frame scalars of ``/frames/KKKKK/observables`` and ``/summary`` (and the CSV summary)
OBSERVABLE_SCALARS = (
    ("phi", "1", "packing fraction"),
    ("Z", "1", "coordination number"),
    ("Z_no_rattlers", "1", "coordination without rattlers"),
    ("n_contacts", "1", "particle-particle contacts (-1: not found, a particle has no boundary)"),
    ("rel_contact_length", "1", "mean contact length over the mean diameter of the pair"),
    ("vm_mean_soft", "1", "mean von Mises measure of C in soft particles (from the subsets' own gradients)"),
    ("vm_std_soft", "1", "standard deviation of the von Mises measure in soft particles"),
    ("asphericity_soft", "1", "mean asphericity p^2 / (4 pi s) of soft particles"),
    ("n_lost", "1", "particles without a boundary in this frame"),
)

#: every dataset and attribute of a run file
LAYOUT: tuple[Item, ...] = tuple(
    _a(ROOT, [
        ("software", "", "granular-dic"),
        ("version", "", "dic.__version__ of the run"),
        ("config", "", "JSON of every setting (pipeline.config.RunConfig)"),
        ("frames", "", "JSON list of the frame files"),
        ("frame_fingerprints", "", "JSON list, per frame file: {size, blake2b} of its first 64 KiB and 64 blocks "
                                   "of 64 KiB spread over it (--resume refuses a changed frame)"),
        ("force_fingerprint", "", "JSON {size, blake2b} of the whole force log, null without one (--resume "
                                  "refuses a changed log)"),
        ("n_frames", "1", "number of frames T"),
        ("created", "", "start of the run, ISO 8601"),
        ("tracked", "", "the particles and their tracks are written (resume redoes them otherwise)"),
        ("complete", "", "the whole run finished (written last, after the figures and the report)"),
        ("kappa", "1", "softness ratio: fraction of soft particles"),
        ("seconds_total", "s", "run time"),
        ("seconds_per_frame", "s", "mean run time of a frame"),
        ("seconds_per_particle_frame", "s", "mean run time of a particle in a frame"),
        ("seconds_segmentation", "s", "segmenting the reference frame"),
        ("seconds_tracking", "s", "tracking every particle through the frames"),
        ("seconds_io", "s", "reading the particles' ROIs, summed over frames (and workers)"),
        ("seconds_dic", "s", "correlating, summed over frames (and workers)"),
        ("seconds_edge", "s", "finding the soft particles' edges, summed over frames (and workers)"),
        ("seconds_metrics", "s", "per-frame metrics, summed over frames"),
        ("seconds_correlation_wall", "s", "wall time of the correlation of every particle"),
        ("poi_per_second", "1/s", "DIC points per second of correlation (frames after the reference)"),
    ])
    + _d(PARTICLES, [
        ("id", "(N,)", "1", "particle id (index in this table)"),
        ("kind", "(N,)", "1", "soft or rigid"),
        ("centroid", "(N, 2)", "px", "reference centroid (x, y)"),
        ("radius", "(N,)", "px", "equivalent radius sqrt(area / pi)"),
        ("area", "(N,)", "px^2", "reference mask area"),
        ("bbox", "(N, 4)", "px", "reference bounding box (x0, y0, x1, y1), half-open"),
    ])
    + _d(CONTOURS, [("NNNN", "(M, 2)", "px", "reference sub-pixel contour (x, y) of particle NNNN")])
    + _d(POINTS, [("NNNN", "(P, 2)", "px", "reference DIC points (x, y) of particle NNNN")])
    + _a(f"{POINTS}/NNNN", [("done", "", "the particle's fields are written in every frame")])
    + _d(TRACKS, [
        ("translation", "(T, N, 2)", "px", "tracked rigid motion x = c + t + M (X - c): translation t"),
        ("matrix", "(T, N, 2, 2)", "1", "tracked motion: M (a rotation; affine for soft grains)"),
        ("zncc", "(T, N)", "1", "correlation of the tracked particle"),
        ("status", "(T, N)", "1", "tracking.TrackStatus code (0: tracked)"),
    ])
    + _a(FRAME, [
        ("complete", "", "written last: a frame without it is partial"),
        ("seconds", "s", "run time of the frame (reading ROIs, DIC, edges, metrics)"),
        ("seconds_per_particle", "s", "the same per particle"),
        ("seconds_io", "s", "reading the ROIs of the frame"),
        ("seconds_dic", "s", "correlating the frame"),
        ("seconds_edge", "s", "finding the soft particles' edges"),
        ("seconds_metrics", "s", "the frame's metrics"),
        ("n_points", "1", "DIC points of the frame"),
    ])
    + _d(FIELDS, [
        ("u", "(P,)", "px", "cumulative displacement along x from frame 0 (Lagrangian)"),
        ("v", "(P,)", "px", "cumulative displacement along y from frame 0 (Lagrangian)"),
        ("grad_subset", "(P, 2, 2)", "1", "displacement gradient [[du/dx, du/dy], [dv/dx, dv/dy]] from the subset "
                                          "shape functions"),
        ("zncc", "(P,)", "1", "ZNCC of the last increment"),
        ("status", "(P,)", "1", "dic.Status code (0 converged; values of other points are NaN)"),
        ("reference", "(P,)", "1", "frame the last increment was measured against (-1: none)"),
        ("iterations", "(P,)", "1", "Gauss-Newton iterations of the last increment"),
        ("edge_offset", "(M,)", "px", "distance from the field's outline to the visible edge along each reference "
                                      "contour vertex's outward normal (tracking.edges; NaN: none seen; soft grains, metrics.edges on)"),
        ("grad", "(P, 2, 2)", "1", "displacement gradient [[du/dx, du/dy], [dv/dx, dv/dy]], least-squares "
                                   "window"),
        ("C", "(P, 2, 2)", "1", "right Cauchy-Green tensor F^T F"),
        ("von_mises", "(P,)", "1", "von Mises measure of C (1 at rest)"),
        ("boundary", "(M, 2)", "px", "deformed boundary (x, y): the contour moved by the DIC field (contacts)"),
        ("outline", "(M, 2)", "px", "deformed outline (x, y), float32: the boundary at the visible edge, contact "
                                    "facets cut (area, perimeter, asphericity; metrics.observables)"),
    ])
    + _a(FIELDS, [
        ("seconds_io", "s", "reading this particle's ROI"),
        ("seconds_dic", "s", "correlating it"),
        ("seconds_edge", "s", "finding its edge"),
        ("area", "px^2", "area of the deformed outline"),
        ("perimeter", "px", "perimeter of the deformed outline"),
        ("asphericity", "1", "p^2 / (4 pi s) of the deformed outline"),
        ("vm_mean", "1", "mean von Mises measure over the particle (from the subsets' own gradients)"),
        ("vm_std", "1", "standard deviation of the von Mises measure over the particle"),
        ("converged_fraction", "1", "fraction of its points that converged"),
    ])
    + _a(OBSERVABLES, [
        ("frame", "1", "frame index"),
        ("n_particles", "1", "particles N"),
        *OBSERVABLE_SCALARS,
        ("box", "px", "(x_min, x_max, y_min, y_max) of the box in this frame"),
        ("units", "", "JSON {name: unit} of these attributes"),
    ])
    + _d(CONTACTS, [
        ("pairs", "(C, 2)", "1", "particle indices (i, j) in contact"),
        ("lengths", "(C,)", "px", "contact length l"),
        ("relative_lengths", "(C,)", "1", "l over the mean diameter of the pair"),
        ("wall_particles", "(W,)", "1", "particle of each wall contact"),
        ("walls", "(W,)", "1", "wall of each wall contact (x_min, x_max, y_min, y_max)"),
        ("wall_lengths", "(W,)", "px", "length of each wall contact"),
    ])
    + _d(SUMMARY, [
        ("frame", "(T,)", "1", "frame index"),
        *((n, "(T,)", u, d) for n, u, d in OBSERVABLE_SCALARS if n != "n_lost"),
        ("force", "(T,)", "N", "global force (mean over the relaxed window)"),
        ("P", "(T,)", "Pa", "global stress f / (piston length x grain height)"),
        ("strain", "(T,)", "1", "global strain of the box along the piston axis"),
        ("seconds", "(T,)", "s", "run time of the frame"),
    ])
    + _a(FIT, [
        ("fitted", "", "whether the fit was made: jamming, coordination, compaction, asphericity_vs_P, "
                       "contact_length_vs_dphi, crossover, vm_std_regime"),
        ("reason", "", "why it was not fitted"),
        ("model", "", "the fitted law"),
        ("params", "", "JSON {parameter: value}"),
        ("stderr", "", "JSON {parameter: standard error}"),
        ("n_points", "1", "frames the fit used"),
        ("index", "1", "jamming: first frame with P above metrics.jamming_pressure"),
        ("phi_J", "1", "jamming: packing fraction there"),
        ("Z_J", "1", "jamming: coordination there"),
        ("P_J", "Pa", "jamming: stress there"),
        ("C_c", "1", "crossover: von Mises measure between the two linear regimes"),
        ("C_c_stderr", "1", "crossover: its standard error"),
    ])
)

_DATASETS = {(i.where, i.name): i for i in LAYOUT if not i.attr}
_ATTRS = {(i.where, i.name): i for i in LAYOUT if i.attr}
#: the per-particle datasets written by the particle's task, and by the frame's metrics
TASK_FIELDS = ("u", "v", "grad_subset", "zncc", "status", "reference", "iterations", "edge_offset")
SUMMARY_COLUMNS = tuple((i.name, i.units, i.description) for i in LAYOUT if i.where == SUMMARY)


#: test hook: ``"PHASE:N"`` (or ``"PHASE"``) SIGKILLs the process at :func:`checkpoint` ``(PHASE, N)``: in the
#: middle of writing particle N (``particle``) or frame N (``frame``), after the ``summary``, in the middle of
#: the ``figures``, before the run is marked ``complete``; the kill-and-resume test's moments
KILL_AT_ENV = "DIC_RUN_TEST_KILL_AT"


def checkpoint(phase: str, n: int | None = None) -> None:
    """Die here (SIGKILL, nothing flushed or closed) when :data:`KILL_AT_ENV` names this moment (one moment, or
    several separated by commas: the first reached)."""
    want = os.environ.get(KILL_AT_ENV)
    if want and (phase if n is None else f"{phase}:{n}") in want.split(","):
        import signal

        os.kill(os.getpid(), signal.SIGKILL)


def frame_key(k: int) -> str:
    return f"{k:05d}"


def particle_key(i: int) -> str:
    return f"{i:04d}"


def _template(path: str) -> str:
    """The layout location of a concrete path: frame and particle keys become KKKKK and NNNN."""
    parts = path.strip("/").split("/")
    out = []
    for j, p in enumerate(parts):
        parent = parts[j - 1] if j else ""
        if parent == "frames" and re.fullmatch(r"\d{5}", p):
            p = "KKKKK"
        elif parent in ("particles", "contours", "points") and re.fullmatch(r"\d{4}", p):
            p = "NNNN"
        elif parent == "fits":
            p = "NAME"
        out.append(p)
    return "/" + "/".join(out)


def _attr_item(obj: h5py.HLObject, name: str) -> Item:
    key = (_template(obj.name), name)
    if key not in _ATTRS:
        raise KeyError(f"attribute {name!r} of {obj.name} is not in pipeline.store.LAYOUT")
    return _ATTRS[key]


def _put(group: h5py.Group, name: str, data) -> h5py.Dataset:
    """Write (or replace) dataset ``name`` of ``group`` with the unit and description of the layout."""
    where = _template(group.name)
    item = _DATASETS.get((where, "NNNN" if re.fullmatch(r"\d{4}", name) else name))
    if item is None:
        raise KeyError(f"dataset {name!r} of {group.name} is not in pipeline.store.LAYOUT")
    if name in group:
        del group[name]
    arr = np.asarray(data)
    if arr.dtype.kind == "U":
        arr = arr.astype(h5py.string_dtype())
    ds = group.create_dataset(name, data=arr)
    _text_attrs(ds, units=item.units, description=item.description)
    return ds


_STR = h5py.string_dtype()
_STR_TYPE = h5py.h5t.py_create(_STR, logical=True)  # the file type and dataspace of a scalar text attribute
_SCALAR = h5py.h5s.create(h5py.h5s.SCALAR)


def _text_attrs(obj: h5py.HLObject, **values: str) -> None:
    """New text attributes of ``obj``, as ``obj.attrs[name] = value`` writes them (scalar variable-length UTF-8
    strings), through h5py's low-level calls: the high-level ones cost ~0.1 ms each, 2.6 ms a particle and
    frame (13 datasets with two each), as much again as creating the datasets; these about 0.05 ms."""
    for name, value in values.items():
        attr = h5py.h5a.create(obj.id, name.encode(), _STR_TYPE, _SCALAR)
        attr.write(np.array(value, dtype=_STR))


def _set(obj: h5py.HLObject, **values) -> None:
    """Set attributes of ``obj``, each of which must be in the layout (dicts and lists as JSON)."""
    for name, value in values.items():
        _attr_item(obj, name)
        obj.attrs[name] = json.dumps(value) if isinstance(value, (dict, list)) else value


def fingerprint(path: Path, *, sampled: bool = True, blocks: int = 64, block: int = 2**16) -> dict:
    """What ``--resume`` compares of an input file: ``{"size", "blake2b"}``.

    ``sampled``: the hash covers the first ``block`` bytes (the header) and ``blocks`` blocks of ``block``
    bytes spread evenly over the file (4 MiB of a 500 Mpx frame, read in milliseconds); a file of at most
    that size is hashed whole. A change confined to bytes between the blocks of a file of the same size is not
    seen (a re-encoded or compressed frame changes everywhere). ``sampled=False``: the whole file.
    """
    p = Path(path)
    size = p.stat().st_size
    h = hashlib.blake2b(digest_size=16)
    with open(p, "rb") as fh:
        if not sampled or size <= (blocks + 1) * block:
            for chunk in iter(lambda: fh.read(2**20), b""):
                h.update(chunk)
        else:
            h.update(fh.read(block))
            for off in np.linspace(block, size - block, blocks).astype(np.int64):
                fh.seek(int(off), os.SEEK_SET)
                h.update(fh.read(block))
    return {"size": int(size), "blake2b": h.hexdigest()}


class Store:
    """An open run file (``mode`` as h5py's: ``"r"`` to read, ``"r+"`` to continue, ``"w"`` to create)."""

    def __init__(self, path: Path, *, mode: str = "r"):
        self.path = Path(path)
        self.f = h5py.File(self.path, mode)

    @classmethod
    def create(cls, path: Path, *, config: dict, frames: list[str], fingerprints: list[dict] | None = None,
               force: dict | None = None) -> Store:
        """A new run file: the run's metadata, and the :func:`fingerprint` of each frame and of the force log."""
        s = cls(path, mode="w")
        _set(s.f, software="granular-dic", version=dic.__version__, config=json.dumps(config, sort_keys=True),
             frames=json.dumps(frames), n_frames=len(frames), complete=False,
             frame_fingerprints=json.dumps(fingerprints), force_fingerprint=json.dumps(force),
             created=time.strftime("%Y-%m-%dT%H:%M:%S"))
        s.f.flush()
        return s

    @classmethod
    def reopen(cls, path: Path, *, config: dict, frames: list[str], fingerprints: list[dict],
               force: dict | None = None, force_path: Path | None = None, redo_changed: bool = False) -> Store:
        """Open an interrupted run; it must have been made with the same configuration and the same frames, by
        name and by content (:func:`fingerprint`), and the same force log. With ``redo_changed`` a changed
        force log is taken (the summary, fits and figures are redone from it at the end); a changed frame
        never is: what depends on it is every particle's track and fields, a run from scratch."""
        with cls(path, mode="r") as old:  # checked read-only: a refused file is left byte for byte as it was
            new_force = old._check_inputs(config, frames, fingerprints, force, force_path, redo_changed)
        s = cls(path, mode="r+")
        if new_force:
            _set(s.f, force_fingerprint=json.dumps(force))
            s.f.flush()
        return s

    def _check_inputs(self, config, frames, fingerprints, force, force_path, redo_changed) -> bool:
        """ValueError naming what differs from the run's inputs; True when a changed force log is taken."""
        a, path = self.f.attrs, self.path
        if json.loads(a["config"]) != json.loads(json.dumps(config, sort_keys=True)):
            raise ValueError(f"--resume: {path} was made with another configuration")
        if json.loads(a["frames"]) != frames:
            raise ValueError(f"--resume: {path} was made with other frames")
        if json.loads(a.get("frame_fingerprints", "null")) is None:
            raise ValueError(f"--resume: {path} has no fingerprints of its inputs (an older version made it): "
                             "rerun it from scratch")
        for name, old, new in zip(frames, json.loads(a["frame_fingerprints"]), fingerprints, strict=True):
            if old != new:
                what = (f"size {old['size']} -> {new['size']} bytes" if old["size"] != new["size"]
                        else "same size, other content")
                raise ValueError(f"--resume: frame {name} changed since {path} was begun ({what}): every "
                                 "particle's track and fields depend on it; rerun from scratch (remove the file "
                                 "or give another --out)")
        old_force = json.loads(a["force_fingerprint"])
        if old_force != force:
            if old_force is None or force is None:
                now = "a force log" if force is not None else "no force log"
                raise ValueError(f"--resume: {path} was begun with{'out' if old_force is None else ''} a force log, "
                                 f"now {now} is given: give the same --force")
            if not redo_changed:
                raise ValueError(f"--resume: force log {force_path} changed since {path} was begun: add "
                                 "--redo-changed to redo the summary, fits and figures from it")
            return True
        return False

    def close(self) -> None:
        self.f.close()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------------------------------- the run
    @property
    def attrs(self) -> dict:
        """The root attributes (run metadata and timings)."""
        return dict(self.f.attrs)

    def set_attrs(self, **values) -> None:
        """Set root attributes (names from :data:`LAYOUT`), flushed."""
        _set(self.f, **values)
        self.f.flush()

    @property
    def config(self) -> dict:
        return json.loads(self.f.attrs["config"])

    # ------------------------------------------------------------------------------- particles and tracks
    @property
    def tracked(self) -> bool:
        """Whether the particles and their tracks are written (a run stopped before: they are redone)."""
        return bool(self.f.attrs.get("tracked", False))

    def drop_tracks(self) -> None:
        """Forget particles and tracks written by a run stopped before it marked them written."""
        for name in ("particles", "tracks"):
            if name in self.f:
                del self.f[name]

    def has_particles(self) -> bool:
        return "particles" in self.f

    def write_particles(self, table) -> None:
        """The reference table (a :class:`tracking.ParticleTable`): geometry and contours."""
        g = self.f.create_group("particles")
        _put(g, "id", table.ids)
        _put(g, "kind", np.array(table.kinds))
        _put(g, "centroid", table.centroids)
        _put(g, "radius", table.radii)
        _put(g, "area", table.areas)
        _put(g, "bbox", table.bboxes)
        cg = g.create_group("contours")
        for p in table:
            _put(cg, particle_key(p.id), p.contour)
        g.create_group("points")

    def write_tracks(self, tracks, *, seconds_segmentation: float, seconds_tracking: float) -> None:
        """The tracked motion (a :class:`tracking.Tracks`), then the ``tracked`` mark (flushed last)."""
        tg = self.f.create_group("tracks")
        for name in ("translation", "matrix", "zncc", "status"):
            _put(tg, name, getattr(tracks, name))
        _set(self.f, seconds_segmentation=seconds_segmentation, seconds_tracking=seconds_tracking)
        self.f.flush()
        _set(self.f, tracked=True)
        self.f.flush()

    def tracks(self) -> dict[str, np.ndarray]:
        """``{translation, matrix, zncc, status}`` as stored."""
        return {name: self.f["tracks"][name][()] for name in ("translation", "matrix", "zncc", "status")}

    @property
    def n_particles(self) -> int:
        return len(self.f["particles"]["id"])

    def centroids(self) -> np.ndarray:
        return self.f["particles"]["centroid"][()]

    def kinds(self) -> list[str]:
        return list(self.f["particles"]["kind"].asstr()[()])

    def contour(self, pid: int) -> np.ndarray:
        return self.f["particles"]["contours"][particle_key(pid)][()]

    # ------------------------------------------------------------------------------- per-particle fields
    def particle_done(self, pid: int) -> bool:
        """Whether particle ``pid``'s fields are written in every frame."""
        pg = self.f["particles"]["points"]
        key = particle_key(pid)
        return key in pg and bool(pg[key].attrs.get("done", False))

    def write_particle(self, res, pid: int) -> None:
        """A particle's task result (:class:`pipeline.tasks.ParticleResult`) in every frame, then its points and
        their ``done`` mark (written last, flushed)."""
        key = particle_key(pid)
        for k in range(res.u.shape[0]):
            g = self._frame(k).require_group("particles").require_group(key)
            _put(g, "u", res.u[k])
            _put(g, "v", res.v[k])
            _put(g, "grad_subset", res.grad[k])
            for name in ("zncc", "status", "reference", "iterations"):
                _put(g, name, getattr(res, name)[k])
            if res.edge is not None:
                _put(g, "edge_offset", res.edge[k])
            _set(g, seconds_io=float(res.seconds_io[k]), seconds_dic=float(res.seconds_dic[k]),
                 seconds_edge=float(res.seconds_edge[k]) if res.seconds_edge is not None else 0.0)
            checkpoint("particle", pid)
        ds = _put(self.f["particles"]["points"], key, res.points)
        self.f.flush()
        _set(ds, done=True)
        self.f.flush()

    def points(self, pid: int) -> np.ndarray:
        """Reference DIC points of particle ``pid``, ``(P, 2)``."""
        return self.f["particles"]["points"][particle_key(pid)][()]

    def fields(self, k: int, pid: int, names: Iterable[str] = ("u", "v", "status"),
               optional: Iterable[str] = ()) -> dict[str, np.ndarray | None]:
        """Datasets ``names`` of particle ``pid`` in frame ``k``, and those of ``optional`` that are there (None
        where not: ``edge_offset`` of a rigid grain, of a run with ``metrics.edges`` off or written before)."""
        g = self.f["frames"][frame_key(k)]["particles"][particle_key(pid)]
        out = {name: g[name][()] for name in names}
        out.update({name: (g[name][()] if name in g else None) for name in optional})
        return out

    def particle_attrs(self, k: int, pid: int) -> dict:
        return dict(self.f["frames"][frame_key(k)]["particles"][particle_key(pid)].attrs)

    # ---------------------------------------------------------------------------------------------- frames
    def _frame(self, k: int) -> h5py.Group:
        """Group of frame ``k`` (created incomplete when new)."""
        g = self.f.require_group("frames")
        key = frame_key(k)
        if key not in g:
            _set(g.create_group(key), complete=False)
        return g[key]

    def frames(self) -> list[int]:
        """Indices of the frames with a group (complete or not)."""
        g = self.f.get("frames")
        return [] if g is None else sorted(int(k) for k in g)

    def complete_frames(self) -> list[int]:
        g = self.f.get("frames")
        if g is None:
            return []
        return sorted(int(k) for k in g if g[k].attrs.get("complete", False))

    def drop_incomplete(self) -> None:
        """Forget the per-frame products (observables, contacts) of frames that were not marked complete;
        the particles' fields stay (each particle has its own ``done`` mark)."""
        g = self.f.get("frames")
        if g is None:
            return
        for key in list(g):
            if not g[key].attrs.get("complete", False):
                for name in ("observables", "contacts"):
                    if name in g[key]:
                        del g[key][name]

    def write_frame(self, k: int, obs, pids: list[int], *, seconds_metrics: float) -> None:
        """Frame ``k``'s metrics (a :class:`metrics.FrameObservables` of the particles ``pids``, in order) and
        timings, then its ``complete`` mark (written last, flushed)."""
        grp = self._frame(k)
        pg = grp["particles"]
        for pid, go in zip(pids, obs.grains, strict=True):
            g = pg[particle_key(pid)]
            for name in ("grad", "C", "von_mises", "boundary"):
                _put(g, name, getattr(go, name))
            _put(g, "outline", np.asarray(go.outline, dtype=np.float32))  # for drawing: 2 ppm of 25 000 px
            _set(g, area=go.area, perimeter=go.perimeter, asphericity=go.asphericity, vm_mean=go.vm_mean,
                 vm_std=go.vm_std, converged_fraction=go.converged_fraction)
            checkpoint("frame", k)
        if obs.contacts is not None:
            c, cg = obs.contacts, grp.require_group("contacts")
            for name in ("pairs", "lengths", "relative_lengths", "wall_particles", "wall_lengths"):
                _put(cg, name, getattr(c, name))
            _put(cg, "walls", np.array(c.walls, dtype=str))
        og = grp.require_group("observables")
        b = obs.box
        _set(og, frame=int(k), n_particles=len(pids), box=np.array([b.x_min, b.x_max, b.y_min, b.y_max]),
             units=json.dumps({i.name: i.units for i in LAYOUT if i.where == OBSERVABLES and i.units}),
             **obs.scalars())
        t_io = sum(float(pg[particle_key(p)].attrs["seconds_io"]) for p in pids)
        t_dic = sum(float(pg[particle_key(p)].attrs["seconds_dic"]) for p in pids)
        t_edge = sum(float(pg[particle_key(p)].attrs.get("seconds_edge", 0.0)) for p in pids)
        total = t_io + t_dic + t_edge + seconds_metrics
        _set(grp, seconds_io=t_io, seconds_dic=t_dic, seconds_edge=t_edge, seconds_metrics=seconds_metrics,
             seconds=total,
             seconds_per_particle=total / max(len(pids), 1),
             n_points=int(sum(len(pg[particle_key(p)]["u"]) for p in pids)))
        self.f.flush()
        _set(grp, complete=True)
        self.f.flush()

    def frame_attrs(self, k: int) -> dict:
        return dict(self.f["frames"][frame_key(k)].attrs)

    def observables(self, k: int) -> dict:
        """The stored observables of frame ``k`` (its scalars and ``box``)."""
        return dict(self.f["frames"][frame_key(k)]["observables"].attrs)

    def contacts(self, k: int) -> dict[str, np.ndarray]:
        """The stored contacts of frame ``k``: the datasets of ``/frames/KKKKK/contacts`` (empty if none)."""
        grp = self.f["frames"][frame_key(k)]
        if "contacts" not in grp:
            return {"pairs": np.zeros((0, 2), np.int64), "lengths": np.zeros(0)}
        return {name: ds[()] for name, ds in grp["contacts"].items()}

    # --------------------------------------------------------------------------------------- end of run
    def write_summary(self, columns: dict[str, np.ndarray]) -> None:
        """``/summary``: the per-frame columns of :data:`SUMMARY_COLUMNS` present in ``columns``."""
        sg = self.f.require_group("summary")
        for name, _, _ in SUMMARY_COLUMNS:
            if name in columns:
                _put(sg, name, columns[name])

    def summary(self) -> dict[str, np.ndarray]:
        return {name: ds[()] for name, ds in self.f["summary"].items()}

    def write_fits(self, fits: dict[str, dict]) -> None:
        """``/fits/NAME`` for every fit: its attributes (``fitted``, and parameters or the reason)."""
        fg = self.f.require_group("fits")
        for name, fit in fits.items():
            if name in fg:
                del fg[name]
            _set(fg.create_group(name), **fit)

    def fits(self) -> dict[str, dict]:
        return {name: dict(g.attrs) for name, g in self.f["fits"].items()}


# ---------------------------------------------------------------------------------------------- the README
def readme_table() -> str:
    """The README's table of the layout (section ``hdf5-layout``, :mod:`pipeline.readme`), one row per
    dataset or attribute, in :data:`LAYOUT` order."""
    lines = ["| path | shape | units | content |", "|---|---|---|---|"]
    for i in LAYOUT:
        where = f"`{i.where}` attr `{i.name}`" if i.attr else f"`{i.path}`"
        lines.append(f"| {where} | {i.shape} | {i.units} | {i.description} |")
    return "\n".join(lines)

# ------------------------------------------------------------------------------------------------ reading
@dataclass(frozen=True)
class RunData:
    """What a finished (or interrupted) run file holds at the run level; see :func:`read_run`.

    Attributes
    ----------
    path : Path
    software, version, created : str
        Root attributes (empty when missing).
    complete : bool
        The whole run finished (``/`` attr ``complete``).
    kappa : float
        Fraction of soft particles (root attr ``kappa``, written when the run completes; NaN before).
    config : dict
        Every setting of the run (``{section: {key: value}}``).
    frames : list of str
        The frame files, in order.
    complete_frames : list of int
        Frames whose ``complete`` attribute is True.
    kinds : tuple of str
        ``"soft"`` or ``"rigid"`` per particle (empty before segmentation).
    summary : dict of str to ndarray of shape (T,)
        ``/summary`` (empty until the run completes).
    fits : dict of str to dict
        ``/fits/NAME`` attributes, JSON values decoded.
    """

    path: Path
    software: str
    version: str
    created: str
    complete: bool
    kappa: float
    config: dict
    frames: list[str]
    complete_frames: list[int]
    kinds: tuple[str, ...]
    summary: dict[str, np.ndarray]
    fits: dict[str, dict]


@dataclass(frozen=True)
class FrameFields:
    """The deformed particles of one frame of a run, for a field map; see :func:`read_frame_fields`.

    Attributes
    ----------
    frame : int
    frame_path : str
        The frame's image file as the run read it.
    complete : bool
        The frame's ``complete`` attribute.
    kinds : tuple of str
        Per particle.
    boundaries : list of ndarray of shape (M, 2)
        Deformed boundaries, px (NaN where the boundary could not be placed; absent particles: shape (0, 2)).
    points : list of ndarray of shape (P, 2)
        Deformed positions ``X + (u, v)`` of the DIC points, px (NaN where the point failed).
    von_mises : list of ndarray of shape (P,)
        von Mises measure of C at those points (NaN where unknown).
    diameters : ndarray of shape (N,)
        Reference diameters ``2 radius``, px.
    box : ndarray of shape (4,) or None
        ``x_min, x_max, y_min, y_max`` of the frame's box, px (None without observables).
    """

    frame: int
    frame_path: str
    complete: bool
    kinds: tuple[str, ...]
    boundaries: list[np.ndarray]
    points: list[np.ndarray]
    von_mises: list[np.ndarray]
    diameters: np.ndarray
    box: np.ndarray | None


def _open_run(path: Path) -> h5py.File:
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"run file not found: {p}")
    if not h5py.is_hdf5(p):
        raise ValueError(f"{p}: not an HDF5 run file (not a dic-run output)")
    try:
        f = h5py.File(p, "r")
    except OSError as e:
        raise ValueError(f"{p}: not an HDF5 run file ({e})") from e
    if "config" not in f.attrs or "frames" not in f.attrs:
        f.close()
        raise ValueError(f"{p}: not a dic-run output (no config or frames attribute)")
    return f


def check_run_file(path: Path) -> None:
    """ValueError unless ``path`` is a dic-run output (an HDF5 file with the run's attributes), naming it."""
    _open_run(path).close()


def _decoded(value):
    if isinstance(value, bytes):
        value = value.decode()
    if isinstance(value, str) and value[:1] in "{[":
        try:
            return json.loads(value)
        except json.JSONDecodeError:
            return value
    if isinstance(value, np.generic):
        return value.item()
    return value


def read_run(path: Path) -> RunData:
    """The run-level content of a run file (attributes, configuration, summary, fits), read only.

    Raises
    ------
    ValueError
        The file is missing, not HDF5, or not a dic-run output.
    """
    with _open_run(path) as f:
        a = f.attrs
        frames = f.get("frames")
        done = sorted(int(k) for k in frames if frames[k].attrs.get("complete", False)) if frames else []
        kinds = tuple(f["particles"]["kind"].asstr()[()]) if "particles" in f else ()
        summary = (
            {k: np.asarray(v[()], dtype=np.float64) for k, v in f["summary"].items()}
            if "summary" in f
            else {}
        )
        fits = (
            {name: {k: _decoded(v) for k, v in g.attrs.items()} for name, g in f["fits"].items()}
            if "fits" in f
            else {}
        )
        return RunData(
            path=Path(path),
            software=str(a.get("software", "")),
            version=str(a.get("version", "")),
            created=str(a.get("created", "")),
            complete=bool(a.get("complete", False)),
            kappa=float(a.get("kappa", np.nan)),
            config=json.loads(a["config"]),
            frames=json.loads(a["frames"]),
            complete_frames=done,
            kinds=kinds,
            summary=summary,
            fits=fits,
        )


def read_frame_fields(path: Path, frame: int) -> FrameFields:
    """Deformed outlines (boundaries in a run written before them), DIC points and von Mises values of every
    particle in frame ``frame`` of a run.

    ``frame`` counts from 0; negative values count from the end (-1: the last frame).

    Raises
    ------
    ValueError
        The file is not a run, or the frame is not in it.
    """
    with _open_run(path) as f:
        frames = json.loads(f.attrs["frames"])
        k = int(frame) + (len(frames) if int(frame) < 0 else 0)
        grp = f.get("frames")
        if grp is None or not 0 <= k < len(frames) or frame_key(k) not in grp:
            raise ValueError(f"{path}: no frame {frame} (the run has {len(frames)} frames)")
        g = grp[frame_key(k)]
        parts = f["particles"]
        kinds = tuple(parts["kind"].asstr()[()])
        pts = parts["points"]
        boundaries, points, vms = [], [], []
        for i in parts["id"][()]:
            key = particle_key(int(i))
            pg = g["particles"].get(key) if "particles" in g else None
            if pg is None or key not in pts or "u" not in pg:
                boundaries.append(np.zeros((0, 2)))
                points.append(np.zeros((0, 2)))
                vms.append(np.zeros(0))
                continue
            X = pts[key][()]
            points.append(X + np.column_stack([pg["u"][()], pg["v"][()]]))
            vms.append(pg["von_mises"][()] if "von_mises" in pg else np.full(len(X), np.nan))
            # the outline (the visible edge, facets cut) where the run stored one: what the raw image shows
            shape = "outline" if "outline" in pg else "boundary"
            boundaries.append(pg[shape][()] if shape in pg else np.zeros((0, 2)))
        box = np.asarray(g["observables"].attrs["box"], dtype=np.float64) if "observables" in g else None
        return FrameFields(
            frame=k,
            frame_path=frames[k],
            complete=bool(g.attrs.get("complete", False)),
            kinds=kinds,
            boundaries=boundaries,
            points=points,
            von_mises=vms,
            diameters=2.0 * parts["radius"][()],
            box=box,
        )
