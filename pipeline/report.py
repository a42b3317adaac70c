"""End of a run: per-frame summary, stress from the force log, jamming point, laws, figures, report.

Every fit that the data cannot support (too few frames above jamming, no force log, ...) is recorded as
"not fitted" with the reason, never as numbers.
"""

from __future__ import annotations

import csv
import json
import logging
from dataclasses import asdict
from pathlib import Path

import numpy as np

import metrics
from pipeline.store import SUMMARY_COLUMNS, Store, checkpoint

log = logging.getLogger("pipeline")

def _summary(store: Store) -> dict[str, np.ndarray]:
    """The per-frame observables of every frame, as columns (plus ``seconds`` and ``box``)."""
    keys = store.frames()
    obs = [store.observables(k) for k in keys]
    res = {c: np.array([float(o[c]) for o in obs]) for c, _, _ in SUMMARY_COLUMNS if obs and c in obs[0]}
    res["seconds"] = np.array([float(store.frame_attrs(k)["seconds"]) for k in keys])
    res["box"] = np.array([np.asarray(o["box"]) for o in obs])
    return res


def finish(store: Store, parts, cfg, forces, seconds_total: float) -> dict:
    """Write /summary, /fits, the CSV, the figures and the Markdown report next to the HDF5 file."""
    s = _summary(store)
    n = len(s["frame"])
    m = cfg.metrics
    axis = 0 if m.piston_wall.startswith("x") else 1
    length = s["box"][:, 2 * axis + 1] - s["box"][:, 2 * axis]
    s["strain"] = metrics.global_strain(length)
    if forces is not None:
        s["force"] = np.asarray(forces.mean, dtype=np.float64)[:n]
        side = s["box"][0, 3] - s["box"][0, 2] if axis == 0 else s["box"][0, 1] - s["box"][0, 0]
        piston_mm = m.piston_length_mm if m.piston_length_mm is not None else side * m.pixel_size_mm
        s["P"] = metrics.stress(s["force"], piston_mm, grain_height_mm=m.grain_height_mm)
    else:
        s["force"] = np.full(n, np.nan)
        s["P"] = np.full(n, np.nan)
    store.write_summary(s)
    kinds = [p.kind for p in parts]
    kappa = kinds.count("soft") / max(len(kinds), 1)
    comparison = metrics.kappa.fit_runs({kappa: s}, jamming_pressure=m.jamming_pressure, laws=asdict(cfg.laws))
    fits = _fits(comparison.runs[kappa])
    store.write_fits(fits)
    n_part = max(len(parts), 1)
    frames = [store.frame_attrs(k) for k in store.frames()]
    # summed over frames (and over workers for a cluster run)
    phases = {f"seconds_{phase}": float(sum(a.get(f"seconds_{phase}", 0.0) for a in frames))
              for phase in ("io", "dic", "edge", "metrics")}
    n_pts = sum(int(a["n_points"]) for k, a in zip(store.frames(), frames, strict=True) if k > 0)  # 0: reference
    dic_s = phases["seconds_dic"]
    store.set_attrs(
        seconds_total=seconds_total,
        seconds_per_frame=float(np.mean(s["seconds"])) if n else float("nan"),
        seconds_per_particle_frame=float(np.mean(s["seconds"])) / n_part if n else float("nan"),
        **phases,
        poi_per_second=n_pts / dic_s if dic_s > 0 else float("nan"),
        kappa=kappa,
    )
    checkpoint("summary")
    base = store.path.with_suffix("")
    _write_csv(base.with_name(base.name + "_summary.csv"), s)
    figs = _figures(store, comparison, base)
    _write_report(base.with_name(base.name + "_report.md"), store, s, fits, figs, kappa, seconds_total)
    checkpoint("complete")
    store.set_attrs(complete=True)  # last: a run killed in its figures or report is not complete
    return fits


def _fit_dict(f: metrics.FitResult) -> dict:
    return {"fitted": True, "model": f.model, "params": {k: float(v) for k, v in f.params.items()},
            "stderr": {k: float(v) for k, v in f.stderr.items()}, "n_points": int(f.n_points)}


#: /fits/NAME of a run file -> the fit of metrics.kappa.RunFits it stores
FIT_NAMES = {"coordination": "coordination", "compaction": "compaction", "asphericity_vs_P": "asphericity",
             "contact_length_vs_dphi": "contact_length", "crossover": "crossover", "vm_std_regime": "vm_std"}


def _fits(rf: metrics.kappa.RunFits) -> dict:
    """The run's fits as the /fits attributes: numbers when fitted, else the reason."""
    jp = rf.jamming
    fits: dict[str, dict] = {"jamming": {"fitted": True, "index": int(jp.index), "phi_J": float(jp.phi_J),
                                         "Z_J": float(jp.Z_J), "P_J": float(jp.P_J)} if jp is not None
                             else {"fitted": False, "reason": rf.reasons["jamming"]}}
    for name, attr in FIT_NAMES.items():
        fit = getattr(rf, attr)
        if fit is None:
            fits[name] = {"fitted": False, "reason": rf.reasons[attr]}
        elif isinstance(fit, metrics.Crossover):
            fits[name] = {"fitted": True, "C_c": float(fit.C_c), "C_c_stderr": float(fit.C_c_stderr)}
        else:
            fits[name] = _fit_dict(fit)
    return fits


def _write_csv(path: Path, s: dict) -> None:
    cols = [c for c, _, _ in SUMMARY_COLUMNS if c in s]
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow([f"{c} [{u}]" for c, u, _ in SUMMARY_COLUMNS if c in s])
        for i in range(len(s["frame"])):
            w.writerow([f"{s[c][i]:.8g}" for c in cols])


def _figures(store: Store, comparison, base: Path) -> tuple[list, dict[str, str]]:
    """The letter's figures of this run (one curve) and Fig. 1b of its last frame, as PNG; and the figures
    not drawn, with the reason."""
    from metrics import figures
    from pipeline.fieldmap import draw_field_map

    fig_dir = base.with_name(base.name + "_figures")
    drawn = figures.draw_letter_figures(comparison, fig_dir, formats=("png",), insets=False)
    checkpoint("figures")
    skipped = dict(drawn.skipped)
    out = list(drawn.drawn.values())
    try:
        out.insert(0, draw_field_map(store.path, -1, fig_dir / "fig1b_field_map", formats=("png",)))
    except ValueError as e:
        skipped["fig1b_field_map"] = str(e)
    for name, reason in skipped.items():
        log.info("figure %s not drawn: %s", name, reason)
    return out, skipped


def _write_report(path: Path, store: Store, s: dict, fits: dict, figs, kappa, seconds_total) -> None:
    n_frames = len(s["frame"])
    n_part = store.n_particles
    lines = [
        f"# dic-run report: {store.path.name}",
        "",
        f"{n_frames} frames, {n_part} particles (softness ratio kappa = {kappa:.2f}); total run time "
        f"{seconds_total:.1f} s, {np.sum(s['seconds']) / max(n_frames, 1):.2f} s per frame, "
        f"{np.sum(s['seconds']) / max(n_frames * n_part, 1) * 1e3:.0f} ms per particle and frame.",
        "",
        "## Per frame",
        "",
        "| frame | phi | Z | Z w/o rattlers | <vm> soft | std vm soft | <a> soft | <l> | P (Pa) | s |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for i in range(n_frames):
        lines.append(
            f"| {int(s['frame'][i])} | {s['phi'][i]:.4f} | {s['Z'][i]:.2f} | {s['Z_no_rattlers'][i]:.2f} | "
            f"{s['vm_mean_soft'][i]:.5f} | {s['vm_std_soft'][i]:.5f} | {s['asphericity_soft'][i]:.5f} | "
            f"{s['rel_contact_length'][i]:.4f} | {s['P'][i]:.4g} | {s['seconds'][i]:.2f} |"
        )
    lines += ["", "## Fits", ""]
    for name, f in fits.items():
        if f.get("fitted"):
            body = {k: v for k, v in f.items() if k != "fitted"}
            lines.append(f"- **{name}**: {json.dumps(body)}")
        else:
            lines.append(f"- **{name}**: not fitted ({f.get('reason')})")
    lines += ["", "## Figures", ""]
    drawn, skipped = figs
    for d in drawn:
        lines.append(f"- `{Path(d[0]).name}`")
        lines += [f"  - not drawn: {n}" for n in d.notes]
    lines += [f"- {name}: not drawn ({reason})" for name, reason in skipped.items()]
    path.write_text("\n".join(lines) + "\n")
