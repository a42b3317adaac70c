"""``dic-run --demo OUT_DIR``: a synthetic compaction experiment with known truth, through the whole pipeline.

The scene (:func:`synthetic.scene.make_scene`) is a bidisperse packing of soft and rigid disks compressed by a
piston, each particle with its own analytically rendered speckle and an exactly known affine motion. The
demo writes the frames as TIFFs and a force log, runs the same pipeline as ``--particles``, and compares
what it measured with the truth: displacement and von Mises errors, packing fraction and coordination,
per frame, in ``demo_truth.md`` (and the run's own report beside it).
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np
import tifffile

import metrics
from dic.strain import right_cauchy_green, von_mises
from pipeline.config import build
from pipeline.run import run_particles
from pipeline.store import Store
from synthetic.scene import SpeckleStyle, make_scene

log = logging.getLogger("pipeline")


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
               n_particles: int | None = None):
    """The demo's synthetic experiment (a :class:`synthetic.scene.Scene`)."""
    return make_scene(px_per_mm=px_per_mm, n_steps=n_steps, seed=seed, rigid_fraction=0.3, box_mm=box_mm,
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
    for sec, values in sections.items():
        base.setdefault(sec, {}).update(values)
    return build(base)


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


def run_demo(out_dir: Path, *, px_per_mm: float = 4.0, n_steps: int = 10, seed: int = 3, box_mm=(170.0, 120.0),
             n_particles: int | None = None, progress: bool | None = None) -> dict:
    """Render, run, compare; returns the per-frame errors."""
    out_dir = Path(out_dir)
    t = time.perf_counter()
    scene = demo_scene(px_per_mm=px_per_mm, n_steps=n_steps, seed=seed, box_mm=box_mm, n_particles=n_particles)
    paths, force = write_demo_inputs(scene, out_dir)
    print(f"demo: {scene.n_particles} particles ({int(scene.rigid.sum())} rigid), {n_steps} steps, frames "
          f"{scene.shape[1]} x {scene.shape[0]} px, rendered in {time.perf_counter() - t:.1f} s")
    cfg = demo_config(scene)
    out = out_dir / "run.h5"
    if out.exists():
        out.unlink()
    t = time.perf_counter()
    run_particles(paths, out, config=cfg, force=force, progress=progress)
    print(f"demo: pipeline ran in {time.perf_counter() - t:.1f} s; output {out}")
    errors = compare_with_truth(out, scene)
    _write_truth_report(out_dir / "demo_truth.md", errors)
    return errors


def compare_with_truth(out: Path, scene, steps=None) -> dict:
    """Per-frame measured-against-true figures of a run on ``scene``'s frames; frame ``k`` of the run is the
    scene's step ``steps[k]`` (default: step ``k``)."""
    with Store(out) as store:
        kinds = store.kinds()
        # the scene's particle behind every segmented one: the nearest reference centre
        cents = store.centroids()
        match = np.argmin(np.hypot(*(cents[:, None, :] - scene.centers[None]).transpose(2, 0, 1)), axis=1)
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
            z_true = metrics.coordination(metrics.find_contacts(true_bounds, box=box, diameters=diam)).z
            obs = store.observables(k)
            rows.append({
                "frame": k, "converged": float(np.mean(conv)),
                "disp_rms": float(np.sqrt(np.mean(e**2))) if e.size else float("nan"),
                "disp_max": float(e.max()) if e.size else float("nan"),
                "vm_rms": float(np.sqrt(np.mean(ev**2))) if ev.size else float("nan"),
                "phi": float(obs["phi"]), "phi_true": float(phi_true), "Z": float(obs["Z"]), "Z_true": float(z_true),
            })
    return {"frames": rows}


def _write_truth_report(path: Path, errors: dict) -> None:
    lines = ["# demo: measured against true", "",
             "| frame | converged | disp RMS px | disp max px | vm RMS | phi | phi true | Z | Z true |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in errors["frames"]:
        lines.append(f"| {r['frame']} | {r['converged']:.3f} | {r['disp_rms']:.4f} | {r['disp_max']:.4f} | "
                     f"{r['vm_rms']:.2e} | {r['phi']:.4f} | {r['phi_true']:.4f} | {r['Z']:.2f} | {r['Z_true']:.2f} |")
    path.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
