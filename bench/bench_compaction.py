"""Cost and truth of the mechanical compaction experiment (synthetic.compaction) for kappa = 0, 0.5 and 1.

Prints, per experiment, the solver's cost (per step and per grain, Newton iterations, factorisations,
largest penetration, residual against its tolerance) and the truth's observables per step; then the
letter's phenomena on the truth (jamming point at 1 kPa, Z - Z_J = k (phi - phi_J)^alpha, <a> against P,
<l> against phi - phi_J, <vm>) and the rendering rate of one 4 px/mm frame; and the machine.

    PYTHONPATH=. python bench/bench_compaction.py            # 40 grains, 60 steps, kappa = 0, 0.5, 1
    PYTHONPATH=. python bench/bench_compaction.py --quick    # 12 grains, 10 steps
    PYTHONPATH=. python bench/bench_compaction.py --grains 100 --steps 60 --box 270 202 --kappa 1
"""

from __future__ import annotations

import argparse
import logging
import time

import numpy as np

import metrics
from bench._common import machine, table
from pipeline.mechanical import DEMO_JAMMING_PA
from synthetic.compaction import ExperimentSpec, simulate


def _yes(ok: bool) -> str:
    return "yes" if ok else "NO"


#: jamming thresholds (Pa) of the sensitivity line: the power law's alpha with phi_J at each
THRESHOLDS_PA = (50.0, 100.0, 200.0, 500.0, 1000.0)


def _power_law(s: dict, jam) -> dict:
    """Z - Z_J = k (phi - phi_J)^alpha over the frames after the jamming point ``jam`` (as
    metrics.kappa.fit_run takes them); ValueError where it cannot be fitted."""
    past = slice(jam.index + 1, None)
    return metrics.fit_power_law(s["phi"][past] - jam.phi_J, s["Z"][past] - jam.Z_J)


def _alpha(s: dict, threshold: float) -> str:
    try:
        f = _power_law(s, metrics.jamming_point(s["phi"], s["P"], s["Z"], threshold=threshold))
    except ValueError:
        return f"{threshold:g} Pa: -"
    return f"{threshold:g} Pa: {f['alpha']:.2f} +- {f.stderr['alpha']:.2f}"


def _fits(s: dict, threshold: float) -> dict:
    """The letter's phenomena on a run's truth (issue 10), each with its verdict, the jamming point at
    ``threshold`` Pa."""
    out = {}
    try:
        jam = metrics.jamming_point(s["phi"], s["P"], s["Z"], threshold=threshold)
    except ValueError as err:
        return {"jamming": f"not fitted: {err}"}
    out["jamming"] = f"phi_J = {jam.phi_J:.4f}, Z_J = {jam.Z_J:.2f} (step {jam.index}, P > {threshold:g} Pa)"
    past = slice(jam.index + 1, None)  # the frames after the jamming point (metrics.kappa.fit_run)
    dphi = s["phi"][past] - jam.phi_J
    out["phi rises monotonically"] = _yes(bool(np.all(np.diff(s["phi"]) > 0)))
    dP = np.diff(s["P"][jam.index :])
    out["P rises from ~0 at phi_J"] = (f"P before phi_J <= {np.max(s['P'][: jam.index], initial=0.0):.4g} Pa, "
                                       f"then rising in {int(np.sum(dP > 0))} of {len(dP)} steps (the others: "
                                       "rearrangements)")
    try:
        f = _power_law(s, jam)
        out["coordination"] = (f"alpha = {f['alpha']:.2f} +- {f.stderr['alpha']:.2f}, k = {f['k']:.2f}; alpha in "
                               f"[0.4, 1.2]: {_yes(0.4 <= f['alpha'] <= 1.2)}")
    except ValueError as err:
        out["coordination"] = f"not fitted: {err}"
    out["alpha against the jamming threshold"] = "; ".join(_alpha(s, t) for t in THRESHOLDS_PA)
    for name, x, y in (("<a> against P", s["P"][past], s["asphericity_soft"][past]),
                       ("<l> against phi - phi_J", dphi, s["rel_contact_length"][past])):
        try:
            f = metrics.fit_linear(x, y)
            out[name] = f"slope {f['slope']:.3g} +- {f.stderr['slope']:.2g}; grows: {_yes(f['slope'] > 0)}"
        except ValueError as err:
            out[name] = f"not fitted: {err}"
    out["<vm> at the last step"] = f"{s['vm_mean_soft'][-1]:.5f}; below 1: {_yes(s['vm_mean_soft'][-1] < 1)}"
    return out


def run(kappa: float, args) -> None:
    spec = ExperimentSpec(kappa=kappa, n_particles=args.grains, box_mm=tuple(args.box), n_steps=args.steps,
                          seed=args.seed, max_iterations=args.max_iterations, max_substep_depth=args.max_substep_depth)
    t = time.perf_counter()
    exp = simulate(spec, cache_dir=args.cache)
    wall = time.perf_counter() - t
    s = exp.summary()
    rows = []
    for k in range(exp.n_frames):
        st = exp.solver[k]
        rows.append({"step": k, "piston_mm": exp.box_mm(k)[1], "force_N": s["force"][k], "P_Pa": s["P"][k],
                     "phi": s["phi"][k], "Z": s["Z"][k], "Z_nr": s["Z_no_rattlers"][k],
                     "n_c": int(s["n_contacts"][k]), "l": s["rel_contact_length"][k], "vm": s["vm_mean_soft"][k],
                     "vm_std": s["vm_std_soft"][k], "a": s["asphericity_soft"][k], "its": st.iterations,
                     "fact": st.factorizations, "sub": st.substeps, "res_N": st.residual_N, "tol_N": st.tolerance_N,
                     "pen_um": 1e3 * st.max_penetration_mm, "s": st.seconds, "ok": "yes" if st.converged else "NO"})
    cols = [("step", "d"), ("piston_mm", ".2f"), ("force_N", ".4g"), ("P_Pa", ".4g"), ("phi", ".4f"), ("Z", ".2f"),
            ("Z_nr", ".2f"), ("n_c", "d"), ("l", ".4f"), ("vm", ".5f"), ("vm_std", ".2e"), ("a", ".5f"),
            ("its", "d"), ("fact", "d"), ("sub", "d"), ("res_N", ".2g"), ("tol_N", ".2g"), ("pen_um", ".3f"), ("s", ".2f"),
            ("ok", "s")]
    secs = np.array([st.seconds for st in exp.solver])
    print(f"\n## kappa = {kappa}: {exp.n_particles} grains ({exp.kinds.count('soft')} soft), "
          f"{exp.system.n_dof} dof, {exp.n_frames} frames")
    print(f"simulation {exp.seconds:.1f} s (packing {exp.packing_seconds:.1f} s; this call {wall:.1f} s, cached: "
          f"{wall < 0.5 * exp.seconds}); per step {secs.mean():.2f} s, per grain and step "
          f"{secs.mean() / exp.n_particles:.3f} s; Newton iterations per step {np.mean([r['its'] for r in rows]):.1f}; "
          f"unconverged steps {sum(r['ok'] == 'NO' for r in rows)}; largest penetration "
          f"{max(r['pen_um'] for r in rows):.3f} um")
    print(table(rows, cols))
    for name, text in _fits(s, args.jamming_pressure).items():
        print(f"- {name}: {text}")
    layout = exp.layout(px_per_mm=4.0)
    exp.render(exp.n_steps, layout)  # compile
    t = time.perf_counter()
    exp.render(exp.n_steps, layout)
    dt = time.perf_counter() - t
    print(f"- render: one {layout.shape[1]} x {layout.shape[0]} frame at 4 px/mm (quadrature 2) in {dt:.2f} s, "
          f"{layout.shape[0] * layout.shape[1] / dt / 1e6:.2f} Mpx/s")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="12 grains, 10 steps")
    p.add_argument("--grains", type=int, default=40)
    p.add_argument("--steps", type=int, default=60)
    p.add_argument("--box", type=float, nargs=2, default=(220.0, 150.0))
    p.add_argument("--kappa", type=float, nargs="*", default=[0.0, 0.5, 1.0])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-iterations", type=int, default=ExperimentSpec().max_iterations)
    p.add_argument("--max-substep-depth", type=int, default=ExperimentSpec().max_substep_depth)
    p.add_argument("--jamming-pressure", type=float, default=DEMO_JAMMING_PA,
                   help="threshold of the jamming point, Pa (default: the demo's, pipeline.mechanical)")
    p.add_argument("--cache", default=None, help="cache folder of simulated experiments (default: the demo's, "
                   "pipeline.mechanical.cache_dir(), shared with bench_compaction_pipeline.py)")
    args = p.parse_args()
    if args.cache is None:
        from pipeline.mechanical import cache_dir

        args.cache = cache_dir()
    if args.quick:
        args.grains, args.steps, args.box = 12, 10, (110.0, 80.0)
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    print(f"# bench_compaction: {machine()}")
    print("(timings are noisy: the machine is shared)")
    for kappa in args.kappa:
        run(kappa, args)


if __name__ == "__main__":
    main()
