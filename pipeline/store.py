"""The HDF5 output of a run: layout, units, and what makes it resumable.

Layout (every dataset has ``units`` and ``description`` attributes)::

    /                          attrs: software, version, config (JSON), frames (JSON list), n_frames,
                               complete (bool: the whole run finished), created
    /particles/                id, kind, centroid, radius, area, bbox (reference frame)
    /particles/contours/NNNN   reference contour of particle NNNN, px
    /particles/points/NNNN     reference DIC points of particle NNNN, px; attr done (its fields are all
                               written in every frame)
    /tracks/                   translation (T, N, 2), matrix (T, N, 2, 2), zncc (T, N), status (T, N)
    /frames/KKKKK/             attrs: complete (bool), seconds, seconds_per_particle, seconds_io,
                               seconds_dic, seconds_metrics, n_points
        particles/NNNN/        u, v, grad_subset, zncc, status, reference, iterations (from the particle's
                               task); grad, C, von_mises, boundary (from the frame's metrics);
                               attrs area, perimeter, asphericity, vm_mean, vm_std, seconds_io, seconds_dic
        observables            attrs phi, Z, Z_no_rattlers, n_contacts, box, ... (one scalar each)
        contacts/              pairs, lengths, relative_lengths; wall_particles, walls, wall_lengths
    /summary/                  per-frame observables as arrays (written when the run completes)
    /fits/NAME                 attrs: model, parameter values and standard errors

Particles are correlated first (each particle through every frame, marked ``done`` once all its frames
are written), then the frames' metrics; a frame is complete only once its ``complete`` attribute is True,
which is written last, after every particle's fields and the frame's observables, and flushed: a reader
(or ``--resume``) never takes a partial frame for a complete one.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

import dic


def frame_key(k: int) -> str:
    return f"{k:05d}"


def particle_key(i: int) -> str:
    return f"{i:04d}"


def put(group: h5py.Group, name: str, data, units: str, description: str) -> h5py.Dataset:
    """Write (or replace) a dataset with its unit and description."""
    if name in group:
        del group[name]
    arr = np.asarray(data)
    if arr.dtype.kind == "U":
        arr = arr.astype(h5py.string_dtype())
    ds = group.create_dataset(name, data=arr)
    ds.attrs["units"] = units
    ds.attrs["description"] = description
    return ds


class Store:
    """An open run file."""

    def __init__(self, path: Path, *, mode: str):
        self.path = Path(path)
        self.f = h5py.File(self.path, mode)

    @classmethod
    def create(cls, path: Path, *, config: dict, frames: list[str]) -> Store:
        s = cls(path, mode="w")
        a = s.f.attrs
        a["software"] = "granular-dic"
        a["version"] = dic.__version__
        a["config"] = json.dumps(config, sort_keys=True)
        a["frames"] = json.dumps(frames)
        a["n_frames"] = len(frames)
        a["complete"] = False
        a["created"] = time.strftime("%Y-%m-%dT%H:%M:%S")
        s.f.flush()
        return s

    @classmethod
    def reopen(cls, path: Path, *, config: dict, frames: list[str]) -> Store:
        """Open an interrupted run; it must have been made with the same frames and configuration."""
        s = cls(path, mode="r+")
        old_cfg = json.loads(s.f.attrs["config"])
        if old_cfg != json.loads(json.dumps(config, sort_keys=True)):
            s.close()
            raise ValueError(f"--resume: {path} was made with another configuration")
        if json.loads(s.f.attrs["frames"]) != frames:
            s.close()
            raise ValueError(f"--resume: {path} was made with other frames")
        return s

    def close(self) -> None:
        self.f.close()

    # ---------------------------------------------------------------------------------------- frames
    def complete_frames(self) -> list[int]:
        g = self.f.get("frames")
        if g is None:
            return []
        return sorted(int(k) for k in g if g[k].attrs.get("complete", False))

    def frame_group(self, k: int) -> h5py.Group:
        """Group of frame ``k`` (created incomplete when new)."""
        g = self.f.require_group("frames")
        key = frame_key(k)
        if key not in g:
            g.create_group(key).attrs["complete"] = False
        return g[key]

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

    def mark_complete(self, grp: h5py.Group) -> None:
        self.f.flush()
        grp.attrs["complete"] = True
        self.f.flush()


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
    try:
        f = h5py.File(p, "r")
    except OSError as e:
        raise ValueError(f"{p}: not an HDF5 run file ({e})") from e
    if "config" not in f.attrs or "frames" not in f.attrs:
        f.close()
        raise ValueError(f"{p}: not a dic-run output (no config or frames attribute)")
    return f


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
    """Deformed boundaries, DIC points and von Mises values of every particle in frame ``frame`` of a run.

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
            boundaries.append(pg["boundary"][()] if "boundary" in pg else np.zeros((0, 2)))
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
