"""End of a run: per-frame summary, stress from the force log, jamming point, laws, figures, report.

Every fit that the data cannot support (too few frames above jamming, no force log, ...) is recorded as
"not fitted" with the reason, never as numbers.
"""

from __future__ import annotations

import csv
import json
import logging
from pathlib import Path

import numpy as np

import metrics
from pipeline.store import SUMMARY_COLUMNS, Store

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
    fits = _fits(s, cfg, kappa)
    store.write_fits(fits)
    n_part = max(len(parts), 1)
    frames = [store.frame_attrs(k) for k in store.frames()]
    # summed over frames (and over workers for a cluster run)
    phases = {f"seconds_{phase}": float(sum(a[f"seconds_{phase}"] for a in frames)) for phase in ("io", "dic", "metrics")}
    n_pts = sum(int(a["n_points"]) for k, a in zip(store.frames(), frames, strict=True) if k > 0)  # 0: reference
    dic_s = phases["seconds_dic"]
    store.set_attrs(
        seconds_total=seconds_total,
        seconds_per_frame=float(np.mean(s["seconds"])) if n else float("nan"),
        seconds_per_particle_frame=float(np.mean(s["seconds"])) / n_part if n else float("nan"),
        **phases,
        poi_per_second=n_pts / dic_s if dic_s > 0 else float("nan"),
        kappa=kappa,
        complete=True,
    )
    base = store.path.with_suffix("")
    _write_csv(base.with_name(base.name + "_summary.csv"), s)
    figs = _figures(store, s, fits, kappa, base)
    _write_report(base.with_name(base.name + "_report.md"), store, s, fits, figs, kappa, seconds_total)
    return fits


def _fit_dict(f: metrics.FitResult) -> dict:
    return {"fitted": True, "model": f.model, "params": {k: float(v) for k, v in f.params.items()},
            "stderr": {k: float(v) for k, v in f.stderr.items()}, "n_points": int(f.n_points)}


def _fits(s: dict, cfg, kappa: float) -> dict:
    fits: dict[str, dict] = {}

    def attempt(name, fn):
        try:
            fits[name] = fn()
        except (ValueError, RuntimeError) as e:
            fits[name] = {"fitted": False, "reason": str(e)}
            log.info("fit %s not done: %s", name, e)

    P, phi, Z = s["P"], s["phi"], s["Z"]
    jp = None
    try:
        jp = metrics.jamming_point(phi, P, Z, threshold=cfg.metrics.jamming_pressure)
        fits["jamming"] = {"fitted": True, "index": int(jp.index), "phi_J": float(jp.phi_J), "Z_J": float(jp.Z_J),
                           "P_J": float(jp.P_J)}
    except ValueError as e:
        fits["jamming"] = {"fitted": False, "reason": str(e)}
    if jp is None:
        for name in ("coordination", "compaction", "asphericity_vs_P", "contact_length_vs_dphi", "crossover",
                     "vm_std_regime"):
            fits[name] = {"fitted": False, "reason": "no jamming point (needs a force log above the threshold)"}
        return fits
    after = np.arange(len(phi)) > jp.index
    dphi = phi - jp.phi_J
    attempt("coordination", lambda: _fit_dict(metrics.fit_power_law(dphi[after], (Z - jp.Z_J)[after])))
    lw = cfg.laws

    def compaction():
        k = fits["coordination"]["params"]["k"] if fits["coordination"].get("fitted") else 4.8
        params = {"E0": lw.E0, "nu": lw.nu, "kappa": kappa, "Gamma": lw.Gamma, "mu_M": lw.mu_M, "phi_max": 0.95,
                  "phi_0": jp.phi_J, "Z_0": jp.Z_J, "k": k, "alpha": lw.alpha}
        return _fit_dict(metrics.fit_compaction(phi[after], P[after], params=params, free=("phi_max",)))

    attempt("compaction", compaction)
    attempt("asphericity_vs_P", lambda: _fit_dict(metrics.fit_linear(P[after], s["asphericity_soft"][after])))
    attempt("contact_length_vs_dphi", lambda: _fit_dict(metrics.fit_linear(dphi[after], s["rel_contact_length"][after])))

    def crossover():
        c = metrics.fit_crossover(s["vm_mean_soft"][after], dphi[after], P[after])
        return {"fitted": True, "C_c": float(c.C_c), "C_c_stderr": float(c.C_c_stderr)}

    attempt("crossover", crossover)
    attempt("vm_std_regime", lambda: _fit_dict(metrics.fit_linear_regime_end(dphi[after], s["vm_std_soft"][after])))
    return fits


def _write_csv(path: Path, s: dict) -> None:
    cols = [c for c, _, _ in SUMMARY_COLUMNS if c in s]
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow([f"{c} [{u}]" for c, u, _ in SUMMARY_COLUMNS if c in s])
        for i in range(len(s["frame"])):
            w.writerow([f"{s[c][i]:.8g}" for c in cols])


def _figures(store: Store, s: dict, fits: dict, kappa: float, base: Path) -> list[Path]:
    from metrics import figures

    out: list[Path] = []
    fig_dir = base.with_name(base.name + "_figures")
    fig_dir.mkdir(exist_ok=True)
    curves = {kappa: {"eps": s["strain"], "f": s["force"]}}
    try:
        out += figures.plot_force_strain(curves, fig_dir / "fig1c_force_strain", formats=("png",))
    except (ValueError, KeyError) as e:
        log.info("figure 1c not drawn: %s", e)
    out += _field_map(store, fig_dir / "fig1b_field_map")
    jam = fits.get("jamming", {})
    if jam.get("fitted"):
        dphi = s["phi"] - jam["phi_J"]
        c = {kappa: {"dphi": dphi, "dz": s["Z"] - jam["Z_J"], "P": s["P"], "a": s["asphericity_soft"],
                     "l": s["rel_contact_length"], "c_mean": s["vm_mean_soft"], "c_std": s["vm_std_soft"]}}
        for name, fn, kw in (
            ("fig2a_coordination", figures.plot_coordination, {}),
            ("fig2b_compaction", figures.plot_compaction, {}),
            ("fig3a_asphericity", figures.plot_asphericity, {}),
            ("fig3b_contact_length", figures.plot_contact_length, {}),
            ("fig4a_strain_pressure", figures.plot_strain_pressure, {}),
            ("fig4b_strain_packing", figures.plot_strain_packing, {}),
            ("fig4c_strain_std", figures.plot_strain_std, {}),
        ):
            try:
                out += fn(c, fig_dir / name, formats=("png",), **kw)
            except (ValueError, KeyError, TypeError) as e:
                log.info("figure %s not drawn: %s", name, e)
    return out


def _field_map(store: Store, path: Path) -> list[Path]:
    from metrics import figures

    last = store.frames()[-1]
    kinds = store.kinds()
    parts = []
    for i in range(store.n_particles):
        f = store.fields(last, i, ("u", "v", "boundary", "von_mises"))
        x = store.points(i) + np.column_stack([f["u"], f["v"]])
        parts.append({"boundary": f["boundary"], "rigid": kinds[i] == "rigid", "points": x, "vm": f["von_mises"]})
    try:
        return figures.plot_field_map(parts, path, formats=("png",))
    except (ValueError, KeyError) as e:
        log.info("field map not drawn: %s", e)
        return []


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
    lines += ["", "## Figures", ""] + [f"- `{Path(p).name}`" for p in figs]
    path.write_text("\n".join(lines) + "\n")
