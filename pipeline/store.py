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
