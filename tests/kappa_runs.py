"""Synthetic runs with known laws, one per softness ratio κ, as summaries and as run files.

Each run follows the letter's laws exactly, plus noise: ``Z - Z_J = k (φ - φ_J)^α``, eq. (1) for ``P`` with a
``φ_max`` rising with κ, ``<a>`` and ``<l>`` linear with slopes that rise linearly with κ up to the
saturation point ``KAPPA_S`` and stay flat beyond, ``φ - φ_J`` piecewise linear in ``<C>`` with the
cross-over ``C_C``, and ``σ_C`` linear in ``φ - φ_J`` up to a cut-off that rises with κ (and saturates).
One frame lies just above ``φ_J`` (by ``JAM_OFFSET``) and the jamming threshold ``THRESHOLD`` sits below its
pressure, so the jamming point found is the one chosen, to ``JAM_OFFSET``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from metrics import compaction_pressure
from pipeline.store import Store, frame_key


def put(group, name: str, data, units: str, description: str):
    """A dataset of a hand-made run file (these files imitate runs; real runs are written by Store only)."""
    arr = np.asarray(data)
    if arr.dtype.kind == "U":
        import h5py

        arr = arr.astype(h5py.string_dtype())
    ds = group.create_dataset(name, data=arr)
    ds.attrs["units"], ds.attrs["description"] = units, description
    return ds


def _frame_group(st: Store, k: int):
    return st.f.require_group("frames").require_group(frame_key(k))

PHI_J = 0.80
Z_J = 3.77
K = 4.8
ALPHA = 0.7
KAPPA_S = 0.8
A_PLATEAU = 5e-7  # 1/Pa, slope of <a>(P) beyond the saturation point
L_PLATEAU = 2.8  # slope of <l>(phi - phi_J) beyond it
C_C = 0.991
SMALL_SLOPE = -5.4  # d(phi - phi_J) / d<C> above C_c
LARGE_SLOPE = -1.5  # and below
VM_STD_SLOPE = 0.04
THRESHOLD = 5.0  # Pa
JAM_OFFSET = 3e-5
LAWS = {"E0": 0.45e6, "nu": 0.5, "Gamma": 1.0, "mu_M": 0.25, "alpha": ALPHA}
KAPPAS = tuple(np.round(np.arange(0.2, 1.01, 0.1), 2))


def phi_max(kappa: float) -> float:
    return 0.86 + 0.11 * kappa


def rise(kappa: float, plateau: float) -> float:
    """A law's slope at ``kappa``: linear in κ up to `KAPPA_S`, then ``plateau``."""
    return plateau * min(kappa, KAPPA_S) / KAPPA_S


def cutoff(kappa: float) -> float:
    """Where σ_C leaves its linear regime."""
    return 0.02 + 0.025 * min(kappa, KAPPA_S) / KAPPA_S


def summary(kappa: float, *, seed: int = 0, n: int = 30, noise: float = 1.0) -> dict[str, np.ndarray]:
    """Per-frame arrays with the names of a run file's /summary (``noise`` scales every noise)."""
    rng = np.random.default_rng([seed, int(round(100 * kappa))])
    dmax = 0.8 * (phi_max(kappa) - PHI_J)
    dphi = np.concatenate([[-0.02, -0.01, JAM_OFFSET], np.linspace(0.003, dmax, n)])
    phi = PHI_J + dphi
    above = dphi > 0
    d = np.where(above, dphi, 0.0)
    law = dict(LAWS, kappa=kappa, phi_max=phi_max(kappa), phi_0=PHI_J, Z_0=Z_J, k=K)
    P = np.where(above, compaction_pressure(np.where(above, phi, PHI_J), **law), 0.0)
    P = P * (1 + 0.02 * noise * rng.standard_normal(P.size)) + np.where(
        above, 0.0, np.abs(rng.normal(0, 1, P.size))
    )
    Z = Z_J + K * d**ALPHA + 0.02 * noise * rng.standard_normal(P.size)
    Z[~above] = Z_J - 0.5  # below jamming: loose
    Z[2] = Z_J  # the jamming frame
    d_c = SMALL_SLOPE * (C_C - 1.0)
    c = np.where(
        d <= d_c, 1.0 + d / SMALL_SLOPE, C_C + (d - d_c) / LARGE_SLOPE
    ) + 1e-5 * noise * rng.standard_normal(P.size)
    x_e = cutoff(kappa)
    c_std = (
        1e-3 + VM_STD_SLOPE * d + 0.08 * np.maximum(d - x_e, 0.0) + 2e-5 * noise * rng.standard_normal(P.size)
    )
    a = 1.001 + rise(kappa, A_PLATEAU) * P + 1e-5 * noise * rng.standard_normal(P.size)
    l = 0.02 + rise(kappa, L_PLATEAU) * d + 2e-4 * noise * rng.standard_normal(P.size)
    strain = np.linspace(0.0, 0.05, P.size)
    return {
        "frame": np.arange(P.size, dtype=np.float64),
        "phi": phi,
        "Z": Z,
        "Z_no_rattlers": Z,
        "n_contacts": Z * 15,
        "rel_contact_length": l,
        "vm_mean_soft": c,
        "vm_std_soft": c_std,
        "asphericity_soft": a,
        "force": 50.0 * P / P.max(),
        "P": P,
        "strain": strain,
        "seconds": np.ones(P.size),
    }


def config(**metrics) -> dict:
    """A run configuration (the sections the report reads), the jamming threshold of these runs."""
    m = {
        "pixel_size_mm": 25.4 / 2400,
        "grain_height_mm": 15.0,
        "piston_wall": "x_max",
        "jamming_pressure": THRESHOLD,
    }
    m.update(metrics)
    return {"metrics": m, "laws": dict(LAWS)}


def write_run(
    path: Path,
    s: dict[str, np.ndarray],
    *,
    kappa: float,
    complete: bool = True,
    cfg: dict | None = None,
    version: str | None = None,
    n_particles: int = 12,
) -> Path:
    """A run file with this summary: root attributes, particles, complete frames, /summary and /fits."""
    st = Store.create(
        Path(path), config=cfg or config(), frames=[f"frame_{k:03d}.tif" for k in range(len(s["phi"]))]
    )
    try:
        f = st.f
        n_soft = int(round(kappa * n_particles))
        g = f.create_group("particles")
        put(g, "id", np.arange(n_particles), "1", "particle id")
        put(g, "kind", np.array(["soft"] * n_soft + ["rigid"] * (n_particles - n_soft)), "1", "soft or rigid")
        put(g, "radius", np.full(n_particles, 40.0), "px", "equivalent radius")
        g.create_group("points")
        for k in range(len(s["phi"]) if complete else 2):
            _frame_group(st, k).attrs["complete"] = True
        if complete:
            sg = f.create_group("summary")
            for name, v in s.items():
                put(sg, name, v, "1", name)
            f.create_group("fits").create_group("jamming").attrs["fitted"] = False
            f.attrs["kappa"] = kappa
            f.attrs["complete"] = True
        if version is not None:
            f.attrs["version"] = version
        f.attrs["frames"] = json.dumps([f"frame_{k:03d}.tif" for k in range(len(s["phi"]))])
        assert frame_key(0) in f["frames"]
    finally:
        st.close()
    return Path(path)


# ------------------------------------------------------------------------------------------ a run with fields
#: grains of `write_field_run`: centre (x, y) px, radius px, kind, deformation gradient in frame 1
GRAINS = (
    ((70.0, 70.0), 50.0, "soft", ((0.96, 0.01), (0.01, 1.03))),
    ((170.0, 70.0), 50.0, "rigid", ((1.0, 0.0), (0.0, 1.0))),
    ((70.0, 175.0), 55.0, "soft", ((0.97, -0.02), (0.0, 1.02))),
    ((185.0, 180.0), 62.0, "soft", ((0.99, 0.0), (0.03, 0.98))),
)
FRAME_SHAPE = (250, 330)  # rows, cols


def _disk(c, r, n):
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return np.asarray(c) + r * np.column_stack([np.cos(t), np.sin(t)])


def write_field_run(d: Path, *, n_frames: int = 2) -> tuple[Path, dict]:
    """A run of `GRAINS` (each grain moves affinely about its centre) with its frame images (TIFF).

    DIC points lie on a 6 px grid at least 8 px inside each reference disk, so their hull stops short of the
    boundary (the band a field map must still fill). Returns the run file and the truth: per frame, each
    grain's deformed boundary, deformed points and von Mises value.
    """
    import tifffile
    from matplotlib.path import Path as MplPath

    from dic.strain import right_cauchy_green, von_mises

    d = Path(d)
    frames = []
    truth: dict = {}
    yy, xx = np.mgrid[0 : FRAME_SHAPE[0], 0 : FRAME_SHAPE[1]]
    pix = np.column_stack([xx.ravel(), yy.ravel()]).astype(np.float64)
    for k in range(n_frames):
        img = np.full(FRAME_SHAPE, 10, np.uint8)
        rows = []
        for c, r, kind, F in GRAINS:
            Fk = np.eye(2) + k / max(n_frames - 1, 1) * (np.asarray(F) - np.eye(2))
            contour = _disk(c, r, 240)
            g = np.arange(-r, r + 1, 6.0)
            X = np.asarray(c) + np.array([(a, b) for a in g for b in g if np.hypot(a, b) <= r - 8.0])
            move = lambda P, Fk=Fk, c=c: np.asarray(c) + (P - np.asarray(c)) @ Fk.T  # noqa: E731
            b = move(contour)
            vm = float(von_mises(right_cauchy_green((Fk - np.eye(2))[None]))[0])
            inside = MplPath(b).contains_points(pix).reshape(FRAME_SHAPE)
            img[inside] = 170 if kind == "soft" else 110
            rows.append({"boundary": b, "reference": X, "points": move(X), "vm": vm, "kind": kind})
        p = d / f"frame_{k:03d}.tif"
        tifffile.imwrite(p, img)
        frames.append(str(p))
        truth[k] = rows
    run = d / "fields.h5"
    st = Store.create(run, config=config(), frames=frames)
    try:
        f = st.f
        g = f.create_group("particles")
        put(g, "id", np.arange(len(GRAINS)), "1", "particle id")
        put(g, "kind", np.array([gr[2] for gr in GRAINS]), "1", "soft or rigid")
        put(g, "radius", np.array([gr[1] for gr in GRAINS]), "px", "equivalent radius")
        pg = g.create_group("points")
        for i, row in enumerate(truth[0]):
            put(pg, f"{i:04d}", row["reference"], "px", "reference DIC points").attrs["done"] = True
        for k, rows in truth.items():
            fg = _frame_group(st, k)
            for i, row in enumerate(rows):
                q = fg.require_group("particles").require_group(f"{i:04d}")
                u = row["points"] - row["reference"]
                put(q, "u", u[:, 0], "px", "u")
                put(q, "v", u[:, 1], "px", "v")
                put(q, "von_mises", np.full(len(u), row["vm"]), "1", "von Mises")
                put(q, "boundary", row["boundary"], "px", "deformed boundary")
            fg.create_group("observables").attrs["box"] = np.array([10.0, 320.0, 10.0, 245.0])
            fg.attrs["complete"] = True
        sg = f.create_group("summary")  # a summary with laws, for the κ figures beside it
        for name, v in summary(0.75).items():
            put(sg, name, v, "1", name)
        f.attrs["kappa"] = 0.75
        f.attrs["complete"] = True
    finally:
        st.close()
    return run, truth
