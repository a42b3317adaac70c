"""The mechanical compaction experiment: its specification, the simulation, and the exact state of every step.

A run (`simulate`) builds the packing (`synthetic.compaction.packing`), meshes the grains
(`synthetic.compaction.mesh`), then advances the piston step by step, each step an energy minimum from the
previous one (`synthetic.compaction.solver`). The result, an `Experiment`, holds every node of every grain at
every step, the wall forces and the solver's contact status; the truth derived from it (geometry,
observables, contacts) is in `synthetic.compaction.truth`, the frames in `synthetic.compaction.render`.

The model, and why
    - Soft grains: P1 triangles, plane-stress incompressible neo-Hookean (`synthetic.compaction.material`):
      the grains are free cylinders on oiled glass, so plane stress; incompressibility is exact through the
      out-of-plane stretch, so no locking and no pressure field; the in-plane area shrinks under load,
      which is why the letter's von Mises measure of C falls below 1.
    - Rigid grains: rigid disks (E = 1.2 GPa against 0.45 MPa: no visible strain, C = I exactly); their
      contacts use the exact circle, frictionless, so they translate and never turn (2 degrees of freedom).
    - Contacts: frictionless penalty (`synthetic.compaction.contact`), node-to-curve for soft grains, point
      contacts for rigid ones; the penetration is the contact pressure over the penalty, a few
      micrometres (a third of a 2400 dpi pixel; ``ExperimentSpec.penalty_N_mm3``). Rigid grains pressed
      against each other past jamming (kappa = 0, or a rigid chain across the box) have no compliance left
      but the point penalty: the experiment ends before the pressure passes ``max_pressure_Pa``.
    - Quasi-static: each step minimises the total energy from the previous state (frictionless, so there is
      no path dependence within a step), with the piston displacement-controlled; gravity acts out of the
      plane (the grains lie on the scanner) and is left out.
    - Initial packing: random sequential addition, then the piston squeezes the frictionless rigid disks to
      their jamming point; step 0 has the piston ``steps_before_contact`` steps before it.
Convergence
    A frictionless packing past jamming rearranges at every step (chains buckle, grains slide); a step
    whose damped Newton iterations reach ``max_iterations`` is solved again in smaller piston increments
    (``max_substep_depth``); one that still fails is kept, logged and flagged (``solver[k].converged``,
    ``residual_N``); `bench/bench_compaction.py` prints the figures. The steps
    just past jamming are the costly ones (the packing is fragile there: a chain that buckles can unload
    the piston for a step); deeper in, a step takes 5-40 Newton iterations.

Coordinates are mm in the box frame: the box's lower corner is the origin, ``x`` to the right and ``y`` down
(the frame's orientation, so the mm -> px map is a scale and a shift, `synthetic.compaction.render.Layout`).
Forces are N for the grain height (``grain_height_mm``), stresses Pa.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from metrics.config import WALLS
from synthetic.compaction.mesh import DiskMesh, disk_mesh
from synthetic.compaction.packing import grain_kinds_and_radii, jammed_packing
from synthetic.compaction.solver import (
    Packing,
    StepStats,
    System,
)

__all__ = ["ExperimentSpec", "Experiment", "simulate", "MAX_FILL", "CODE_VERSION"]

logger = logging.getLogger(__name__)

#: bumped whenever the simulation's numbers change: part of the cache key
CODE_VERSION = 6
#: largest area fraction of the (uncompressed) box the grains may take: frictionless bidisperse disks between
#: walls jam near 0.75-0.80, so more grains than this cannot be placed loosely before the first step
MAX_FILL = 0.74


@dataclass(frozen=True, kw_only=True)
class ExperimentSpec:
    """Everything that defines a simulated experiment (frozen, validated; the cache key is its hash).

    Parameters
    ----------
    kappa : float
        Softness ratio ``n_soft / n`` in [0, 1] (``round(kappa n)`` soft grains).
    n_particles : int
        Grains (the letter: about 100 in its 270 x 202 mm box; ~85 is the most that fits there loosely).
    box_mm : (float, float)
        Box width (along x) and height (along y) with the piston fully out, mm.
    diameters_mm : (float, float)
        The two diameters; each kind has as many grains of each (the odd one out is small).
    n_steps : int
        Piston steps after step 0: frames ``0 .. n_steps``.
    piston_step_mm : float
        Piston advance per step.
    piston_wall : str
        The moving wall: ``"x_max"`` (default), ``"x_min"``, ``"y_min"`` or ``"y_max"``.
    steps_before_contact : int
        Step 0 has the piston this many steps before the position where the disks first jam (so the first
        frames are before jamming; fewer if the box is too short for it).
    seed : int
        Packing, kinds and sizes follow from it (the speckle and noise take their own seeds at rendering).
    E0_MPa : float
        Young's modulus of the soft grains (shear modulus ``E0 / 3``, incompressible).
    E_rigid_MPa : float
        Young's modulus of the rigid grains: they are rigid bodies, and it enters only the Hertz width of
        their point contacts (`synthetic.compaction.truth`).
    grain_height_mm : float
        Cylinder height: forces per unit thickness times it are the forces in N.
    boundary_spacing_mm, mesh_size_mm, mesh_grading : float
        Soft-grain mesh (`synthetic.compaction.mesh.disk_mesh`).
    rigid_boundary_spacing_mm : float
        Vertex spacing of the rigid grains' polygons (rendering and geometry; their contacts use the circle).
    penalty_N_mm3 : float
        Contact stiffness of soft-grain nodes: contact pressure per unit penetration (N/mm^3 = MPa/mm). At
        30 N/mm^3 a contact pressure of 0.1 MPa (a fifth of E0, beyond the letter's loads) penetrates by
        3.3 um, a third of the finest pixel (10.6 um at 2400 dpi); against the elastic indentation of a
        contact of half-width b (about ``p b / E0``) the penalty adds a compliance of ``E0 / (k b)``
        (0.75 % at b = 2 mm; the Hertz test holds at this value). A node's stiffness ``k w`` is then
        100-200 times an element's (``mu``): a penalty of 1000 N/mm^3 left Newton chattering on the active
        set (no loaded step of a random 40-grain packing converged); 30 converges every step.
    point_penalty_N_mm2 : float
        Stiffness of rigid-rigid and rigid-wall point contacts per mm of thickness: a contact force per
        thickness ``f`` overlaps by ``f / k`` (a chain at P = `max_pressure_Pa` through a 30 mm grain:
        ``f = P D`` = 6 N/mm, 3 um, a third of a 2400 dpi pixel as for the soft grains' penalty; at the
        letter's loads, tens of kPa, a tenth of a micrometre). 2e4 (0.3 um) made the rigid grains' terms
        ten times stiffer than needed and the Newton paths of a mixed packing's rearrangements longer:
        steps 4, 7 and 11 of a 40-grain kappa = 0.5 run did not converge in 200 iterations, which at 2e3
        converge in 110-210.
    tolerance : float
        Largest residual force on any node, and net residual force on any soft grain, relative to the piston
        force (`synthetic.compaction.solver`).
        The frames are rendered from the solved FE state, so the DIC truth is exact whatever the residual;
        the residual decides only how physical the state is (equilibrium, the force balance on the box, P
        consistent with the geometry). 1e-3 of the piston force on the largest nodal residual is ample.
    force_floor_N : float
        Reference force of the tolerance while the piston force is below it (before and near jamming):
        0.05 N, so the residual there is at most 0.05 mN, below the forces of the contacts it decides. It was
        2 N (2 mN): just past jamming the contacts carry 0.1-2 mN, and a state converged to 2 mN was not an
        equilibrium. On the 40-grain kappa = 0.5 bench, step 7 had 36 contacts and 13.8 mN on the piston;
        solved again from it to 0.05 mN it had none and no force (unjammed), and step 8 went from 47
        contacts to 57. The whole 61-step run took 325 s before and 299 s at 0.05 N (3245 Newton
        iterations: more at the light steps, fewer wasted on states that were not equilibria).
    contact_smoothing_mm : float
        Half-width ``eps`` of the smoothing of the contact penalty (`synthetic.compaction.contact.penalty`):
        the contact pressure ramps in quadratically from a gap of ``+eps`` to a penetration of ``eps``,
        so the Newton model changes smoothly as nodes enter or leave a contact. 0.02 um: a node at zero gap
        carries ``k eps / 4`` (0.15 Pa), nothing next to the letter's kPa, so the smoothing does not change
        the physics; 1 um (a tenth of the finest pixel) converged the quick runs in as many Newton
        iterations (fewer for kappa = 1, more for kappa = 0.5) but puts 7.5 kPa on a node at zero gap, an
        interaction range that shifts P near jamming. Contacts and their lengths count the nodes that carry
        pressure (gap below ``eps``).
    max_iterations : int
        Newton iterations of one solve before it is redone in sub-steps (``max_substep_depth``) or, at the
        deepest, reported unconverged. Most loaded steps of a random 40-grain packing converge in 5-40; the
        steps just past jamming, where force chains buckle and the grains rearrange, take hundreds: a
        kappa = 0.5 packing of 40 grains collapses there several times (the piston force falls from 0.3 N
        to 0.01 N in one step while the grains slide into the voids), a long Newton path of small steps
        as contacts open and close (up to 572 iterations at step 19, where P falls from 1.7 kPa to 0.3 kPa;
        200 left steps 4, 7, 11, 20 and 21 unconverged, residual up to 1 N, and halving the increment did
        not shorten that path).
    max_substep_depth : int
        A step not converged within ``max_iterations`` is solved again from the previous state in two half
        piston increments, each split again the same way when it fails, down to ``2^-max_substep_depth`` of
        ``piston_step_mm`` (`_advance`); only the whole steps are frames. A safeguard: a step that is only
        too far for the predictor converges in sub-steps (`tests/test_compaction.py` caps the iterations
        to show it), but a collapse of the packing (above) is as long a path from half as far; the 40-grain
        runs of `bench/bench_compaction.py` converge every step without one.
    max_pressure_Pa : float
        The experiment ends at the last step whose pressure ``P`` is at most this (the frames past it are
        not simulated: fewer than ``n_steps + 1`` frames). A packing whose rigid grains form a chain across
        the box past jamming (kappa = 0, or a rigid skeleton) has no compliance left but the point penalty:
        one more 0.5 mm piston step would press the disks into each other by tens of micrometres at MPa
        pressures, meaningless for rigid bodies. 200 kPa (0.44 E0) is beyond the soft packings' loads of
        the letter and keeps rigid overlaps below a micrometre (`point_penalty_N_mm2`).
    """

    kappa: float = 0.5
    n_particles: int = 40
    box_mm: tuple[float, float] = (270.0, 202.0)
    diameters_mm: tuple[float, float] = (20.0, 30.0)
    n_steps: int = 40
    piston_step_mm: float = 0.5
    piston_wall: str = "x_max"
    steps_before_contact: int = 2
    seed: int = 0
    E0_MPa: float = 0.45
    E_rigid_MPa: float = 1200.0
    grain_height_mm: float = 15.0
    boundary_spacing_mm: float = 0.5
    mesh_size_mm: float = 2.5
    mesh_grading: float = 0.5
    rigid_boundary_spacing_mm: float = 0.1
    penalty_N_mm3: float = 30.0
    point_penalty_N_mm2: float = 2.0e3
    tolerance: float = 1e-3
    force_floor_N: float = 0.05
    contact_smoothing_mm: float = 2e-5
    max_iterations: int = 600
    max_substep_depth: int = 2
    max_pressure_Pa: float = 2.0e5

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> None:
            raise ValueError(f"ExperimentSpec.{name}={getattr(self, name)!r}: {why}")

        for name in ("box_mm", "diameters_mm"):
            v = getattr(self, name)
            try:
                object.__setattr__(self, name, (float(v[0]), float(v[1])))
            except (TypeError, ValueError, IndexError):
                bad(name, "must be a pair of numbers")
            if len(v) != 2 or not all(np.isfinite(getattr(self, name))) or min(getattr(self, name)) <= 0:
                bad(name, "must be two positive numbers")
        if not 0.0 <= self.kappa <= 1.0:
            bad("kappa", "must be in [0, 1]")
        for name in ("n_particles", "n_steps", "seed", "steps_before_contact", "max_iterations", "max_substep_depth"):
            if not isinstance(getattr(self, name), (int, np.integer)) or isinstance(getattr(self, name), bool):
                bad(name, "must be an integer")
        if self.n_particles < 1:
            bad("n_particles", "must be >= 1")
        if self.n_steps < 1:
            bad("n_steps", "must be >= 1 (frames 0 .. n_steps)")
        if self.steps_before_contact < 0:
            bad("steps_before_contact", "must be >= 0")
        if self.max_iterations < 1:
            bad("max_iterations", "must be >= 1")
        if self.max_substep_depth < 0:
            bad("max_substep_depth", "must be >= 0")
        if self.piston_wall not in WALLS:
            bad("piston_wall", f"must be one of {WALLS}")
        for name in ("piston_step_mm", "E0_MPa", "E_rigid_MPa", "grain_height_mm", "boundary_spacing_mm",
                     "mesh_size_mm", "mesh_grading", "rigid_boundary_spacing_mm", "penalty_N_mm3",
                     "point_penalty_N_mm2", "tolerance", "force_floor_N", "max_pressure_Pa",
                     "contact_smoothing_mm"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float, np.floating)) and np.isfinite(v) and v > 0):
                bad(name, "must be a positive number")
        if self.mesh_size_mm < self.boundary_spacing_mm:
            bad("mesh_size_mm", f"must be >= boundary_spacing_mm={self.boundary_spacing_mm}")
        if self.boundary_spacing_mm > 0.25 * min(self.diameters_mm):
            bad("boundary_spacing_mm", "must be at most a quarter of the smaller diameter")
        w, h = self.box_mm
        axis = WALLS.index(self.piston_wall) // 2
        across = (h, w)[axis]
        if max(self.diameters_mm) >= across:
            bad("diameters_mm", f"the larger grain does not fit across the box ({across} mm)")
        n_large = 0
        n_soft = int(round(self.kappa * self.n_particles))
        for count in (n_soft, self.n_particles - n_soft):
            n_large += count // 2
        area = np.pi / 4 * ((self.n_particles - n_large) * self.diameters_mm[0] ** 2
                            + n_large * self.diameters_mm[1] ** 2)
        fill = area / (w * h)
        if fill > MAX_FILL:
            bad("n_particles", f"{self.n_particles} grains take {fill:.3f} of the {w} x {h} mm box; at most "
                f"{MAX_FILL} fit loosely before the first step (more grains than fit the box)")
        travel = self.piston_step_mm * (self.n_steps + self.steps_before_contact)
        if travel >= 0.5 * (w, h)[axis]:
            bad("n_steps", f"the piston would travel {travel} mm, more than half the box")

    @property
    def piston(self) -> int:
        """Index of the piston wall in ``("x_min", "x_max", "y_min", "y_max")``."""
        return WALLS.index(self.piston_wall)

    def to_dict(self) -> dict:
        """The fields as plain JSON values."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(self).items()}

    def key(self) -> str:
        """Hash of the spec and `CODE_VERSION` (the cache file name)."""
        text = json.dumps({"spec": self.to_dict(), "version": CODE_VERSION}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:20]


@dataclass(eq=False)
class Experiment:
    """A simulated experiment: the exact state of every grain at every step (build with `simulate`).

    Attributes
    ----------
    spec : ExperimentSpec
    kinds : tuple of str
        ``"soft"`` or ``"rigid"`` per grain.
    reference_centers_mm : ndarray of shape (N, 2)
    radii_mm : ndarray of shape (N,)
    walls_mm : ndarray of shape (n_steps + 1, 4)
        ``x_min, x_max, y_min, y_max`` at every step (``spec.n_steps + 1`` rows, fewer when the pressure
        reached ``spec.max_pressure_Pa``).
    positions_mm : ndarray of shape (n_steps + 1, n_points, 2)
        Every soft node and rigid centre (`System` order) at every step.
    wall_forces_N : ndarray of shape (n_steps + 1, 4)
        Force of the grains on each wall.
    contacts_raw : list of dict
        Per step, the solver's contact status (see `synthetic.compaction.truth.contact_report`).
    solver : list of `synthetic.compaction.solver.StepStats`
        Per step: Newton iterations, factorisations, residual and tolerance (N), seconds, converged, deepest
        penetration of an active term (mm).
    packing_seconds, seconds : float
        Time of the packing and of the whole simulation.
    """

    spec: ExperimentSpec
    kinds: tuple[str, ...]
    reference_centers_mm: np.ndarray
    radii_mm: np.ndarray
    walls_mm: np.ndarray
    positions_mm: np.ndarray
    wall_forces_N: np.ndarray
    contacts_raw: list
    solver: list
    packing_seconds: float = 0.0
    seconds: float = 0.0
    _system: System | None = field(default=None, repr=False)
    _meshes: dict | None = field(default=None, repr=False)
    _cache: dict = field(default_factory=dict, repr=False)

    # --------------------------------------------------------------------------------------- structure
    @property
    def n_steps(self) -> int:
        """Piston steps after step 0 (frames ``0 .. n_steps``)."""
        return len(self.walls_mm) - 1

    @property
    def n_frames(self) -> int:
        return len(self.walls_mm)

    @property
    def n_particles(self) -> int:
        return len(self.kinds)

    @property
    def kappa(self) -> float:
        return self.kinds.count("soft") / max(len(self.kinds), 1)

    @property
    def system(self) -> System:
        if self._system is None:
            self._system = _build_system(self.spec, Packing(self.kinds, self.reference_centers_mm, self.radii_mm),
                                         self.meshes)
        return self._system

    @property
    def meshes(self) -> dict[int, DiskMesh]:
        """Mesh of every grain (soft: the FE mesh; rigid: a triangulation of its polygon), own frame."""
        if self._meshes is None:
            self._meshes = _meshes(self.spec, self.kinds, self.radii_mm)
        return self._meshes

    def _check(self, grain: int, step: int | None = None) -> None:
        if not 0 <= grain < self.n_particles:
            raise ValueError(f"grain={grain}: must be in [0, {self.n_particles})")
        if step is not None and not 0 <= step <= self.n_steps:
            raise ValueError(f"step={step}: must be in [0, {self.n_steps}]")

    def box_mm(self, step: int) -> tuple[float, float, float, float]:
        """``(x_min, x_max, y_min, y_max)`` of the box at ``step``, mm."""
        self._check(0, step)
        return tuple(float(v) for v in self.walls_mm[step])

    def piston_force_N(self, step: int) -> float:
        """Force on the piston at ``step``, N (for the grain height)."""
        self._check(0, step)
        return float(self.wall_forces_N[step, self.spec.piston])

    def piston_length_mm(self) -> float:
        """Length of the piston wall (the box side it spans), mm."""
        w = self.walls_mm[0]
        return float(w[3] - w[2]) if self.spec.piston < 2 else float(w[1] - w[0])

    def pressure_Pa(self, step: int) -> float:
        """``P = f / (piston length x grain height)``, Pa."""
        return self.piston_force_N(step) / (self.piston_length_mm() * self.spec.grain_height_mm) * 1e6

    def elements(self, grain: int) -> np.ndarray:
        """Triangles of ``grain``'s mesh, ndarray of shape (m, 3), indices into `nodes_mm`."""
        self._check(grain)
        return self.meshes[grain].elements

    def reference_nodes_mm(self, grain: int) -> np.ndarray:
        """Reference node positions of ``grain`` in the box frame, ndarray of shape (n, 2), mm."""
        self._check(grain)
        return self.meshes[grain].nodes + self.reference_centers_mm[grain]

    def translation_mm(self, grain: int, step: int) -> np.ndarray:
        """Translation of a rigid grain at ``step`` (it never turns: frictionless contacts on a circle)."""
        s = self.system
        r = int(s.local[grain])
        return self.positions_mm[step, s.rigid_point[r]] - self.reference_centers_mm[grain]

    def nodes_mm(self, grain: int, step: int) -> np.ndarray:
        """Deformed node positions of ``grain`` at ``step``, ndarray of shape (n, 2), mm (box frame)."""
        self._check(grain, step)
        s = self.system
        if self.kinds[grain] == "soft":
            k = int(s.local[grain])
            return self.positions_mm[step, s.node_start[k] : s.node_start[k + 1]].copy()
        return self.reference_nodes_mm(grain) + self.translation_mm(grain, step)

    def boundary_mm(self, grain: int, step: int) -> np.ndarray:
        """Exact deformed boundary polygon (counter-clockwise), ndarray of shape (M, 2), mm."""
        return self.nodes_mm(grain, step)[: self.meshes[grain].n_boundary]

    def deformation_gradient(self, grain: int, step: int) -> np.ndarray:
        """In-plane ``F`` of every element of ``grain`` at ``step``, ndarray of shape (m, 2, 2)."""
        m = self.meshes[grain]
        x = self.nodes_mm(grain, step)
        return np.einsum("eai,eaj->eij", x[m.elements], m.shape_gradients())

    # ---------------------------------------------------------------------------------- exact fields (px)
    def _locate(self, grain: int, X_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Reference element holding each point (-1 outside) and its barycentric coordinates (P, 3)."""
        import matplotlib.tri as mtri

        key = ("finder", grain)
        if key not in self._cache:
            ref = self.reference_nodes_mm(grain)
            tri = mtri.Triangulation(ref[:, 0], ref[:, 1], self.elements(grain))
            self._cache[key] = tri.get_trifinder()
        e = np.asarray(self._cache[key](X_mm[:, 0], X_mm[:, 1]), dtype=np.int64)
        ref = self.reference_nodes_mm(grain)
        tri = self.elements(grain)[np.maximum(e, 0)]
        a, b, c = ref[tri[:, 0]], ref[tri[:, 1]], ref[tri[:, 2]]
        e1, e2, d = b - a, c - a, X_mm - a
        det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
        l1 = (d[:, 0] * e2[:, 1] - d[:, 1] * e2[:, 0]) / det
        l2 = (e1[:, 0] * d[:, 1] - e1[:, 1] * d[:, 0]) / det
        return e, np.column_stack([1.0 - l1 - l2, l1, l2])

    def displacement_px(self, grain: int, X_px: np.ndarray, step: int, layout) -> np.ndarray:
        """Exact displacement ``u = x - X`` (px) at reference points ``X_px`` (P, 2) of ``grain`` (frame px
        of ``layout``), from the P1 shape functions; NaN outside the grain."""
        self._check(grain, step)
        X_px = np.asarray(X_px, dtype=np.float64).reshape(-1, 2)
        e, lam = self._locate(grain, layout.to_mm(X_px))
        x = self.nodes_mm(grain, step)[self.elements(grain)[np.maximum(e, 0)]]
        xp = layout.to_px(np.einsum("pk,pki->pi", lam, x))
        u = xp - X_px
        u[e < 0] = np.nan
        return u

    def gradient(self, grain: int, X_px: np.ndarray, step: int, layout=None) -> np.ndarray:
        """Exact displacement gradient ``[[du/dx, du/dy], [dv/dx, dv/dy]]`` (DESIGN.md) at reference points
        ``X_px`` (P, 2): that of the element holding each point (dimensionless, the same in px and mm);
        NaN outside the grain. ``layout`` maps ``X_px`` to mm (required)."""
        self._check(grain, step)
        if layout is None:
            raise TypeError("gradient: layout is required to map X_px to the grain's reference frame")
        X_px = np.asarray(X_px, dtype=np.float64).reshape(-1, 2)
        e, _ = self._locate(grain, layout.to_mm(X_px))
        G = self.deformation_gradient(grain, step)[np.maximum(e, 0)] - np.eye(2)
        G[e < 0] = np.nan
        return G

    def boundary_px(self, grain: int, step: int, layout) -> np.ndarray:
        """Exact deformed boundary polygon of ``grain`` (M, 2) in frame px."""
        return layout.to_px(self.boundary_mm(grain, step))

    # --------------------------------------------------------------------------------------------- truth
    def observables(self, step: int) -> dict:
        """The step's observables under a run's ``/summary`` names (`synthetic.compaction.truth`)."""
        from synthetic.compaction.truth import observables

        self._check(0, step)
        return observables(self, step)

    def summary(self) -> dict:
        """Every step's observables as arrays."""
        from synthetic.compaction.truth import summary

        return summary(self)

    def grain_table(self, step: int) -> dict:
        """Per-grain exact area, perimeter, asphericity, von Mises mean/std, centroid at ``step`` (mm)."""
        from synthetic.compaction.truth import grain_table

        self._check(0, step)
        return grain_table(self, step)

    def contacts(self, step: int, layout=None):
        """The step's contacts (`metrics.Contacts`, in px of ``layout`` or in mm)."""
        from synthetic.compaction.truth import contacts

        self._check(0, step)
        if layout is None:
            return contacts(self, step)
        return contacts(self, step, scale=layout.px_per_mm, offset=layout.origin_px)

    def write_truth(self, path, layout):
        """Write truth.h5 (`synthetic.compaction.truth.write_truth`)."""
        from synthetic.compaction.truth import write_truth

        return write_truth(self, path, layout)

    def write_force_log(self, path, **options) -> np.ndarray:
        """Write the ~100 Hz force log CSV; returns the frame times (`synthetic.compaction.truth.force_log`)."""
        from synthetic.compaction.truth import write_force_log

        return write_force_log(self, path, **options)

    def frame_times(self, **options) -> np.ndarray:
        """The frame times (s) of the force log written with the same options."""
        from synthetic.compaction.truth import force_log

        return force_log(self, **options)[2]

    def metrics_settings(self, layout) -> dict:
        """A run's ``[metrics]`` settings for these frames: ``box`` (px at step 0), ``piston_wall``,
        ``piston_step`` (px per frame), ``pixel_size_mm``, ``grain_height_mm``, ``piston_length_mm``."""
        x0, x1, y0, y1 = self.box_mm(0)
        lo, hi = layout.to_px(np.array([x0, y0])), layout.to_px(np.array([x1, y1]))
        return {"box": [float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])], "piston_wall": self.spec.piston_wall,
                "piston_step": self.spec.piston_step_mm * layout.px_per_mm, "pixel_size_mm": 1.0 / layout.px_per_mm,
                "grain_height_mm": self.spec.grain_height_mm, "piston_length_mm": self.piston_length_mm()}

    # --------------------------------------------------------------------------------------------- frames
    def layout(self, px_per_mm: float = 4.0, margin_mm: float = 4.0):
        """Frame layout around the box at step 0 (`synthetic.compaction.render.make_layout`)."""
        from synthetic.compaction.render import make_layout

        return make_layout(self.box_mm(0), px_per_mm=px_per_mm, margin_mm=margin_mm)

    def render(self, step: int, layout, *, bits: int | None = 8, style=None, noise: float | None = None,
               quadrature: int = 2) -> np.ndarray:
        """Frame ``step`` (`synthetic.compaction.render.render_frame`): ``bits`` 8, 16 or None (float),
        ``style`` a `synthetic.compaction.render.RenderStyle` (grey levels, speckle, background, noise),
        ``noise`` (grey levels) overriding the style's, ``quadrature`` samples per pixel axis."""
        from synthetic.compaction.render import RenderStyle, render_frame

        self._check(0, step)
        style = style or RenderStyle()
        if noise is not None:
            style = dataclasses.replace(style, noise=float(noise))
        return render_frame(self, step, layout, style=style, bits=bits, quadrature=quadrature)

    def write_frames(self, out_dir, layout, *, bits: int = 8, style=None, quadrature: int = 2,
                     compression: str | None = None, steps=None) -> list[Path]:
        """One TIFF per step in ``out_dir`` (``frame_KKK.tif``); tiled BigTIFF by bands for large frames."""
        from synthetic.compaction.render import write_frame

        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        paths = []
        for k in range(self.n_frames) if steps is None else steps:
            p = out / f"frame_{k:03d}.tif"
            write_frame(self, k, p, layout, style=style, bits=bits, quadrature=quadrature, compression=compression)
            paths.append(p)
        return paths


# ------------------------------------------------------------------------------------------------ building
def _meshes(spec: ExperimentSpec, kinds, radii) -> dict[int, DiskMesh]:
    cache: dict[tuple, DiskMesh] = {}
    out = {}
    for g, (kind, r) in enumerate(zip(kinds, radii, strict=True)):
        if kind == "soft":
            key = ("soft", float(r))
            if key not in cache:
                cache[key] = disk_mesh(r, boundary_spacing=spec.boundary_spacing_mm, mesh_size=spec.mesh_size_mm,
                                       grading=spec.mesh_grading)
        else:
            key = ("rigid", float(r))
            if key not in cache:
                h = spec.rigid_boundary_spacing_mm
                cache[key] = disk_mesh(r, boundary_spacing=h, mesh_size=max(4.0 * h, r / 4), grading=0.5)
        out[g] = cache[key]
    return out


def _build_system(spec: ExperimentSpec, packing: Packing, meshes: dict[int, DiskMesh]) -> System:
    soft = {g: m for g, m in meshes.items() if packing.kinds[g] == "soft"}
    return System(packing, soft, mu=spec.E0_MPa / 3.0, penalty=spec.penalty_N_mm3,
                  point_penalty=spec.point_penalty_N_mm2, height=spec.grain_height_mm, eps=spec.contact_smoothing_mm,
                  margin=max(1.5, 4 * spec.boundary_spacing_mm), project=False)


def _walls_of_steps(spec: ExperimentSpec, jam_walls: np.ndarray) -> np.ndarray:
    p = spec.piston
    inward = -1.0 if p % 2 == 1 else 1.0  # the piston moves towards the opposite wall
    full = np.array([0.0, spec.box_mm[0], 0.0, spec.box_mm[1]])
    start = jam_walls[p] - inward * spec.piston_step_mm * spec.steps_before_contact
    start = min(start, full[p]) if inward < 0 else max(start, full[p])
    walls = np.repeat(jam_walls[None], spec.n_steps + 1, axis=0)
    walls[:, p] = start + inward * spec.piston_step_mm * np.arange(spec.n_steps + 1)
    return walls


def _predict(system: System, pos: np.ndarray, prev: np.ndarray | None, walls_prev: np.ndarray,
             walls: np.ndarray, piston: int) -> np.ndarray:
    """Start of a step's solve: of the previous state, its affine squeeze with the box (tangent grains stay
    tangent) and the secant extrapolation of the last increment, the one of lowest energy."""
    axis = piston // 2
    fixed = walls[piston ^ 1]
    scale = (walls[piston] - fixed) / (walls_prev[piston] - fixed)
    squeeze = pos.copy()
    squeeze[:, axis] = fixed + (pos[:, axis] - fixed) * scale
    candidates = [pos, squeeze]
    if prev is not None:
        candidates.append(pos + (pos - prev))
        candidates.append(squeeze + (pos - prev))
    energies = [system.energy(c, walls) for c in candidates]
    best = int(np.argmin(energies))
    logger.debug("predictor: energies %s, chose %d", [f"{e:.4g}" for e in energies], best)
    return candidates[best]


def _advance(system: System, spec: ExperimentSpec, pos: np.ndarray, prev: np.ndarray | None, walls_from: np.ndarray,
             walls_to: np.ndarray, depth: int) -> tuple[np.ndarray, StepStats]:
    """Equilibrium with the walls at ``walls_to`` from the equilibrium ``pos`` at ``walls_from`` (``prev``: the
    state one such increment before, for the predictor). A solve that does not converge within
    ``spec.max_iterations`` is redone from ``pos`` in two half increments of the piston, each split again
    the same way, down to ``2^-spec.max_substep_depth`` of the step. Returns the state and the step's
    stats: iterations, factorisations and seconds summed over every solve (the failed ones too), residual,
    tolerance and convergence of the last (the state kept: a frictionless equilibrium does not depend on
    the path to it, so a sub-step left unconverged on the way costs nothing once the next one converges),
    ``substeps`` the solves whose states were kept."""
    start = _predict(system, pos, prev, walls_from, walls_to, spec.piston)
    new, st = system.solve(start, walls_to, piston=spec.piston, tolerance=spec.tolerance,
                           force_floor=spec.force_floor_N, max_iterations=spec.max_iterations)
    if st.converged or depth >= spec.max_substep_depth:
        return new, st
    logger.info("compaction: piston at %.4f mm not converged after %d iterations (residual %.3g N): two half "
                "increments", walls_to[spec.piston], st.iterations, st.residual_N)
    mid = 0.5 * (walls_from + walls_to)
    half_prev = None if prev is None else pos - 0.5 * (pos - prev)  # a half increment before pos
    a, sa = _advance(system, spec, pos, half_prev, walls_from, mid, depth + 1)
    b, sb = _advance(system, spec, a, pos, mid, walls_to, depth + 1)
    return b, StepStats(iterations=st.iterations + sa.iterations + sb.iterations,
                        factorizations=st.factorizations + sa.factorizations + sb.factorizations,
                        residual_N=sb.residual_N, tolerance_N=sb.tolerance_N,
                        seconds=st.seconds + sa.seconds + sb.seconds, converged=sb.converged,
                        substeps=sa.substeps + sb.substeps)


def _report(system: System, pos: np.ndarray, walls: np.ndarray, min_force: float, e_rigid: float) -> dict:
    from synthetic.compaction.truth import contact_report

    return contact_report(system, pos, walls, min_force=min_force, E_rigid=e_rigid)


def simulate(
    spec: ExperimentSpec,
    *,
    cache_dir: str | Path | None = None,
    progress: bool | Callable[[int, int], None] | None = None,
) -> Experiment:
    """Run (or load from ``cache_dir``) the experiment ``spec``.

    Parameters
    ----------
    spec : ExperimentSpec
    cache_dir : path, optional
        Folder of cached runs: ``compaction-<spec.key()>.npz`` is loaded when present, written otherwise.
    progress : bool or callable, optional
        True logs every step at INFO; a callable is called as ``progress(step, n_frames)`` after each step.

    Returns
    -------
    Experiment

    Notes
    -----
    Reproducible: the same spec gives the same numbers (the packing is seeded, the solver deterministic).
    The experiment ends early, at the last step with ``P <= spec.max_pressure_Pa`` (its ``n_steps`` is then
    below ``spec.n_steps``).
    A step whose Newton iterations reach ``spec.max_iterations`` is logged as a warning and kept (its
    residual is in ``solver``).
    """
    if not isinstance(spec, ExperimentSpec):
        raise TypeError(f"spec must be an ExperimentSpec, got {type(spec).__name__}")
    path = None
    if cache_dir is not None:
        path = Path(cache_dir) / f"compaction-{spec.key()}.npz"
        if path.exists():
            from synthetic.compaction.truth import load_experiment

            logger.info("compaction: loading %s", path)
            return load_experiment(path, spec)
    t0 = time.perf_counter()
    rng = np.random.default_rng(spec.seed)
    kinds, radii = grain_kinds_and_radii(spec.n_particles, spec.kappa, spec.diameters_mm, rng)
    centres, jam_walls = jammed_packing(radii, spec.box_mm, piston=spec.piston, rng=rng)
    p = spec.piston
    full = np.array([0.0, spec.box_mm[0], 0.0, spec.box_mm[1]])
    if (p % 2 == 1 and jam_walls[p] > full[p] + 1e-9) or (p % 2 == 0 and jam_walls[p] < full[p] - 1e-9):
        raise ValueError(f"ExperimentSpec.n_particles={spec.n_particles}: the grains jam only with the piston at "
                         f"{jam_walls[p]:.1f} mm, outside the {spec.box_mm} mm box (more grains than fit the box)")
    t_pack = time.perf_counter() - t0
    packing = Packing(kinds, centres, radii)
    meshes = _meshes(spec, kinds, radii)
    system = _build_system(spec, packing, meshes)
    walls = _walls_of_steps(spec, jam_walls)
    logger.info("compaction: %d grains (%d soft), %d points, %d dof; piston %s from %.2f mm, jamming at %.2f mm",
                len(kinds), kinds.count("soft"), system.n_points, system.n_dof, spec.piston_wall, walls[0, p],
                jam_walls[p])
    pos = system.X0.copy()
    prev = None
    span = float(walls[0, 3] - walls[0, 2]) if p < 2 else float(walls[0, 1] - walls[0, 0])  # piston length
    positions, forces, reports, stats = [], [], [], []
    for k in range(spec.n_steps + 1):
        new, st = _advance(system, spec, pos, prev, walls[k - 1] if k else walls[k], walls[k], 0)
        if not st.converged:
            logger.warning("compaction: step %d not converged after %d iterations in %d sub-steps (residual %.3g N "
                           "> %.3g N)", k, st.iterations, st.substeps, st.residual_N, st.tolerance_N)
        rep = _report(system, new, walls[k], st.tolerance_N, spec.E_rigid_MPa)
        pressure = rep["wall_forces_N"][p] / (span * spec.grain_height_mm) * 1e6
        if k > 0 and pressure > spec.max_pressure_Pa:
            logger.info("compaction: step %d would reach P = %.4g Pa > max_pressure_Pa = %.4g Pa: the experiment "
                        "ends at step %d", k, pressure, spec.max_pressure_Pa, k - 1)
            walls = walls[:k]
            break
        prev, pos = pos, new
        positions.append(pos.copy())
        forces.append(rep["wall_forces_N"])
        reports.append(rep)
        stats.append(dataclasses.replace(st, max_penetration_mm=rep["max_penetration_mm"]))
        msg = (f"step {k}/{spec.n_steps}: piston {walls[k, p]:.2f} mm, force {rep['wall_forces_N'][p]:.4g} N, "
               f"{st.iterations} iterations, {st.seconds:.2f} s, residual {st.residual_N:.2g} N")
        if progress is True:
            logger.info("compaction: %s", msg)
        else:
            logger.debug("compaction: %s", msg)
            if callable(progress):
                progress(k, spec.n_steps + 1)
    exp = Experiment(spec=spec, kinds=kinds, reference_centers_mm=centres, radii_mm=radii, walls_mm=walls,
                     positions_mm=np.asarray(positions), wall_forces_N=np.asarray(forces), contacts_raw=reports,
                     solver=stats, packing_seconds=t_pack, seconds=time.perf_counter() - t0,
                     _system=system, _meshes=meshes)
    if path is not None:
        from synthetic.compaction.truth import save_experiment

        save_experiment(exp, path)
    return exp
