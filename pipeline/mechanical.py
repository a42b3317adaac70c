"""The demo's mechanical experiment: a simulated compaction (:mod:`synthetic.compaction`) through the pipeline,
measured against its exact truth.

:func:`make_mechanical_experiment` simulates (or loads from the cache) the experiment of a ``[scene]`` section,
writes its frames, force log and ``truth.h5``, and gives the run's configuration (the box, piston step and
calibration from the simulation). :func:`compare_with_compaction_truth` measures a finished run against the
simulation, frame by frame:

- displacements at every DIC point against the finite-element map (exact: the frames are rendered from it),
  and the von Mises measure of C at every point against the element's exact gradient;
- the frame observables of the run (``/frames/KKKKK/observables``, the names of ``/summary``) against the
  truth's, computed from the exact geometry and the solver's contact status: φ, Z, the soft grains' mean
  asphericity and mean/std of 𝒞;
- contacts: the pairs found by the run against the solver's (missed and extra pairs), and the median relative
  error of the contact lengths over the pairs both have;
- the report's fits (:func:`metrics.kappa.compare_summaries`) on the run's summary and on the truth's.

The segmented particles are matched to the grains by their reference centroids.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from pipeline.store import Store

log = logging.getLogger("pipeline")

#: the demo's mechanical runs: subsets and grid sized to the grains at 4 px/mm (80 and 120 px), scaled with px/mm
DEMO_SUBSET_MM, DEMO_STEP_MM, DEMO_RIM_MM, DEMO_WINDOW_MM = 5.25, 1.75, 0.75, 5.0
#: ... except the subset, at most this many px: the speckle is drawn in px (`synthetic.compaction.render`), so
#: 21 px hold the same texture at any px/mm, while a subset of 5.25 mm (53 px at 10 px/mm) spans strain
#: gradients near the contacts that its affine shape cannot follow (displacement RMS 0.083 px at 10 px/mm)
DEMO_SUBSET_MAX_PX = 21
#: grains per box area when ``scene.n_particles`` is not given: loose enough to place, dense enough to jam
#: a few piston steps in (the packing is compressed to contact before step 0)
DEMO_FILL = 0.62
#: the jamming threshold of the demo's runs, Pa. A frictionless 40-grain packing jams at P -> 0+ (its first
#: loaded step carries tens of Pa); it passes the letter's 1 kPa (100 grains, sensors of its own) 5-10 steps
#: later, phi - phi_J = 0.01-0.02 past that onset, where Z has made most of its rise, so that a power law of
#: Z - Z_J from there is convex (the truth's alpha 2.2 at kappa = 1, 1.9 at 0.5: bench/bench_compaction.py,
#: 40 grains, 60 steps); from 200 Pa, a step or two past the onset, alpha is 0.85 +- 0.06 and 0.98 +- 0.07
#: (0.6-1.1 from 50 to 200 Pa). The kinematic scene's is the same (pipeline.demo)
DEMO_JAMMING_PA = 200.0
#: `metrics.MetricsSettings.unloaded_force` of the demo's runs, N: five times the force log's noise on a
#: frame's mean (0.02 N per sample over 3000 samples: 0.4 mN), above the simulation's resolution of a contact
#: force (the solver's tolerance, 0.05 mN before jamming): 2 mN, 0.9 Pa on a 150 mm piston. It was 10 mN
#: while the solver resolved 2 mN; on the resolved truth, frames at 4 Pa (9 mN) carry 55 contacts
DEMO_UNLOADED_N = 0.002
#: the soft grains' sequence in the demo's runs: "mixed" references with the quadratic shape from the frame
#: where a grain bends (`dic.sequence.SWITCH_BIAS_PX`), so that the points still on frame 0 are measured from it
#: without the affine subsets' bias. On the 40-grain mechanical bench at 4 px/mm (bench_compaction_pipeline.py)
#: the worst frame's displacement RMS 0.119 -> 0.065 px (kappa 0.5) and 0.083 -> 0.074 (kappa 1), light load
#: unchanged (0.033), |d<a>| 4.6e-4 -> 5.1e-4 and 3.1e-4 -> 2.4e-4, the fits agreeing with the truth's 10 and 8
#: of 12 as before; |d<C>| 2.6e-3 -> 3.9e-3 and 0.8e-3 -> 1.2e-3. At 10 px/mm 0.084 -> 0.066 and 0.061 -> 0.057
#: px, |d<C>| 2.3e-3 -> 5.5e-4 and 4.8e-4 -> 3.4e-4, |d<a>| 1.5e-3 -> 6.7e-4 and 3.3e-4 -> 3.0e-4, the fits 10 ->
#: 11 and 9 -> 9 of 12. The smaller <C> error of the affine runs at 4 px/mm was a cancellation: at kappa 0.5's
#: last frame their subsets read the grains' interior 8.6e-3 below the exact field at the same points, and the
#: rim band the points do not reach, 6.2e-3 lower in truth than the points' mean, took most of it back; the quadratic subsets read the interior ~1.3e-3 lower still (both shapes are biased
#: alike by the cubic terms of a field whose strain grows toward the contacts). The DIC takes 1.3 times as long
#: at 4 px/mm (kappa 0.5, one sitting: 86 -> 113 s, the run 164 -> 185 s; 12-parameter subsets when loaded). An ideal affine 21 px subset on the exact
#: field of kappa 0.5's last frame is biased by 0.12 px rms deep in the grains and 0.24-0.28 px within 14 px of
#: the edge, an ideal quadratic one by 0.036 and 0.043-0.067 (the closing note of 2026-12-17)
DEMO_SEQUENCE = {"soft_reference": "mixed", "switch_shape": True}


def cache_dir() -> Path:
    """Folder of cached simulations: ``$GRANULAR_DIC_CACHE`` or ``~/.cache/granular-dic``."""
    root = os.environ.get("GRANULAR_DIC_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "granular-dic"


def _odd(n: float) -> int:
    k = max(int(round(n)), 7)
    return k if k % 2 else k + 1


def spec_of(kappa: float, scene):
    """The :class:`synthetic.compaction.ExperimentSpec` of a ``[scene]`` section at softness ratio ``kappa``."""
    from synthetic.compaction import ExperimentSpec

    kw = {"kappa": float(kappa), "box_mm": tuple(float(v) for v in scene.box_mm), "n_steps": scene.piston_steps,
          "seed": int(scene.seed)}
    d1, d2 = ExperimentSpec.__dataclass_fields__["diameters_mm"].default
    grain = np.pi * (d1**2 + d2**2) / 8.0  # mean area of the bidisperse grains, mm^2
    kw["n_particles"] = (int(scene.n_particles) if scene.n_particles is not None
                         else max(int(DEMO_FILL * kw["box_mm"][0] * kw["box_mm"][1] / grain), 2))
    return ExperimentSpec(**kw)


def run_sections(exp, layout) -> dict:
    """The run's configuration sections for the experiment's frames (before the user's)."""
    ppm = layout.px_per_mm
    m = exp.metrics_settings(layout)
    return {
        "dic": {"subset": _odd(min(DEMO_SUBSET_MM * ppm, DEMO_SUBSET_MAX_PX))},
        "grid": {"step": max(int(round(DEMO_STEP_MM * ppm)), 2), "strain_window": DEMO_WINDOW_MM * ppm,
                 "rim": DEMO_RIM_MM * ppm},
        # the simulation's contacts are frictionless and its grains feel no in-plane body force: a contact
        # counts where the network's balance can load it (`metrics.MetricsSettings.force_balance`)
        "metrics": {**m, "jamming_pressure": DEMO_JAMMING_PA, "unloaded_force": DEMO_UNLOADED_N,
                    "force_balance": True, "contact_friction": 0.0},
        "sequence": dict(DEMO_SEQUENCE),
    }


def _match(centroids: np.ndarray, exp, layout) -> np.ndarray:
    """The grain behind every segmented particle: the nearest reference centre (px)."""
    from pipeline.demo import nearest

    return nearest(centroids, layout.to_px(exp.reference_centers_mm))


def make_mechanical_experiment(kappa: float, scene, out_dir: Path, sections: dict | None = None,
                               *, progress=True, steps: Sequence[int] | None = None, every: int = 1):
    """The mechanical experiment at ``kappa`` written under ``out_dir`` (``frames/``, ``force.csv``,
    ``truth.h5``, ``kinds.csv``): a :class:`pipeline.demo.Experiment`.

    ``steps``: the piston steps framed, evenly spaced from 0 (``[0, 5, 10]``: every fifth; default every
    step); the force log still holds every step, with a frame time at the framed ones. ``every``: without
    ``steps``, a frame every this many of the steps simulated (an experiment that ends early, past
    `synthetic.compaction.ExperimentSpec.max_pressure_Pa`, has fewer; every step when that leaves one)."""
    from pipeline.demo import Experiment
    from synthetic.compaction import simulate

    if steps is not None:
        steps = [int(k) for k in steps]
        stride = frame_stride(steps)
        if len(steps) < 2 or steps[0] != 0 or stride < 1 or steps != list(range(0, stride * len(steps), stride)) \
                or steps[-1] > scene.piston_steps:
            raise ValueError(f"steps={steps}: must be two or more piston steps evenly spaced from 0 to at most "
                             f"scene.n_steps={scene.piston_steps}")
    t = time.perf_counter()
    spec = spec_of(kappa, scene)
    exp = simulate(spec, cache_dir=cache_dir(), progress=progress)
    t_sim = time.perf_counter() - t
    bad = [s for s in exp.solver if not s.converged]
    if bad:
        log.warning("demo: %d of %d simulated steps did not converge to the solver's tolerance", len(bad),
                    len(exp.solver))
    if steps is None and every > 1:
        steps = list(range(0, exp.n_frames, int(every)))
        steps = steps if len(steps) > 1 else None
    layout = exp.layout(px_per_mm=scene.px_per_mm)
    t = time.perf_counter()
    paths, force, cfg = write_inputs(exp, layout, out_dir, sections, steps=steps)
    n_rigid = exp.kinds.count("rigid")
    framed = "" if steps is None else f" ({len(steps)} framed, every {frame_stride(steps)})"
    line = (f"mechanical compaction, {exp.n_particles} grains ({n_rigid} rigid, kappa {kappa:g}), {exp.n_steps} "
            f"steps{framed}, frames {layout.shape[1]} x {layout.shape[0]} px; simulated in {t_sim:.1f} s "
            f"({'cached' if exp.seconds > t_sim + 1 else 'computed'}), rendered in {time.perf_counter() - t:.1f} s")
    return Experiment(paths, force, cfg, line, lambda run: compare_with_compaction_truth(run, exp, layout,
                                                                                          steps=steps))


def frame_stride(steps: Sequence[int]) -> int:
    """Piston steps between two frames of the framed ``steps`` (0 for fewer than two)."""
    return int(steps[1]) - int(steps[0]) if len(steps) > 1 else 0


def write_inputs(exp, layout, out_dir: Path, sections: dict | None = None, *, steps: Sequence[int] | None = None):
    """A run's inputs for the simulated ``exp`` rendered with ``layout``, under ``out_dir``: the frames of
    ``steps`` (default every step) in ``frames/``, the force log ``force.csv`` (every step, a frame time at
    the framed ones), ``truth.h5`` and the kinds table ``kinds.csv`` (unless ``sections`` give one).
    Returns the frame paths, the force log and the run's configuration (`run_sections` with the piston
    step per frame and the frame times, then ``sections``)."""
    from pipeline.demo import with_sections, write_kinds_table

    stride = 1 if steps is None or len(steps) < 2 else frame_stride(steps)
    out_dir = Path(out_dir)
    paths = exp.write_frames(out_dir / "frames", layout, steps=steps)
    force = out_dir / "force.csv"
    times = exp.write_force_log(force, steps=steps)
    exp.write_truth(out_dir / "truth.h5", layout)
    user = {sec: dict(v) for sec, v in (sections or {}).items()}
    base = run_sections(exp, layout)
    base["metrics"]["piston_step"] *= stride  # px per frame
    # the scan times: the log's default (a frame at the end of each equal part of it) would put each window
    # up to the 15 s piston move past the frame (the log starts with a 60 s rest, each step moves 15 s)
    base["force"] = {"frame_times": [float(t) for t in times]}
    cfg = with_sections(base, user)
    if cfg.segmentation.kinds is None:
        table = write_kinds_table(paths[0], cfg, layout.to_px(exp.reference_centers_mm), exp.kinds,
                                  out_dir / "kinds.csv")
        cfg = with_sections(base, dict(user, segmentation=dict(user.get("segmentation", {}), kinds=str(table))))
    return paths, force, cfg


# ------------------------------------------------------------------------------------------ against truth
def _pair_key(i: int, j: int) -> tuple[int, int]:
    return (i, j) if i < j else (j, i)


def compare_with_compaction_truth(run: Path, exp, layout, *, steps: Sequence[int] | None = None) -> dict:
    """Measured against true, per frame, for a run on the frames of ``exp`` rendered with ``layout``
    (frame ``k`` is step ``steps[k]``; default: step ``k``).

    Returns
    -------
    dict
        ``"frames"``: one row per frame: ``converged`` (fraction of DIC points), ``disp_rms``, ``disp_max``
        (px), ``vm_rms`` (per point, soft grains), then ``X`` and ``X_true`` for every observable ``X`` of
        :data:`OBSERVABLE_NAMES`, ``P_true`` (Pa), ``vm_std_soft_true_at_points`` (the exact von Mises
        measure's spread over the soft grains' measured points, weighted as the run weighs them: what
        ``vm_std_soft`` can reach, against ``vm_std_soft_true`` over the whole grains, whose spread
        concentrates within a millimetre of the contacts, where no point of a 4 or 10 px/mm run lies),
        ``vm_mean_soft_true_at_points`` (the same for the mean: ``vm_mean_soft`` against it is the
        measurement's own error, it against ``vm_mean_soft_true`` what the points do not reach), ``contacts_missed``, ``contacts_extra``,
        ``contact_length_rel_err`` (median over the pairs found by both), and against the geometric truth
        (`_contact_errors`) ``contacts_missed_geometric``, ``contacts_extra_geometric``, ``Z_geometric``.
        ``"fits"``: :class:`metrics.kappa.Agreement` rows.
    """
    from dic.status import Status
    from dic.strain import right_cauchy_green, von_mises
    from metrics.fields import cell_areas, frame_strain, particle_strain
    from metrics.kappa import compare_summaries

    rows = []
    with Store(run) as store:
        match = _match(store.centroids(), exp, layout)
        kinds = store.kinds()
        cfg = store.config
        for k in store.complete_frames():
            step = k if steps is None else int(steps[k])
            errs, vm_errs, conv, at_points = [], [], [], []
            for i, g in enumerate(match):
                X = store.points(i)
                if not len(X):
                    continue
                got = store.fields(k, i, ("u", "v", "von_mises"))
                true = exp.displacement_px(int(g), X, step, layout)
                ok = np.isfinite(got["u"]) & np.isfinite(true[:, 0])
                conv.append(np.isfinite(got["u"]).mean())
                errs.append(np.hypot(got["u"] - true[:, 0], got["v"] - true[:, 1])[ok])
                if kinds[i] == "soft":
                    G = exp.gradient(int(g), X, step, layout)
                    vm_true = von_mises(right_cauchy_green(G))
                    vm = got["von_mises"]
                    keep = np.isfinite(vm) & np.isfinite(vm_true)
                    vm_errs.append((vm - vm_true)[keep])
                    if keep.any():  # the exact field where the run measures it, weighed and pooled as the run does
                        at_points.append(particle_strain(G, status=np.where(keep, Status.CONVERGED,
                                                                             Status.NOT_COMPUTED),
                                                         weights=cell_areas(X, store.contour(i), keep)))
            e = np.concatenate(errs) if errs else np.zeros(0)
            ev = np.concatenate(vm_errs) if vm_errs else np.zeros(0)
            obs, tru = store.observables(k), exp.observables(step)
            row = {"frame": k, "converged": float(np.mean(conv)) if conv else float("nan"),
                   "disp_rms": float(np.sqrt(np.mean(e**2))) if e.size else float("nan"),
                   "disp_max": float(e.max()) if e.size else float("nan"),
                   "vm_rms": float(np.sqrt(np.mean(ev**2))) if ev.size else float("nan")}
            for name in OBSERVABLE_NAMES:
                row[name] = float(obs[name])
                row[f"{name}_true"] = float(tru[name])
            row["P_true"] = float(tru["P"])
            pooled = frame_strain(at_points) if at_points else None
            row["vm_std_soft_true_at_points"] = pooled.std if pooled is not None else float("nan")
            row["vm_mean_soft_true_at_points"] = pooled.mean if pooled is not None else float("nan")
            row.update(_contact_errors(store, k, match, exp, step, layout))
            rows.append(row)
        measured = store.summary()
    kappa = exp.kinds.count("soft") / exp.n_particles
    laws, jp = cfg["laws"], float(cfg["metrics"]["jamming_pressure"])
    try:
        truth = exp.summary()
        if steps is not None:
            truth = {name: v[list(steps)] for name, v in truth.items()}
        fits = compare_summaries(measured, truth, kappa=kappa, jamming_pressure=jp, laws=laws)
    except (ValueError, KeyError) as err:  # a summary too short to fit: say so, do not stop the comparison
        log.warning("demo: fits not compared: %s", err)
        fits = []
    return {"frames": rows, "fits": fits}


#: the observables compared frame by frame (names of a run's /frames/KKKKK/observables and /summary)
OBSERVABLE_NAMES = ("phi", "Z", "n_contacts", "asphericity_soft", "vm_mean_soft", "vm_std_soft")


#: the geometric truth's tolerance, px: pairs whose exact boundaries come within the measured boundaries'
#: error near contacts (-0.02 to -0.11 px on the demo's frames at 4 and 10 px/mm: `metrics.contacts`)
GEOMETRIC_CONTACT_PX = 0.1


def _contact_errors(store: Store, k: int, match: np.ndarray, exp, step: int, layout) -> dict:
    """Contacts found against the solver's (``contacts_missed``, ``contacts_extra``, the median relative
    length error over the pairs of both), and against the geometric truth (``*_geometric``): the pairs whose
    exact boundaries come within `GEOMETRIC_CONTACT_PX`, what an image can tell when a contact's force is
    too light to indent the grains by the boundary error."""
    import metrics

    got = store.contacts(k)
    ct = exp.contacts(step, layout)
    true = {_pair_key(int(a), int(b)): float(l) for (a, b), l in zip(ct.pairs, ct.lengths, strict=True)}
    mine = {}
    for (a, b), l in zip(got["pairs"], got["lengths"], strict=True):
        mine[_pair_key(int(match[a]), int(match[b]))] = float(l)
    both = sorted(set(true) & set(mine))
    rel = [abs(mine[p] - true[p]) / true[p] for p in both if true[p] > 0]
    geo = metrics.find_contacts([exp.boundary_px(g, step, layout) for g in range(exp.n_particles)],
                                tolerance=GEOMETRIC_CONTACT_PX)
    near = {_pair_key(int(a), int(b)) for a, b in geo.pairs}
    return {"contacts_missed": len(set(true) - set(mine)), "contacts_extra": len(set(mine) - set(true)),
            "contact_length_rel_err": float(np.median(rel)) if rel else float("nan"),
            "contacts_missed_geometric": len(near - set(mine)), "contacts_extra_geometric": len(set(mine) - near),
            "Z_geometric": 2.0 * len(near) / exp.n_particles}
