"""The particle pipeline on the mechanical compaction experiment, measured against its exact truth (issue 10).

For each softness ratio κ the experiment is simulated (or loaded from ``--cache``), rendered at each px/mm,
run through ``dic-run --particles`` (the demo's configuration, :mod:`pipeline.mechanical`) and compared with the
simulation frame by frame. Printed: the simulation's cost (per step, per grain), and per κ and px/mm the worst
frame past step 0 of every figure the issue bounds, with the bound:

    |Δφ| ≤ 2e-3, |ΔZ| ≤ 0.15, median relative error of contact lengths ≤ 10 %, |Δ⟨a⟩| ≤ 2e-3,
    |Δ⟨𝒞⟩| ≤ 2e-3 (soft grains), displacement RMS ≤ 0.05 px,

the contact length error also in the last (most loaded) frame, and the report's fits against the same fits on
the truth (agree within 2 combined standard errors, or both not fitted).

    python bench/bench_compaction_pipeline.py --quick          # 12 grains, 10 steps, κ = 0.5, 4 px/mm
    python bench/bench_compaction_pipeline.py                  # 40 grains, 60 steps, κ = 0, 0.5, 1, 4 and 10 px/mm
    python bench/bench_compaction_pipeline.py --letter-scale   # the --quick experiment at 94.5 px/mm (2400 dpi),
                                                               # steps 0, 5, 10 (3 frames of 11 000 x 8 300 px)
    python bench/bench_compaction_pipeline.py --kappa 1 --ppm 4 --set sequence.soft_reference=mixed
                                                               # any run setting changed, as dic-run --set

``--letter-scale`` is the letter's resolution on a smaller box than the letter's (110 x 80 mm, 12 grains of the
same 20 and 30 mm: 91 Mpx frames instead of 500) so that it runs in minutes on 2 cores; ``--at-steps`` frames
only some piston steps (evenly spaced from 0; the force log holds every step, with a frame time at the framed
ones), ``--every`` one stride per px/mm (``--every 1 3``: every step at 4 px/mm, every third at 10). The render
time of the frames is printed apart (``make s``: simulation, rendering, truth).

Contacts are compared twice: with the solver's (a pair is in contact when it carries more force than the
solver resolves) and with the geometric truth, the pairs whose exact boundaries come within 0.1 px (the
measured boundaries' error near contacts: `pipeline.mechanical.GEOMETRIC_CONTACT_PX`): ``ΔZ geo``, ``missed
geo``, ``extra geo``. The fits table gives each fit's value, measured and true, with their standard errors.
Every frame's comparison is written beside each run as ``frames.csv`` (kept with ``--out``).
"""

from __future__ import annotations

import argparse
import logging
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench._common import machine  # noqa: E402
from pipeline.config import read_sections  # noqa: E402
from pipeline.demo import SceneConfig  # noqa: E402
from pipeline.mechanical import OBSERVABLE_NAMES, cache_dir, make_mechanical_experiment, spec_of  # noqa: E402
from pipeline.run import run_particles  # noqa: E402

#: the full run: enough grains that one wrong contact (ΔZ = 2 / N) is well inside the bound on ΔZ (0.05 at 40
#: grains, 0.17 at 12), in a box they fill to 0.62 before compression (the demo's fill); 0.5 mm steps (the
#: letter's) well past jamming (`bench/bench_compaction.py`: P passes 1 kPa at step ~13 (κ = 1) and reaches
#: several kPa; φ - φ_J spans more than a decade)
FULL_GRAINS, FULL_STEPS, FULL_BOX_MM = 40, 60, (220.0, 150.0)
BOUNDS = {"dphi": 2e-3, "dZ": 0.15, "dZ_geo": 0.15, "dZ_loaded": 0.15, "len_err": 0.10, "da": 2e-3, "dvm": 2e-3,
          "disp_rms": 0.05}
#: the frames past the jamming threshold (the letter's 1 kPa): ``ΔZ loaded`` is the worst of them
LOADED_PA = 1000.0


def worst(rows: list[dict]) -> dict:
    past = [r for r in rows if r["frame"] > 0] or rows

    def mx(f):
        v = [f(r) for r in past]
        v = [x for x in v if np.isfinite(x)]
        return max(v) if v else float("nan")

    return {
        "dphi": mx(lambda r: abs(r["phi"] - r["phi_true"])),
        "dZ": mx(lambda r: abs(r["Z"] - r["Z_true"])),
        "dZ_geo": mx(lambda r: abs(r["Z"] - r["Z_geometric"])),
        "dZ_loaded": mx(lambda r: abs(r["Z"] - r["Z_true"]) if r["P_true"] > LOADED_PA else float("nan")),
        "len_err": mx(lambda r: r["contact_length_rel_err"]),
        "da": mx(lambda r: abs(r["asphericity_soft"] - r["asphericity_soft_true"])),
        "dvm": mx(lambda r: abs(r["vm_mean_soft"] - r["vm_mean_soft_true"])),
        # the same split in two: the measurement at its own points, and what the points do not reach
        "dvm_pts": mx(lambda r: abs(r["vm_mean_soft"] - r["vm_mean_soft_true_at_points"])),
        "dvm_band": mx(lambda r: abs(r["vm_mean_soft_true_at_points"] - r["vm_mean_soft_true"])),
        "disp_rms": mx(lambda r: r["disp_rms"]),
        "len_err_last": past[-1]["contact_length_rel_err"],
        "missed": int(sum(r["contacts_missed"] for r in past)),
        "extra": int(sum(r["contacts_extra"] for r in past)),
        "missed_geo": int(sum(r["contacts_missed_geometric"] for r in past)),
        "extra_geo": int(sum(r["contacts_extra_geometric"] for r in past)),
    }


def _write_rows(path: Path, rows: list[dict]) -> None:
    """The per-frame comparison as CSV (one row per frame, the keys of the first row as columns)."""
    import csv

    if not rows:
        return
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]), extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true")
    p.add_argument("--kappa", type=float, nargs="*")
    p.add_argument("--ppm", type=float, nargs="*", help="px per mm of the frames")
    p.add_argument("--grains", type=int)
    p.add_argument("--steps", type=int)
    p.add_argument("--box", type=float, nargs=2)
    p.add_argument("--cache", default=None, help="folder of cached simulations (default: pipeline.mechanical)")
    p.add_argument("--out", default=None, help="keep the runs here (default: a temporary folder)")
    p.add_argument("--at-steps", type=int, nargs="*", help="frame only these piston steps (0, d, 2d, ...)")
    p.add_argument("--every", type=int, nargs="*", help="frame every K-th step, one K per px/mm (default 1)")
    p.add_argument("--letter-scale", action="store_true",
                   help="the --quick experiment at 94.5 px/mm, frames at steps 0, 5, 10")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override one setting of the runs (as dic-run --set), e.g. sequence.soft_reference=mixed")
    a = p.parse_args()
    try:
        sections = read_sections(None, a.set)
    except ValueError as err:
        p.error(str(err))
    if a.letter_scale:
        a.quick = True
        a.ppm = a.ppm or [94.5]
        # loaded frames: steps 1 and 2 are before the piston presses (P 0 and 1.9 Pa, no contact to check);
        # 5 and 10 are at 1.6 and 3.9 kPa
        a.at_steps = a.at_steps or [0, 5, 10]
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(message)s")
    if a.cache:
        import os

        os.environ["GRANULAR_DIC_CACHE"] = a.cache
    kappas = a.kappa or ([0.5] if a.quick else [0.0, 0.5, 1.0])
    ppms = a.ppm or ([4.0] if a.quick else [4.0, 10.0])
    grains = a.grains or (12 if a.quick else FULL_GRAINS)
    steps = a.steps or (10 if a.quick else FULL_STEPS)
    box = tuple(a.box) if a.box else ((110.0, 80.0) if a.quick else FULL_BOX_MM)
    print(machine())
    root = Path(a.out) if a.out else Path(tempfile.mkdtemp(prefix="bench_compaction_"))
    sim_rows, rows, fit_rows = [], [], []
    every = a.every or [1] * len(ppms)
    if len(every) != len(ppms) or min(every) < 1:
        p.error(f"--every: one stride >= 1 per px/mm ({len(ppms)})")
    for kappa in kappas:
        from synthetic.compaction import simulate

        sim = simulate(spec_of(kappa, SceneConfig(kappa=(kappa,), n_particles=grains, n_steps=steps, box_mm=box,
                                                  seed=0)), cache_dir=cache_dir())
        for ppm, stride in zip(ppms, every, strict=True):
            scene = SceneConfig(kappa=(kappa,), n_particles=grains, n_steps=steps, box_mm=box, px_per_mm=ppm, seed=0)
            d = root / f"kappa_{kappa:g}_ppm_{ppm:g}"
            at = a.at_steps
            if stride > 1 and at is None:
                at = list(range(0, sim.n_steps + 1, stride))
            t = time.perf_counter()
            exp = make_mechanical_experiment(kappa, scene, d, sections, steps=at, progress=False)
            t_make = time.perf_counter() - t
            print(exp.summary, flush=True)
            out = d / "run.h5"
            if out.exists():
                out.unlink()
            t = time.perf_counter()
            run_particles(exp.frames, out, config=exp.config, force=exp.force, progress=False)
            t_run = time.perf_counter() - t
            res = exp.truth(out)
            _write_rows(d / "frames.csv", res["frames"])  # every frame, measured and true, beside the run
            w = worst(res["frames"])
            rows.append((kappa, ppm, len(exp.frames), t_make, t_run, w))
            fit_rows.append((kappa, ppm, list(res["fits"])))
        n_conv = sum(s.converged for s in sim.solver)
        sim_rows.append((kappa, sim.n_particles, sim.n_frames, n_conv, sim.seconds,
                         float(np.mean([s.iterations for s in sim.solver]))))

    print("\nsimulation (synthetic.compaction; a cached one reports the time it took when computed)")
    print("| κ | grains | frames | converged steps | s | s per step | s per step and grain | Newton its/step |")
    print("|---|---|---|---|---|---|---|---|")
    for kappa, n, f, c, s, it in sim_rows:
        print(f"| {kappa:g} | {n} | {f} | {c} | {s:.1f} | {s / f:.2f} | {s / f / n:.3f} | {it:.1f} |")

    print(f"\npipeline against truth ({grains} grains, {steps} steps, box {box[0]:g} x {box[1]:g} mm): the worst frame "
          "past step 0 (bound in the header)")
    print("| κ | px/mm | frames | make s | run s | |Δφ| ≤2e-3 | |ΔZ| ≤0.15 | (P > 1 kPa) | |ΔZ geo| | contact len err "
          "≤0.10 | (last frame) | missed | extra | missed geo | extra geo | |Δ<a>| ≤2e-3 | |Δ<vm>| ≤2e-3 | "
          "(at the points) | (points vs grains) | disp RMS px ≤0.05 |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for kappa, ppm, f, tm, tr, w in rows:
        def cell(key, fmt, w=w):
            v = w[key]
            flag = "" if not np.isfinite(v) or v <= BOUNDS[key] else " ✗"
            return fmt.format(v) + flag

        print(f"| {kappa:g} | {ppm:g} | {f} | {tm:.0f} | {tr:.0f} | {cell('dphi', '{:.2e}')} | {cell('dZ', '{:.2f}')} | "
              f"{cell('dZ_loaded', '{:.2f}')} | {cell('dZ_geo', '{:.2f}')} | {cell('len_err', '{:.2f}')} | "
              f"{w['len_err_last']:.2f} | {w['missed']} | {w['extra']} | {w['missed_geo']} | {w['extra_geo']} | "
              f"{cell('da', '{:.2e}')} | {cell('dvm', '{:.2e}')} | {w['dvm_pts']:.2e} | {w['dvm_band']:.2e} | "
              f"{cell('disp_rms', '{:.3f}')} |")

    print("\nthe report's fits against the same fits on the truth (2 combined standard errors)")
    print("| κ | px/mm | agree | disagree | not compared (why, first) |")
    print("|---|---|---|---|---|")
    for kappa, ppm, agree in fit_rows:
        yes = [a.quantity for a in agree if a.agree]
        no = [f"{a.quantity} ({a.n_sigma:.1f}σ)" for a in agree if a.agree is False]
        none = [a for a in agree if a.agree is None]
        why = f"{len(none)}: {none[0].quantity}: {none[0].reason[:80]}" if none else "0"
        print(f"| {kappa:g} | {ppm:g} | {', '.join(yes) or '-'} | {', '.join(no) or '-'} | {why} |")
    print("\nthe fits' values: measured ± stderr | truth ± stderr (nσ)")
    print("| κ | px/mm | quantity | measured | truth | nσ |")
    print("|---|---|---|---|---|---|")
    for kappa, ppm, agree in fit_rows:
        for a in agree:
            ns = f"{a.n_sigma:.1f}" if np.isfinite(a.n_sigma) else (a.reason[:60] or "-")
            print(f"| {kappa:g} | {ppm:g} | {a.quantity} | {a.measured:.4g} ± {a.measured_stderr:.2g} | "
                  f"{a.truth:.4g} ± {a.truth_stderr:.2g} | {ns} |")
    print(f"\nobservables compared: {', '.join(OBSERVABLE_NAMES)}; runs in {root}")


if __name__ == "__main__":
    main()
