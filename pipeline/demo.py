"""``dic-run --demo OUT_DIR``: synthetic compaction experiments with known truth, through the whole pipeline.

One experiment per softness ratio κ of the ``[scene]`` section (:class:`SceneConfig`; ``--set
scene.kappa=0,0.5,1``). Each is made by :func:`make_experiment` (today the kinematic scene of
:func:`synthetic.scene.make_scene`: a bidisperse packing of soft and rigid disks compressed by a piston, each
particle with its own analytically rendered speckle and an exactly known affine motion), written as TIFF
frames and a force log, run through the same pipeline as ``--particles``, and compared with its truth:
displacement and von Mises errors, packing fraction and coordination, per frame, in ``demo_truth.md`` (and
the run's own report beside it). With several κ, the runs are then compared in the letter's κ figures
(:func:`pipeline.compare.report_runs`, PNG only: ``dic-run --report`` on the runs adds the PDFs) in
``OUT_DIR/report``.
"""

from __future__ import annotations

import csv
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tifffile

import metrics
from dic.strain import right_cauchy_green, von_mises
from pipeline.compare import describe_section, numbers, report_runs
from pipeline.config import Limit, RunConfig, build, check_section, stored_metrics
from pipeline.run import run_particles
from pipeline.store import Store
from synthetic.scene import SpeckleStyle, make_scene

log = logging.getLogger("pipeline")


MODELS = ("mechanical", "kinematic")


@dataclass(frozen=True, kw_only=True)
class SceneConfig:
    """The ``[scene]`` section of ``dic-run --demo`` (``--set scene.KEY=VALUE`` or ``--config``)."""

    model: str = field(default="mechanical", metadata={
        "doc": "mechanical (a simulated compaction, synthetic.compaction) or kinematic (affine motions)"})
    kappa: tuple[float, ...] = field(default=(0.7,), metadata={
        "doc": "softness ratio(s): one experiment per value, e.g. 0,0.5,1 (then the κ report)"})
    n_particles: int | None = field(default=None, metadata={"doc": "particles per experiment (none: fill the box)"})
    n_steps: int | None = field(default=None, metadata={
        "doc": "piston steps after the reference frame (none: 10; 40 for several κ of the mechanical model, "
               "whose κ figures need the compression deep past jamming, P to ~30 kPa)"})
    frame_every: int | None = field(default=None, metadata={
        "doc": "a frame every this many piston steps (none: 1; 2 for several κ of the mechanical model when "
               "n_steps is not given)"})
    px_per_mm: float = field(default=4.0, metadata={"doc": "scale of the frames, px per mm"})
    box_mm: tuple[float, float] = field(default=(170.0, 120.0), metadata={"doc": "box width and height, mm"})
    seed: int = field(default=3, metadata={"doc": "packing, speckles, noise (the same packing for every κ)"})

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise ValueError(f"scene.model={self.model!r}: must be one of {', '.join(MODELS)}")
        bad = [k for k in self.kappa if not 0.0 <= k <= 1.0]
        if bad:
            raise ValueError(f"scene.kappa={bad}: must be fractions in [0, 1]")
        if len(set(self.kappa)) != len(self.kappa):
            raise ValueError(f"scene.kappa={list(self.kappa)}: a value is repeated")
        if self.n_particles is not None and self.n_particles < 2:
            raise ValueError(f"scene.n_particles={self.n_particles}: must be >= 2")
        if self.n_steps is not None and self.n_steps < 1:
            raise ValueError(f"scene.n_steps={self.n_steps}: must be >= 1")
        if self.frame_every is not None and self.frame_every < 1:
            raise ValueError(f"scene.frame_every={self.frame_every}: must be >= 1")
        if not self.px_per_mm > 0:
            raise ValueError(f"scene.px_per_mm={self.px_per_mm}: must be > 0")
        if len(self.box_mm) != 2 or not min(self.box_mm) > 0:
            raise ValueError(f"scene.box_mm={self.box_mm}: must be [width, height] in mm, both > 0")

    @property
    def _deep(self) -> bool:
        return self.model == "mechanical" and len(self.kappa) > 1

    @property
    def piston_steps(self) -> int:
        """``n_steps``, or its default: 10, and 40 for several κ of the mechanical model (the letter's κ
        figures and fits need the packings well past jamming: a 24-grain box at κ 0.5 reaches 29 kPa at step
        40, φ 0.837, and is simulated in about a minute)."""
        return int(self.n_steps) if self.n_steps is not None else (40 if self._deep else 10)

    @property
    def stride(self) -> int:
        """``frame_every``, or its default: 1, and 2 for several κ of the mechanical model with ``n_steps``
        not given (its 40 steps; an ``n_steps`` given is framed at every step unless ``frame_every`` says)."""
        if self.frame_every is not None:
            return int(self.frame_every)
        return 2 if self._deep and self.n_steps is None else 1


#: ranges of the ``[scene]`` settings (:func:`pipeline.config.checked`)
SCENE_LIMITS = {
    "scene.kappa": Limit(lo=0, hi=1),
    "scene.n_particles": Limit(lo=2, hi=10_000),
    "scene.n_steps": Limit(lo=1, hi=1000),
    "scene.frame_every": Limit(lo=1, hi=1000),
    "scene.px_per_mm": Limit(lo=0, lo_open=True, hi=100),
    "scene.box_mm": Limit(lo=0, lo_open=True, hi=10_000),
    "scene.seed": Limit(lo=0, hi=2**32 - 1),
}


def scene_config(values: dict) -> SceneConfig:
    """A SceneConfig from ``{key: value}`` (``--set``/TOML values); unknown keys raise ValueError naming them."""
    kw = dict(values)
    for key in ("kappa", "box_mm"):  # "0,0.5,1" or one number as well as a list
        if key in kw and isinstance(kw[key], str | int | float) and not isinstance(kw[key], bool):
            kw[key] = numbers(kw[key], f"scene.{key}")
    return check_section("scene", SceneConfig, kw, limits=SCENE_LIMITS)


def describe_scene() -> str:
    """The ``[scene]`` section for ``dic-run --help``."""
    return "\n".join(["demo settings (dic-run --demo; other sections go to each run's configuration):",
                      *describe_section("scene", SceneConfig)])


def _force_log(path: Path, strain: np.ndarray, *, seed: int = 0) -> None:
    """100 Hz log: each step ramps the force while the piston moves (30 s), then relaxes (60 s)."""
    rng = np.random.default_rng(seed)
    f = 2000.0 * np.maximum(strain - 0.004, 0.0) ** 1.3 + 0.2  # N, a stiffening response
    t_all, f_all = [], []
    t0 = 0.0
    for k in range(len(f)):
        prev = f[k - 1] if k else 0.0
        t = t0 + np.arange(0, 90.0, 0.01)
        ramp = np.clip(t - t0, 0, 30) / 30
        v = prev + (f[k] - prev) * ramp + rng.normal(0, 0.02, len(t))
        t_all.append(t)
        f_all.append(v)
        t0 += 90.0
    t = np.concatenate(t_all)
    v = np.concatenate(f_all)
    half = v / 2
    np.savetxt(path, np.column_stack([t, half, v - half]), delimiter=",", header="time_s,sensor1_N,sensor2_N",
               comments="", fmt="%.4f")


#: the demo's speckle: denser and a little stronger than the scene's default (which tests segmentation on a
#: sparse pattern), so that the DIC errors show the engine rather than a starved speckle; 1.5 grey levels of
#: noise as in the core's tests
DEMO_STYLES = {
    "soft": SpeckleStyle(background=165.0, density=0.06, radius=(1.0, 2.0), amplitude=(25.0, 50.0)),
    "rigid": SpeckleStyle(background=115.0, density=0.06, radius=(1.0, 2.0), amplitude=(25.0, 50.0)),
}


def demo_scene(*, px_per_mm: float = 4.0, n_steps: int = 10, seed: int = 3, box_mm=(170.0, 120.0),
               n_particles: int | None = None, kappa: float = 0.7):
    """The demo's kinematic scene (a :class:`synthetic.scene.Scene`) with a fraction ``kappa`` of soft grains."""
    return make_scene(px_per_mm=px_per_mm, n_steps=n_steps, seed=seed, rigid_fraction=1.0 - kappa, box_mm=box_mm,
                      n_particles=n_particles, styles=DEMO_STYLES, noise=1.5)


def demo_config(scene, **sections):
    """The demo's run configuration: grid and subsets sized to its small particles, the box known."""
    x_left, y_top, width, height = scene.box_px
    step_px = width * float(scene.squeeze[0] - scene.squeeze[1])
    base = {
        "dic": {"subset": 21},
        "grid": {"step": 7, "strain_window": 20.0, "rim": 3.0},
        "metrics": {"box": [x_left, x_left + width, y_top, y_top + height], "piston_step": step_px,
                    "pixel_size_mm": 1.0 / scene.px_per_mm, "jamming_pressure": 200.0},
    }
    return with_sections(base, sections)


def write_demo_inputs(scene, out_dir: Path) -> tuple[list[Path], Path]:
    """Frames (TIFF) and force log of the scene under ``out_dir`` (always rewritten: never stale)."""
    fdir = Path(out_dir) / "frames"
    fdir.mkdir(parents=True, exist_ok=True)
    paths = []
    for k in range(scene.n_steps + 1):
        p = fdir / f"frame_{k:03d}.tif"
        tifffile.imwrite(p, scene.render(k, quadrature=2))
        paths.append(p)
    force = Path(out_dir) / "force.csv"
    _force_log(force, 1.0 - np.asarray(scene.squeeze))
    return paths, force


def write_kinds_table(frame: Path, cfg: RunConfig, centers: np.ndarray, kinds, path: Path) -> Path:
    """``id,kind`` of every particle the run's segmentation will find in ``frame``, from the truth: each takes
    the kind of the nearest true centre (``centers`` (N, 2) px, ``kinds`` N strings).

    The grey-level rule cannot tell the kinds apart when there is one kind only (κ = 0 or 1): the table gives
    the run the true kinds, so its κ is right.
    """
    from pipeline.run import segment_reference

    table = segment_reference(frame, cfg)  # the run's own segmentation: the same particles and ids
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["id", "kind"])
        for pid, j in zip(table.ids, nearest(table.centroids, centers), strict=True):
            w.writerow([int(pid), kinds[j]])
    return path


def nearest(points: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """Index of the nearest of ``centers`` (N, 2) for every row of ``points`` (P, 2)."""
    d = np.hypot(*(np.asarray(points)[:, None, :] - np.asarray(centers)[None]).transpose(2, 0, 1))
    return np.argmin(d, axis=1)


def with_sections(base: dict, sections: dict) -> RunConfig:
    """``base`` (``{section: {key: value}}``) updated by ``sections``, as a validated RunConfig."""
    merged = {sec: dict(values) for sec, values in base.items()}
    for sec, values in sections.items():
        merged.setdefault(sec, {}).update(values)
    return build(merged)


@dataclass(frozen=True)
class Experiment:
    """One synthetic experiment, ready for the pipeline: what the demo needs from whatever makes it.

    Attributes
    ----------
    frames : list of Path
    force : Path
        The force log.
    config : RunConfig
        The run's configuration (the experiment's own settings, then the user's sections).
    summary : str
        One line describing it.
    truth : callable
        ``truth(run_path) -> dict`` with a list ``"frames"`` of per-frame rows measured against true.
    """

    frames: list[Path]
    force: Path
    config: RunConfig
    summary: str
    truth: Callable[[Path], dict]


def make_experiment(kappa: float, scene: SceneConfig, out_dir: Path, sections: dict | None = None) -> Experiment:
    """The demo's experiment at softness ratio ``kappa``, its inputs written under ``out_dir``.

    ``scene.model`` picks the simulated compaction (:func:`pipeline.mechanical.make_mechanical_experiment`)
    or the kinematic scene (:func:`demo_scene`).
    """
    if scene.model == "mechanical":
        from pipeline.mechanical import make_mechanical_experiment

        return make_mechanical_experiment(kappa, scene, out_dir, sections, every=scene.stride)
    t = time.perf_counter()
    if scene.stride != 1:
        raise ValueError(f"scene.frame_every={scene.frame_every}: the kinematic scene frames every step")
    sc = demo_scene(px_per_mm=scene.px_per_mm, n_steps=scene.piston_steps, seed=scene.seed, box_mm=scene.box_mm,
                    n_particles=scene.n_particles, kappa=kappa)
    paths, force = write_demo_inputs(sc, out_dir)
    user = {sec: dict(v) for sec, v in (sections or {}).items()}
    cfg = demo_config(sc, **user)
    if cfg.segmentation.kinds is None:
        table = write_kinds_table(paths[0], cfg, sc.centers, sc.kinds, Path(out_dir) / "kinds.csv")
        cfg = demo_config(sc, **dict(user, segmentation=dict(user.get("segmentation", {}), kinds=str(table))))
    line = (f"{sc.n_particles} particles ({int(sc.rigid.sum())} rigid, kappa {kappa:g}), {sc.n_steps} steps, frames "
            f"{sc.shape[1]} x {sc.shape[0]} px, rendered in {time.perf_counter() - t:.1f} s")
    return Experiment(paths, force, cfg, line, lambda run: compare_with_truth(run, sc))


def run_demo(out_dir: Path, *, scene: SceneConfig | None = None, sections: dict | None = None,
             progress: bool | None = None) -> dict:
    """Render, run, compare each κ of ``scene``, then report on them all when there are several.

    ``sections``: settings passed on to every run's configuration (``{section: {key: value}}``). One κ writes
    into ``out_dir`` itself, several into ``out_dir/kappa_<κ>/`` and the κ report into ``out_dir/report/``.

    Returns
    -------
    dict
        ``"runs"``: κ -> ``{"run": path, "frames": rows measured against true}``; ``"report"``: the κ report
        (None for one κ).
    """
    scene = scene or SceneConfig()
    out_dir = Path(out_dir)
    runs = {}
    for kappa in scene.kappa:
        d = out_dir if len(scene.kappa) == 1 else out_dir / f"kappa_{kappa:g}"
        exp = make_experiment(kappa, scene, d, sections)
        print(f"demo: {exp.summary}")
        out = d / "run.h5"
        if out.exists():
            out.unlink()
        t = time.perf_counter()
        run_particles(exp.frames, out, config=exp.config, force=exp.force, progress=progress)
        print(f"demo: pipeline ran in {time.perf_counter() - t:.1f} s; output {out}")
        errors = exp.truth(out)
        _write_truth_report(d / "demo_truth.md", errors)
        runs[kappa] = {"run": out, **errors}
    report = None
    if len(runs) > 1:
        report = report_runs([r["run"] for r in runs.values()], out_dir / "report", formats=("png",))
        print(f"demo: kappa report {report}")
    return {"runs": runs, "report": report}


def compare_with_truth(out: Path, scene, steps=None) -> dict:
    """Per-frame measured-against-true figures of a run on ``scene``'s frames; frame ``k`` of the run is the
    scene's step ``steps[k]`` (default: step ``k``)."""
    with Store(out) as store:
        kinds = store.kinds()
        # the scene's particle behind every segmented one: the nearest reference centre
        cents = store.centroids()
        match = nearest(cents, scene.centers)
        x_left, y_top, width, height = scene.box_px
        rows = []
        for k in store.frames():
            step = int(steps[k]) if steps is not None else k
            pose = scene.pose(step)
            errs, vm_errs, conv = [], [], []
            true_bounds = []
            for i, sid in enumerate(match):
                X = store.points(i)
                got = store.fields(k, i, ("u", "v", "von_mises"))
                field = scene.field(sid, step)
                true = field.displacement(X)
                ok = np.isfinite(got["u"])
                conv.append(ok.mean() if len(ok) else 1.0)
                errs.append(np.hypot(got["u"] - true[:, 0], got["v"] - true[:, 1])[ok])
                if kinds[i] == "soft":
                    vm_true = float(von_mises(right_cauchy_green((pose.F[sid] - np.eye(2))[None]))[0])
                    vm = got["von_mises"]
                    vm_errs.append((vm - vm_true)[np.isfinite(vm)])
                true_bounds.append(field.forward(store.contour(i)))
            e = np.concatenate(errs) if errs else np.zeros(0)
            ev = np.concatenate(vm_errs) if vm_errs else np.zeros(0)
            box = metrics.Box(x_left, x_left + width * float(scene.squeeze[step]), y_top, y_top + height)
            areas_true = [metrics.polygon_area(b) for b in true_bounds]
            phi_true = metrics.packing_fraction(areas_true, box)
            diam = 2 * scene.radii[match]
            # the kinematic scene has no mechanics: its contacts are the run's contact rule applied to the
            # exact boundaries (the segmented contours carried by the true field)
            m = stored_metrics(store.config)
            z_true = metrics.coordination(metrics.find_contacts(
                true_bounds, box=box, diameters=diam, tolerance=m.contact_tolerance, gap=m.contact_gap)).z
            obs = store.observables(k)
            rows.append({
                "frame": k, "converged": float(np.mean(conv)),
                "disp_rms": float(np.sqrt(np.mean(e**2))) if e.size else float("nan"),
                "disp_max": float(e.max()) if e.size else float("nan"),
                "vm_rms": float(np.sqrt(np.mean(ev**2))) if ev.size else float("nan"),
                "phi": float(obs["phi"]), "phi_true": float(phi_true), "Z": float(obs["Z"]), "Z_true": float(z_true),
            })
    return {"frames": rows}


#: columns of demo_truth.md: key of a row, header, format (rows lacking a key leave the column out)
_TRUTH_COLUMNS = (
    ("frame", "frame", "{}"), ("converged", "converged", "{:.3f}"), ("disp_rms", "disp RMS px", "{:.4f}"),
    ("disp_max", "disp max px", "{:.4f}"), ("vm_rms", "vm RMS", "{:.2e}"), ("phi", "phi", "{:.4f}"),
    ("phi_true", "phi true", "{:.4f}"), ("Z", "Z", "{:.2f}"), ("Z_true", "Z true", "{:.2f}"),
    ("contacts_missed", "contacts missed", "{}"), ("contacts_extra", "contacts extra", "{}"),
    ("contact_length_rel_err", "contact length rel err", "{:.3f}"), ("asphericity_soft", "<a>", "{:.4f}"),
    ("asphericity_soft_true", "<a> true", "{:.4f}"), ("vm_mean_soft", "<vm>", "{:.4f}"),
    ("vm_mean_soft_true", "<vm> true", "{:.4f}"), ("vm_std_soft", "σvm", "{:.2e}"),
    ("vm_std_soft_true", "σvm true", "{:.2e}"), ("vm_std_soft_true_at_points", "σvm true at the points", "{:.2e}"),
)


def _write_truth_report(path: Path, errors: dict) -> None:
    rows = errors["frames"]
    cols = [c for c in _TRUTH_COLUMNS if rows and all(c[0] in r for r in rows)]
    lines = ["# demo: measured against true", "", "| " + " | ".join(c[1] for c in cols) + " |",
             "|" + "---|" * len(cols)]
    for r in rows:
        lines.append("| " + " | ".join(fmt.format(r[key]) for key, _, fmt in cols) + " |")
    fits = errors.get("fits") or []
    if fits:
        lines += ["", "## fits: measured against the same fit on the truth", "",
                  "| quantity | measured | ± | truth | ± | n sigma | agree |", "|---|---|---|---|---|---|---|"]
        for a in fits:
            agree = "-" if a.agree is None else ("yes" if a.agree else "NO")
            lines.append(f"| {a.quantity} | {a.measured:.4g} | {a.measured_stderr:.2g} | {a.truth:.4g} | "
                         f"{a.truth_stderr:.2g} | {a.n_sigma:.2f} | {agree} {a.reason} |")
    path.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
