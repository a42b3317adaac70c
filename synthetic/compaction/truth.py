"""The exact truth of a simulated experiment: contacts from the solver, geometry, observables, truth.h5, force log.

Contacts (`contact_report`)
    Two grains are in contact when the solver's contact terms between them carry more than ``min_force``
    (the step's residual tolerance: the force the solution resolves). Contact length ``l``: the length of
    each side's boundary whose nodes carry contact pressure (gap below the penalty's smoothing ``eps``:
    `synthetic.compaction.contact.penalty`), averaged over the two sides of a soft-soft contact
    (`resolved_length`). Each end lies past the last loaded node, where the pressure extrapolated from the
    last two loaded nodes falls to zero: near the edge of a smooth frictionless contact the pressure goes as
    the square root of the distance to the edge (Hertz), so its square is linear there; the end is kept
    within the edge to the first unloaded node (halfway along it when the pressure does not fall outwards).
    A contact whose side has fewer than `RESOLVED_NODES` loaded nodes is not resolved by the boundary's
    spacing (0.5 mm by default, so a light contact's nodes give 0.5 or 1 mm whatever its width): its length
    is the 2-D Hertz width ``l = 2 b``, ``b = sqrt(4 f R* / (pi E*))`` from the pair's force (``f`` per unit
    thickness, ``R* = R1 R2 / (R1 + R2)``, plane stress ``1 / E* = 1 / E1 + 1 / E2``; a wall is rigid), which
    the model follows at such loads (tests/test_compaction.py: a disk between plates, and two soft disks,
    within a few % of Hertz at a tenth of the spacing; the old rule, each end halfway along the edge to the
    first unloaded node, was 30-400 % long at the default spacing below 1.5 mm). A soft grain against a
    rigid one (or a wall) lies on the circle (line) over the contact, so both sides have the soft side's
    length (to the chord-arc difference, ``h^2 / (24 R^2)`` relative). Rigid grains touch at a point in the
    model; their contact length is the Hertz width of the PVC contact they stand for, a few tenths of a mm.
Observables (`observables`), named and defined as a run's ``/summary/*`` (pipeline/report.py)
    ``phi``: sum of the deformed grain areas (exact polygons) over the box area at that step; ``Z``,
    ``Z_no_rattlers``: `metrics.coordination` on those contacts (rattlers: fewer than 2 contacts, walls
    counted, iterated); ``n_contacts``; ``rel_contact_length``: mean over grain-grain contacts of ``l`` over
    the mean reference diameter of the pair (0 without contacts, as a run writes); ``vm_mean_soft``,
    ``vm_std_soft``: mean and standard deviation of the von Mises measure of C (`dic.strain.von_mises`) over
    the soft grains' material, each element weighted by its reference area; ``asphericity_soft``: mean of
    ``p^2 / (4 pi s)`` of the soft grains' deformed polygons; ``force`` (N), ``P`` (Pa), ``strain``
    (`metrics.global_strain` of the box length along the piston axis).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np

import metrics
from dic.strain import right_cauchy_green, von_mises
from synthetic.compaction.solver import (
    RIGID_RIGID,
    RIGID_WALL,
    SOFT_RIGID,
    SOFT_SOFT,
    SOFT_WALL,
    System,
)

__all__ = [
    "contact_report",
    "observables",
    "summary",
    "grain_table",
    "contacts",
    "save_experiment",
    "load_experiment",
    "SUMMARY",
    "PAIR_KINDS",
    "REPORT_VERSION",
    "recompute_reports",
    "resolved_length",
]

logger = logging.getLogger(__name__)

#: the truth's /summary datasets: name, unit, description (a run's names, pipeline/report.py)
SUMMARY = [
    ("frame", "1", "frame index (= step)"),
    ("phi", "1", "packing fraction: sum of the deformed grain areas over the box area"),
    ("Z", "1", "coordination number 2 N_c / N over grain-grain contacts (solver's contact status)"),
    ("Z_no_rattlers", "1", "coordination without rattlers (fewer than 2 contacts, walls counted, iterated)"),
    ("n_contacts", "1", "grain-grain contacts"),
    ("rel_contact_length", "1", "mean contact length over the mean reference diameter of the pair"),
    ("vm_mean_soft", "1", "mean von Mises measure of C over the soft grains' material (area-weighted)"),
    ("vm_std_soft", "1", "standard deviation of the von Mises measure over the soft grains' material"),
    ("asphericity_soft", "1", "mean asphericity p^2 / (4 pi s) of the soft grains' deformed boundaries"),
    ("force", "N", "force on the piston (simulated equilibrium)"),
    ("P", "Pa", "global stress f / (piston length x grain height)"),
    ("strain", "1", "global strain of the box along the piston axis"),
]
PAIR_KINDS = ("soft-soft", "soft-rigid", "rigid-rigid")
_CAP = 1e3


#: loaded nodes a contact side needs for its length to come from the boundary (`resolved_length`); with
#: fewer, the Hertz width from the force. A disk between plates at 0.5 mm spacing (tests/test_compaction.py):
#: 3 loaded nodes +5 %, 4 +0.2 %, 5 -4.6 % against Hertz; at 0.25 mm, 3 nodes +13 to +25 %, 5 to 10 nodes
#: within 3 %
RESOLVED_NODES = 4


def active_length(polygon: np.ndarray, active: np.ndarray) -> float:
    """Length of a closed polygon's boundary under contact pressure: every edge between two ``active``
    vertices, and half of every edge from an active vertex to an inactive one."""
    a0 = np.asarray(active, dtype=bool)
    a1 = np.roll(a0, -1)
    seg = np.hypot(*(np.roll(polygon, -1, axis=0) - polygon).T)
    return float(np.sum(seg[a0 & a1]) + 0.5 * np.sum(seg[a0 != a1]))


def resolved_length(polygon: np.ndarray, pressure: np.ndarray) -> float:
    """Length of a closed polygon's boundary under contact pressure (``pressure > 0`` at a vertex), each end
    of a loaded run placed where the square of the pressure, extrapolated linearly from the run's last two
    vertices, reaches zero, within the edge to the first unloaded vertex (halfway along it when the run has
    one vertex or the pressure does not fall outwards). Module docstring."""
    p = np.asarray(polygon, dtype=np.float64)
    q = np.asarray(pressure, dtype=np.float64)
    n = len(p)
    act = q > 0
    seg = np.hypot(*(np.roll(p, -1, axis=0) - p).T)  # edge k: vertex k -> k + 1
    length = float(np.sum(seg[act & np.roll(act, -1)]))
    for k in np.nonzero(act)[0]:
        for step in (1, -1):
            out = (k + step) % n
            if act[out]:
                continue
            inner = (k - step) % n
            h_out = seg[k] if step == 1 else seg[out]
            h_in = seg[inner] if step == 1 else seg[k]
            p1, p2 = q[k] ** 2, q[inner] ** 2
            if act[inner] and inner != out and p2 > p1:
                length += min(h_out, h_in * p1 / (p2 - p1))
            else:
                length += 0.5 * h_out
    return length


def _hertz_length(f: np.ndarray, r_eff: np.ndarray, e_eff: float) -> np.ndarray:
    return 2.0 * np.sqrt(4.0 * np.maximum(f, 0.0) * r_eff / (np.pi * e_eff))


def contact_report(system: System, pos: np.ndarray, walls: np.ndarray, *, min_force: float,
                   E_rigid: float) -> dict:
    """The solver's contact status at a converged state (module docstring).

    Parameters
    ----------
    system : System
    pos : ndarray of shape (n_points, 2)
    walls : ndarray of shape (4,)
    min_force : float
        N; pairs carrying less are not in contact.
    E_rigid : float
        Young's modulus of the rigid grains, MPa (Hertz width of their point contacts).

    Returns
    -------
    dict
        ``pairs`` (C, 2) grain indices ``i < j``; ``pair_kind`` (C,) index into `PAIR_KINDS`;
        ``pair_force_N``; ``pair_length_mm`` (C,) and ``pair_side_lengths_mm`` (C, 2) (sides i, j);
        ``pair_location_mm`` (C, 2) mean of the active nodes; ``wall_grain``, ``wall_index`` (W,) (0..3 for
        x_min, x_max, y_min, y_max), ``wall_force_N``, ``wall_length_mm``, ``wall_location_mm``;
        ``wall_forces_N`` (4,) total force on each wall; ``max_penetration_mm``.
    """
    h = system.height
    c = system.contacts(pos, walls, both_passes=True)
    # the energy has one soft-soft pass (slave: the higher index); the other pass only measures lengths
    in_energy = ~((c.kind == SOFT_SOFT) & (c.slave < c.master))
    f = np.where(in_energy, c.force() * h, 0.0)
    active = c.gap < c.eps  # carrying force (`synthetic.compaction.contact.penalty`)
    radii = system.packing.radii
    n = len(radii)
    out: dict = {"wall_forces_N": system.wall_forces(c),
                 "max_penetration_mm": float(max(0.0, -c.gap[in_energy].min())) if in_energy.any() else 0.0}
    polys = {}

    def poly(g: int) -> np.ndarray:
        if g not in polys:
            s = int(system.local[g])
            polys[g] = pos[system.bnode[system.bstart[s] : system.bstart[s] + system.bcount[s]]]
        return polys[g]

    def side(sel: np.ndarray, g: int) -> tuple[float, int, np.ndarray]:
        """Soft grain g's boundary over the terms ``sel``: its loaded length (`resolved_length`), its loaded
        nodes and their mean position."""
        s = int(system.local[g])
        gaps = np.full(int(system.bcount[s]), _CAP)
        np.minimum.at(gaps, c.node[sel], np.where(np.isfinite(c.gap[sel]), c.gap[sel], _CAP))
        p = poly(g)
        act = gaps < c.eps
        # the penalty's pressure at each node, up to its constant (`synthetic.compaction.contact.penalty`)
        x = -gaps
        pressure = np.where(x >= c.eps, x, np.where(act, (x + c.eps) ** 2 / (4.0 * c.eps), 0.0))
        return (resolved_length(p, pressure), int(act.sum()),
                p[act].mean(axis=0) if act.any() else np.full(2, np.nan))

    def soft_length(lens, loaded, f_total, r_eff, e_eff) -> tuple[float, float]:
        """Both sides' lengths: the boundary's where every side has `RESOLVED_NODES`, else Hertz's."""
        if min(loaded) >= RESOLVED_NODES:
            return lens
        lh = float(_hertz_length(np.array(f_total / h), r_eff, e_eff))
        return (lh, lh)

    e_soft = 3.0 * system.mu  # incompressible neo-Hookean, plane stress
    gg = np.isin(c.kind, (SOFT_SOFT, SOFT_RIGID, RIGID_RIGID))
    lo, hi = np.minimum(c.slave, c.master), np.maximum(c.slave, c.master)
    key = lo * n + hi
    pairs, kinds, forces, lengths, sides, locs = [], [], [], [], [], []
    for k in np.unique(key[gg & active & in_energy]):
        sel = gg & (key == k)
        ftot = float(f[sel].sum())
        if ftot <= min_force:
            continue
        i, j = int(k // n), int(k % n)
        kind = int(c.kind[sel][0])
        r_eff = radii[i] * radii[j] / (radii[i] + radii[j])
        if kind == SOFT_SOFT:
            li, ni, pi_ = side(sel & (c.slave == i), i)
            lj, nj, pj = side(sel & (c.slave == j), j)
            loc = np.nanmean(np.vstack([pi_, pj]), axis=0)
            lens = soft_length((li, lj), (ni, nj), ftot, r_eff, e_soft / 2.0)
            code = 0
        elif kind == SOFT_RIGID:
            soft = int(c.slave[sel][0])
            ls, ns, loc = side(sel, soft)
            lens = soft_length((ls, ls), (ns,), ftot, r_eff, 1.0 / (1.0 / e_soft + 1.0 / E_rigid))
            code = 1
        else:
            lh = float(_hertz_length(np.array(ftot / h), r_eff, E_rigid / 2.0))
            lens = (lh, lh)
            ci, cj = pos[system.rigid_point[system.local[i]]], pos[system.rigid_point[system.local[j]]]
            loc = ci + (cj - ci) * radii[i] / (radii[i] + radii[j])
            code = 2
        pairs.append((i, j))
        kinds.append(code)
        forces.append(ftot)
        sides.append(lens)
        lengths.append(0.5 * (lens[0] + lens[1]))
        locs.append(loc)
    out["pairs"] = np.array(pairs, dtype=np.int64).reshape(-1, 2)
    out["pair_kind"] = np.array(kinds, dtype=np.int64)
    out["pair_force_N"] = np.array(forces, dtype=np.float64)
    out["pair_length_mm"] = np.array(lengths, dtype=np.float64)
    out["pair_side_lengths_mm"] = np.array(sides, dtype=np.float64).reshape(-1, 2)
    out["pair_location_mm"] = np.array(locs, dtype=np.float64).reshape(-1, 2)

    wg, wi, wf, wl, wloc = [], [], [], [], []
    wall_terms = np.isin(c.kind, (SOFT_WALL, RIGID_WALL))
    wkey = c.slave * 4 + c.master
    for k in np.unique(wkey[wall_terms & active]):
        sel = wall_terms & (wkey == k)
        ftot = float(f[sel].sum())
        if ftot <= min_force:
            continue
        g, w = int(k // 4), int(k % 4)
        if c.kind[sel][0] == SOFT_WALL:
            length, loaded, loc = side(sel, g)
            length = soft_length((length,), (loaded,), ftot, radii[g], e_soft)[0]
        else:
            length = float(_hertz_length(np.array(ftot / h), radii[g], E_rigid))
            cp = pos[system.rigid_point[system.local[g]]].copy()
            axis, sign = w // 2, (1.0 if w % 2 == 0 else -1.0)
            cp[axis] -= sign * radii[g]
            loc = cp
        wg.append(g)
        wi.append(w)
        wf.append(ftot)
        wl.append(length)
        wloc.append(loc)
    out["wall_grain"] = np.array(wg, dtype=np.int64)
    out["wall_index"] = np.array(wi, dtype=np.int64)
    out["wall_force_N"] = np.array(wf, dtype=np.float64)
    out["wall_length_mm"] = np.array(wl, dtype=np.float64)
    out["wall_location_mm"] = np.array(wloc, dtype=np.float64).reshape(-1, 2)
    return out


# --------------------------------------------------------------------------------------------- per step
def grain_table(exp, step: int) -> dict[str, np.ndarray]:
    """Per-grain exact values at ``step``: ``area_mm2``, ``perimeter_mm``, ``asphericity``, ``vm_mean``,
    ``vm_std`` (area-weighted over the grain's elements; 1 and 0 for rigid grains, whose C is I),
    ``centroid_mm`` (N, 2)."""
    key = ("grains", step)
    if key in exp._cache:
        return exp._cache[key]
    n = exp.n_particles
    polys = [exp.boundary_mm(g, step) for g in range(n)]
    area, perim, asph = metrics.shape_descriptors(polys)
    vm_mean, vm_std = np.ones(n), np.zeros(n)
    for g in range(n):
        if exp.kinds[g] != "soft":
            continue
        vm = element_von_mises(exp, g, step)
        w = exp.meshes[g].areas
        vm_mean[g] = np.sum(w * vm) / w.sum()
        vm_std[g] = np.sqrt(np.sum(w * (vm - vm_mean[g]) ** 2) / w.sum())
    out = {"area_mm2": area, "perimeter_mm": perim, "asphericity": asph, "vm_mean": vm_mean, "vm_std": vm_std,
           "centroid_mm": np.array([metrics.polygon_centroid(p) for p in polys])}
    exp._cache[key] = out
    return out


def element_von_mises(exp, grain: int, step: int) -> np.ndarray:
    """von Mises measure of ``C = F^T F`` on every element of ``grain`` at ``step``, ndarray of shape (m,)."""
    F = exp.deformation_gradient(grain, step)
    return von_mises(right_cauchy_green(F - np.eye(2)))


def contacts(exp, step: int, *, scale: float = 1.0, offset=(0.0, 0.0)) -> metrics.Contacts:
    """The step's contacts as a `metrics.Contacts` (lengths and locations in mm, or mapped by
    ``x_px = scale x_mm + offset``), relative lengths over the reference diameters."""
    rep = exp.contacts_raw[step]
    d = 2.0 * exp.radii_mm
    pairs = rep["pairs"]
    off = np.asarray(offset, dtype=np.float64)
    rel = rep["pair_length_mm"] / (0.5 * (d[pairs[:, 0]] + d[pairs[:, 1]])) if len(pairs) else np.zeros(0)
    wall_rel = rep["wall_length_mm"] / d[rep["wall_grain"]] if len(rep["wall_grain"]) else np.zeros(0)
    return metrics.Contacts(
        pairs=pairs.copy(),
        lengths=scale * rep["pair_length_mm"],
        relative_lengths=rel,
        locations=scale * rep["pair_location_mm"] + off,
        wall_particles=rep["wall_grain"].copy(),
        walls=tuple(metrics.Box.wall_names[w] for w in rep["wall_index"]),
        wall_lengths=scale * rep["wall_length_mm"],
        wall_relative_lengths=wall_rel,
        wall_locations=scale * rep["wall_location_mm"] + off,
        arcs=tuple(),
        tolerance=0.0,
        n_particles=exp.n_particles,
    )


def observables(exp, step: int) -> dict:
    """The step's observables under a run's ``/summary`` names (module docstring)."""
    key = ("obs", step)
    if key in exp._cache:
        return exp._cache[key]
    gt = grain_table(exp, step)
    x0, x1, y0, y1 = exp.box_mm(step)
    box = metrics.Box(x0, x1, y0, y1)
    ct = contacts(exp, step)
    coord = metrics.coordination(ct)
    soft = [g for g in range(exp.n_particles) if exp.kinds[g] == "soft"]
    if soft:
        vm = np.concatenate([element_von_mises(exp, g, step) for g in soft])
        w = np.concatenate([exp.meshes[g].areas for g in soft])
        vm_mean = float(np.sum(w * vm) / w.sum())
        vm_std = float(np.sqrt(np.sum(w * (vm - vm_mean) ** 2) / w.sum()))
        asph = float(np.mean(gt["asphericity"][soft]))
    else:
        vm_mean = vm_std = asph = float("nan")
    axis = exp.spec.piston // 2
    lengths = exp.walls_mm[:, 2 * axis + 1] - exp.walls_mm[:, 2 * axis]
    out = {
        "frame": step,
        "phi": metrics.packing_fraction(gt["area_mm2"], box),
        "Z": coord.z,
        "Z_no_rattlers": coord.z_no_rattlers,
        "n_contacts": coord.n_contacts,
        "rel_contact_length": ct.mean_relative_length() if ct.n_contacts else 0.0,
        "vm_mean_soft": vm_mean,
        "vm_std_soft": vm_std,
        "asphericity_soft": asph,
        "force": exp.piston_force_N(step),
        "P": exp.pressure_Pa(step),
        "strain": float(metrics.global_strain(lengths)[step]),
    }
    exp._cache[key] = out
    return out


def summary(exp) -> dict[str, np.ndarray]:
    """Every step's `observables` as arrays (the truth's ``/summary``)."""
    rows = [observables(exp, k) for k in range(exp.n_frames)]
    return {name: np.array([r[name] for r in rows], dtype=np.float64) for name, _, _ in SUMMARY}


# -------------------------------------------------------------------------------------------- cache file
#: version of `contact_report`'s numbers (2: the lengths of `resolved_length` and Hertz's below
#: `RESOLVED_NODES`). Not part of the cache key: an experiment cached with another version has its reports
#: recomputed from its stored states when it is loaded, and is written again (the states are the
#: simulation; the reports are read off them in a second per step)
REPORT_VERSION = 2

_REPORT_KEYS = ("pairs", "pair_kind", "pair_force_N", "pair_length_mm", "pair_side_lengths_mm", "pair_location_mm",
                "wall_grain", "wall_index", "wall_force_N", "wall_length_mm", "wall_location_mm")


def save_experiment(exp, path: str | Path) -> Path:
    """Write the simulated state to ``path`` (npz, written as ``path.part`` then renamed)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {
        "spec": np.array(json.dumps(exp.spec.to_dict())),
        "kinds": np.array(exp.kinds),
        "radii_mm": exp.radii_mm,
        "centers_mm": exp.reference_centers_mm,
        "walls_mm": exp.walls_mm,
        "positions_mm": exp.positions_mm,
        "wall_forces_N": exp.wall_forces_N,
        "times": np.array([exp.packing_seconds, exp.seconds]),
        "report_version": np.array(REPORT_VERSION),
    }
    for f in ("iterations", "factorizations", "residual_N", "tolerance_N", "seconds", "converged",
              "max_penetration_mm", "substeps"):
        arrays["solver_" + f] = np.array([getattr(s, f) for s in exp.solver])
    for k in _REPORT_KEYS:
        parts = [r[k] for r in exp.contacts_raw]
        arrays["n_" + k] = np.array([len(p) for p in parts])
        arrays["c_" + k] = np.concatenate(parts) if parts else np.zeros(0)
    tmp = path.with_name(path.name + ".part.npz")
    np.savez_compressed(tmp, **arrays)
    tmp.replace(path)
    return path


def load_experiment(path: str | Path, spec=None):
    """Read an experiment written by `save_experiment` (``spec``: checked against the stored one)."""
    from synthetic.compaction.experiment import Experiment, ExperimentSpec
    from synthetic.compaction.solver import StepStats

    with np.load(path, allow_pickle=False) as z:
        stored = json.loads(str(z["spec"]))
        sp = ExperimentSpec(**{k: tuple(v) if isinstance(v, list) else v for k, v in stored.items()})
        if spec is not None and sp != spec:
            raise ValueError(f"{path}: holds another spec than the one asked for")
        n_frames = len(z["walls_mm"])
        solver = [StepStats(int(z["solver_iterations"][k]), int(z["solver_factorizations"][k]),
                             float(z["solver_residual_N"][k]), float(z["solver_tolerance_N"][k]),
                             float(z["solver_seconds"][k]), bool(z["solver_converged"][k]),
                             float(z["solver_max_penetration_mm"][k]),
                             int(z["solver_substeps"][k]) if "solver_substeps" in z else 1)
                  for k in range(n_frames)]
        reports = [dict() for _ in range(n_frames)]
        for key in _REPORT_KEYS:
            counts = z["n_" + key]
            split = np.split(z["c_" + key], np.cumsum(counts)[:-1])
            for k in range(n_frames):
                reports[k][key] = split[k]
        for k in range(n_frames):
            reports[k]["wall_forces_N"] = z["wall_forces_N"][k]
            reports[k]["max_penetration_mm"] = float(z["solver_max_penetration_mm"][k])
            reports[k]["pairs"] = reports[k]["pairs"].reshape(-1, 2).astype(np.int64)
            reports[k]["pair_side_lengths_mm"] = reports[k]["pair_side_lengths_mm"].reshape(-1, 2)
            for loc in ("pair_location_mm", "wall_location_mm"):
                reports[k][loc] = reports[k][loc].reshape(-1, 2)
            for ik in ("pair_kind", "wall_grain", "wall_index"):
                reports[k][ik] = reports[k][ik].astype(np.int64)
        times = z["times"]
        version = int(z["report_version"]) if "report_version" in z else 1
        exp = Experiment(spec=sp, kinds=tuple(str(k) for k in z["kinds"]), reference_centers_mm=z["centers_mm"],
                         radii_mm=z["radii_mm"], walls_mm=z["walls_mm"], positions_mm=z["positions_mm"],
                         wall_forces_N=z["wall_forces_N"], contacts_raw=reports, solver=solver,
                         packing_seconds=float(times[0]), seconds=float(times[1]))
    if version != REPORT_VERSION:
        logger.info("compaction: %s holds contact reports of version %d, not %d: recomputed from its states",
                    path, version, REPORT_VERSION)
        exp = recompute_reports(exp)
        save_experiment(exp, path)
    return exp


def recompute_reports(exp):
    """The experiment with every step's `contact_report` computed again from its stored states (the solver's
    tolerance of each step as the contacts' ``min_force``, as `synthetic.compaction.simulate` does)."""
    import dataclasses

    system = exp.system
    reports = [contact_report(system, exp.positions_mm[k], exp.walls_mm[k], min_force=exp.solver[k].tolerance_N,
                              E_rigid=exp.spec.E_rigid_MPa) for k in range(len(exp.walls_mm))]
    return dataclasses.replace(exp, contacts_raw=reports, _cache={})


# ------------------------------------------------------------------------------------------------ force log
def force_log(exp, *, rate_hz: float = 100.0, speed_mm_per_min: float = 2.0, relax_s: float = 60.0,
              scan_s: float = 0.0, overshoot: float = 0.05, relax_time_s: float = 5.0, noise_N: float = 0.02,
              split: float = 0.5, seed: int = 0, steps=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The force log of the experiment: time (T,), the two sensors (T, 2) in N, and the frame times (K,).

    ``steps`` (increasing step indices, default every step): the steps scanned, one frame time each; the
    piston still moves and the packing relaxes at every step, so the log is the same.

    Before frame 0 the packing rests ``relax_s``. Each step then moves the piston ``piston_step_mm`` at
    ``speed_mm_per_min`` (the letter: 0.5 mm at 2 mm/min, 15 s) while the force ramps from the previous
    equilibrium to ``(1 + overshoot)`` times the new one, relaxes for ``relax_s`` (the letter: 1 min) back to
    the simulated equilibrium force with time constant ``relax_time_s``, and the frame is scanned (its time:
    the end of the relaxation; the piston then holds ``scan_s``); the log ends a second after the last
    frame. Each sensor carries ``split`` (and
    ``1 - split``) of the force plus Gaussian noise ``noise_N``. A run's relaxed window (the last 30 s before
    a frame) averages to the simulated force within ``overshoot * exp(-30 / relax_time_s)`` relative plus the
    noise of the mean.
    """
    if rate_hz <= 0 or speed_mm_per_min <= 0 or relax_s <= 0 or relax_time_s <= 0 or scan_s < 0:
        raise ValueError("force_log: rate, speed, relaxation times must be positive and scan_s >= 0")
    scanned = set(range(exp.n_frames) if steps is None else (int(k) for k in steps))
    if not scanned <= set(range(exp.n_frames)) or (steps is not None and list(steps) != sorted(scanned)):
        raise ValueError(f"force_log: steps={steps} must be increasing steps in [0, {exp.n_steps}]")
    rng = np.random.default_rng([seed, 31337])
    F = np.array([exp.piston_force_N(k) for k in range(exp.n_frames)])
    dt = 1.0 / rate_hz
    move = exp.spec.piston_step_mm / (speed_mm_per_min / 60.0)
    times, values, frames = [], [], []
    t = 0.0

    def seg(duration: float, fn) -> None:
        nonlocal t
        ts = t + np.arange(0.0, duration, dt)
        times.append(ts)
        values.append(fn(ts - t))
        t += duration

    seg(relax_s, lambda s: np.full_like(s, F[0]))
    if 0 in scanned:
        frames.append(t)
        if scan_s:
            seg(scan_s, lambda s: np.full_like(s, F[0]))
    for k in range(1, exp.n_frames):
        f0, f1 = F[k - 1], F[k]
        peak = f1 * (1.0 + overshoot)
        seg(move, lambda s, f0=f0, peak=peak: f0 + (peak - f0) * s / move)
        seg(relax_s, lambda s, f1=f1, peak=peak: f1 + (peak - f1) * np.exp(-s / relax_time_s))
        if k not in scanned:
            continue
        frames.append(t)
        if scan_s:
            seg(scan_s, lambda s, f1=f1: np.full_like(s, f1))
    seg(1.0, lambda s: np.full_like(s, F[-1]))  # the log runs on a second past the last frame
    time = np.concatenate(times)
    total = np.concatenate(values)
    sensors = np.column_stack([split * total, (1.0 - split) * total]) + rng.normal(0.0, noise_N, (len(time), 2))
    return time, sensors, np.array(frames)


def write_force_log(exp, path: str | Path, **options) -> np.ndarray:
    """Write `force_log` as CSV ``time_s,sensor1_N,sensor2_N`` (as pipeline/demo.py does); returns the frame
    times (s), one per frame, for a run's ``force.frame_times``."""
    time, sensors, frames = force_log(exp, **options)
    np.savetxt(path, np.column_stack([time, sensors]), delimiter=",", header="time_s,sensor1_N,sensor2_N",
               comments="", fmt="%.4f")
    return frames


# ------------------------------------------------------------------------------------------------ truth.h5
def _put(group, name: str, data, units: str, description: str):
    arr = np.asarray(data)
    if arr.dtype.kind == "U":
        import h5py

        arr = arr.astype(h5py.string_dtype())
    if name in group:
        del group[name]
    ds = group.create_dataset(name, data=arr)
    ds.attrs["units"] = units
    ds.attrs["description"] = description
    return ds


def write_truth(exp, path: str | Path, layout) -> Path:
    """Write the exact truth of every step to an HDF5 file (px quantities in ``layout``).

    Layout of the file: root attributes ``spec`` (JSON), ``px_per_mm``, ``origin_px`` (``x_px = px_per_mm
    x_mm + origin_px``), ``frame_shape``, ``n_frames``, ``kappa``, ``piston_wall``, ``grain_height_mm``,
    ``code_version``; ``/summary/*`` (`SUMMARY`: a run's names); ``/grains/`` (``kind``, ``radius_mm``,
    ``reference_center_px``, ``mesh/NNNN/elements``, ``mesh/NNNN/reference_nodes_px``, attribute
    ``n_boundary``); ``/frames/KKKKK/`` with the observables and solver figures as attributes, ``box`` (px),
    ``grains/NNNN/nodes_px`` and ``boundary``, the per-grain table (``area``, ``perimeter``,
    ``asphericity``, ``vm_mean``, ``vm_std``, ``centroid``) and ``contacts/`` (``pairs``, ``kinds``,
    ``lengths``, ``side_lengths``, ``relative_lengths``, ``forces``, ``locations``, ``wall_particles``,
    ``walls``, ``wall_lengths``, ``wall_forces``). Every dataset has ``units`` and ``description``.
    """
    import h5py

    from synthetic.compaction.experiment import CODE_VERSION

    path = Path(path)
    ppm = layout.px_per_mm
    tmp = path.with_name(path.name + ".part")
    with h5py.File(tmp, "w") as f:
        f.attrs["software"] = "granular-dic synthetic.compaction"
        f.attrs["spec"] = json.dumps(exp.spec.to_dict())
        f.attrs["px_per_mm"] = ppm
        f.attrs["origin_px"] = np.asarray(layout.origin_px)
        f.attrs["frame_shape"] = np.asarray(layout.shape)
        f.attrs["n_frames"] = exp.n_frames
        f.attrs["kappa"] = exp.kappa
        f.attrs["piston_wall"] = exp.spec.piston_wall
        f.attrs["grain_height_mm"] = exp.spec.grain_height_mm
        f.attrs["piston_length_mm"] = exp.piston_length_mm()
        f.attrs["code_version"] = CODE_VERSION
        f.attrs["report_version"] = REPORT_VERSION
        s = summary(exp)
        sg = f.create_group("summary")
        for name, unit, desc in SUMMARY:
            _put(sg, name, s[name], unit, desc)
        gg = f.create_group("grains")
        _put(gg, "kind", np.array(exp.kinds), "1", "soft or rigid")
        _put(gg, "radius_mm", exp.radii_mm, "mm", "nominal radius")
        _put(gg, "radius_px", exp.radii_mm * ppm, "px", "nominal radius")
        _put(gg, "reference_center_px", layout.to_px(exp.reference_centers_mm), "px", "reference centre (x, y)")
        mg = gg.create_group("mesh")
        for g in range(exp.n_particles):
            m = mg.create_group(f"{g:04d}")
            m.attrs["n_boundary"] = exp.meshes[g].n_boundary
            _put(m, "elements", exp.elements(g), "1", "triangles (node indices), counter-clockwise")
            _put(m, "reference_nodes_px", layout.to_px(exp.reference_nodes_mm(g)), "px",
                 "reference node positions (x, y); the first n_boundary are the boundary, in order")
        fg = f.create_group("frames")
        for k in range(exp.n_frames):
            fr = fg.create_group(f"{k:05d}")
            obs = observables(exp, k)
            for key, v in obs.items():
                fr.attrs[key] = v
            st = exp.solver[k]
            for key in ("iterations", "residual_N", "tolerance_N", "converged", "max_penetration_mm", "seconds",
                        "substeps"):
                fr.attrs["solver_" + key] = getattr(st, key)
            x0, x1, y0, y1 = exp.box_mm(k)
            lo, hi = layout.to_px(np.array([x0, y0])), layout.to_px(np.array([x1, y1]))
            _put(fr, "box", [lo[0], hi[0], lo[1], hi[1]], "px", "x_min, x_max, y_min, y_max of the box")
            gt = grain_table(exp, k)
            _put(fr, "area", gt["area_mm2"] * ppm**2, "px^2", "deformed grain area (exact polygon)")
            _put(fr, "perimeter", gt["perimeter_mm"] * ppm, "px", "deformed grain perimeter")
            _put(fr, "asphericity", gt["asphericity"], "1", "p^2 / (4 pi s) of the deformed boundary")
            _put(fr, "vm_mean", gt["vm_mean"], "1", "area-weighted mean von Mises measure of C per grain")
            _put(fr, "vm_std", gt["vm_std"], "1", "area-weighted standard deviation of the von Mises measure")
            _put(fr, "centroid", layout.to_px(gt["centroid_mm"]), "px", "area centroid of the deformed boundary")
            grp = fr.create_group("grains")
            for g in range(exp.n_particles):
                gk = grp.create_group(f"{g:04d}")
                nodes = layout.to_px(exp.nodes_mm(g, k))
                _put(gk, "nodes_px", nodes, "px", "deformed node positions (x, y)")
                _put(gk, "boundary", nodes[: exp.meshes[g].n_boundary], "px", "exact deformed boundary polygon")
            rep = exp.contacts_raw[k]
            ct = contacts(exp, k, scale=ppm, offset=layout.origin_px)
            cg = fr.create_group("contacts")
            _put(cg, "pairs", ct.pairs, "1", "grain indices (i, j), i < j, in contact (solver's status)")
            _put(cg, "kinds", np.array([PAIR_KINDS[i] for i in rep["pair_kind"]], dtype=str), "1", "pair kind")
            _put(cg, "lengths", ct.lengths, "px", "contact length l (mean of the two sides)")
            _put(cg, "side_lengths", rep["pair_side_lengths_mm"] * ppm, "px", "contact length seen from i and j")
            _put(cg, "relative_lengths", ct.relative_lengths, "1", "l over the mean reference diameter")
            _put(cg, "forces", rep["pair_force_N"], "N", "normal contact force")
            _put(cg, "locations", ct.locations, "px", "mean position of the contact")
            _put(cg, "wall_particles", ct.wall_particles, "1", "grain of each wall contact")
            _put(cg, "walls", np.array(ct.walls, dtype=str), "1", "wall of each wall contact")
            _put(cg, "wall_lengths", ct.wall_lengths, "px", "length of each wall contact")
            _put(cg, "wall_forces", rep["wall_force_N"], "N", "force of each wall contact")
    tmp.replace(path)
    return path
