"""``dic-run --report RUN1.h5 RUN2.h5 ... --out DIR``: several runs, one per κ, in the letter's figures.

The story of :func:`report_runs`:

1. read every run (:func:`pipeline.store.read_run`) and its κ (the run's ``kappa`` attribute, or ``[report]
   kappa`` when the segmentation's kinds were overridden);
2. check them (:func:`check_runs`): a run that is incomplete, written by another software version, that
   repeats another run's κ, or whose pixel size, grain height or piston wall differs from the first run's
   is named in one line; then nothing is written (ValueError, exit status 2), unless ``allow_mixed``, where
   the report goes on with the other runs and names the ones left out;
3. fit every run and the joint laws (:func:`metrics.kappa.fit_runs`, with each run's own jamming threshold
   and eq. (1) constants) and draw the letter's figures (:func:`metrics.figures.draw_letter_figures`), plus
   Fig. 1b of frame ``frame`` of every run when asked (:func:`pipeline.fieldmap.draw_field_map`);
4. write ``fits.csv`` (one row per quantity, with the reason of every fit not made) and ``report.md``.
"""

from __future__ import annotations

import csv
import logging
from collections.abc import Sequence
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path

import numpy as np

import dic
from metrics import kappa as mk
from metrics.config import JAMMING_PRESSURE_PA
from pipeline.store import RunData, read_run

log = logging.getLogger("pipeline")

#: settings that must agree between the runs of one report: (section, key)
MATTERS = (("metrics", "pixel_size_mm"), ("metrics", "grain_height_mm"), ("metrics", "piston_wall"))


@dataclass(frozen=True, kw_only=True)
class ReportConfig:
    """The ``[report]`` section of ``dic-run --report`` (``--set report.KEY=VALUE`` or ``--config``)."""

    kappa: tuple[float, ...] | None = field(
        default=None,
        metadata={
            "doc": "softness ratio of each run, in the order given (a number or a list; none: each run's attribute)"
        },
    )


def describe_section(name: str, cls) -> list[str]:
    """Help lines of a configuration section made of a dataclass with ``doc`` metadata."""
    lines = [f"  [{name}]"]
    for f in fields(cls):
        default = f.default if f.default is not MISSING else f.default_factory()
        lines.append(f"    {f.name} = {default!r}  {f.metadata.get('doc', '')}")
    return lines


def describe_report() -> str:
    """The ``[report]`` section for ``dic-run --help``."""
    return "\n".join(["report settings (dic-run --report):", *describe_section("report", ReportConfig)])


def numbers(value, what: str) -> tuple[float, ...]:
    """A number, a list of numbers or ``"0,0.5,1"`` as a tuple of floats; ValueError naming ``what``."""
    items = (
        value.split(",") if isinstance(value, str) else value if isinstance(value, list | tuple) else [value]
    )
    try:
        out = tuple(float(v) for v in items)
    except (TypeError, ValueError):
        raise ValueError(f"{what}={value!r}: expected a number or a list of numbers") from None
    if not out:
        raise ValueError(f"{what} is empty")
    return out


def report_config(values: dict) -> ReportConfig:
    """A ReportConfig from ``{key: value}``; unknown keys raise ValueError naming them."""
    known = {f.name for f in fields(ReportConfig)}
    for key in values:
        if key not in known:
            raise ValueError(f"unknown config key report.{key} (known: {', '.join(sorted(known))})")
    kappa = values.get("kappa")
    return ReportConfig(kappa=None if kappa is None else numbers(kappa, "report.kappa"))


def _setting(run: RunData, section: str, key: str):
    return run.config.get(section, {}).get(key)


def check_runs(runs: Sequence[RunData], kappas: Sequence[float]) -> dict[int, str]:
    """The runs that cannot enter one report, each with one line saying why (index -> line)."""
    problems: dict[int, str] = {}
    for i, r in enumerate(runs):
        if r.software != "granular-dic" or r.version != dic.__version__:
            problems[i] = (
                f"{r.path}: written by {r.software or 'unknown software'} {r.version or '(no version)'}, "
                f"this is granular-dic {dic.__version__}"
            )
        elif not r.complete or not r.summary:
            n = len(r.frames)
            problems[i] = (
                f"{r.path}: incomplete ({len(r.complete_frames)} of {n} frames complete); finish it with "
                "dic-run --particles ... --resume"
            )
        elif not np.isfinite(kappas[i]) or not 0 <= kappas[i] <= 1:
            problems[i] = (
                f"{r.path}: kappa {kappas[i]} is not a fraction in [0, 1] (give it with --set report.kappa=...)"
            )
    ref = next((i for i in range(len(runs)) if i not in problems), None)
    seen: dict[float, int] = {}
    for i, r in enumerate(runs):
        if i in problems or ref is None:
            continue
        diff = [
            f"{s}.{k} = {_setting(r, s, k)!r} (in {runs[ref].path.name}: {_setting(runs[ref], s, k)!r})"
            for s, k in MATTERS
            if _setting(r, s, k) != _setting(runs[ref], s, k)
        ]
        if diff:
            problems[i] = f"{r.path}: settings differ from the first run's: {'; '.join(diff)}"
        elif kappas[i] in seen:
            problems[i] = (
                f"{r.path}: kappa {kappas[i]:.3g} again (also {runs[seen[kappas[i]]].path.name}); "
                "give each run its own with --set report.kappa=..."
            )
        else:
            seen[kappas[i]] = i
    return problems


def _pm(value: float, err: float, fmt: str = ".4g") -> str:
    if not np.isfinite(value):
        return "—"
    return f"{value:{fmt}} ± {err:.2g}" if np.isfinite(err) else f"{value:{fmt}}"


def write_csv(path: Path, comparison: mk.Comparison, runs: dict[float, RunData]) -> None:
    """Every fitted quantity (and the reason of every fit not made) as ``fits.csv``."""
    rows = comparison.rows()
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["scope", "kappa", "run", "quantity", "value", "stderr", "unit", "n_points", "reason"])
        for r in rows:
            run = runs[r["kappa"]].path.name if r["scope"] == "run" else ""
            w.writerow(
                [
                    r["scope"],
                    f"{r['kappa']:.6g}" if r["scope"] == "run" else "",
                    run,
                    r["quantity"],
                    f"{r['value']:.8g}",
                    f"{r['stderr']:.3g}",
                    r["unit"],
                    r["n_points"],
                    r["reason"],
                ]
            )


_COLUMNS = [
    ("phi_J", ".4f"),
    ("Z_J", ".3f"),
    ("k", ".3g"),
    ("alpha", ".3f"),
    ("phi_max", ".4f"),
    ("asphericity_slope", ".3g"),
    ("contact_length_slope", ".3g"),
    ("C_c", ".5f"),
    ("vm_std_slope", ".3g"),
    ("vm_std_cutoff", ".4f"),
]


def markdown(
    comparison: mk.Comparison, runs: dict[float, RunData], left_out: Sequence[str], figs, field_maps
) -> str:
    """The Markdown report (see :func:`report_runs`)."""
    c = comparison
    ks = ", ".join(f"{k:.3g}" for k in c.runs)
    lines = [
        f"# dic-run report: {len(c.runs)} run{'s' if len(c.runs) > 1 else ''}, κ = {ks}",
        "",
        "## Runs",
        "",
        "| κ | run | frames | particles (soft) | software | created |",
        "|---|---|---|---|---|---|",
    ]
    for k, r in runs.items():
        n_soft = sum(x == "soft" for x in r.kinds)
        lines.append(
            f"| {k:.3g} | `{r.path}` | {len(r.frames)} | {len(r.kinds)} ({n_soft}) | {r.software} {r.version} "
            f"| {r.created} |"
        )
    if left_out:
        lines += ["", "Left out (`--allow-mixed`):", ""] + [f"- {line}" for line in left_out]
    lines += ["", "## Joint fits (all runs)", ""]
    p = c.power_law
    lines.append(
        f"- Z - Z_J = k (φ - φ_J)^α: k = {_pm(p['k'], p.stderr['k'])}, α = {_pm(p['alpha'], p.stderr['alpha'])}"
        f" ({p.n_points} frames)"
        if p
        else f"- Z - Z_J = k (φ - φ_J)^α: not fitted ({c.reasons.get('power_law')})"
    )
    x = c.crossover
    lines.append(
        f"- cross-over C_c = {_pm(x.C_c, x.C_c_stderr, '.5f')} ({x.two_regime.n_points} frames)"
        if x
        else f"- cross-over C_c: not fitted ({c.reasons.get('crossover')})"
    )
    v = c.vm_std_linear
    lines.append(
        f"- σ_C = intercept + slope (φ - φ_J) in the linear regimes: slope = {_pm(v['slope'], v.stderr['slope'])}"
        f", intercept = {_pm(v['intercept'], v.stderr['intercept'])} ({v.n_points} frames)"
        if v
        else f"- σ_C linear regime: not fitted ({c.reasons.get('vm_std_linear')})"
    )
    lines += ["", "## Saturation against κ", ""]
    for q, ser in c.series.items():
        s = ser.saturation
        lines.append(
            f"- {mk.QUANTITIES[q][1]}: saturation point κ_s = {_pm(s['x_s'], s.stderr['x_s'], '.3f')}, plateau "
            f"{_pm(s['plateau'], s.stderr['plateau'])}, slope below {_pm(s['slope'], s.stderr['slope'])}"
            if s
            else f"- {mk.QUANTITIES[q][1]}: no saturation fit ({ser.reason})"
        )
    lines += [
        "",
        "## Per κ",
        "",
        "| κ | " + " | ".join(f"{q} ({mk.QUANTITIES[q][0]})" for q, _ in _COLUMNS) + " |",
        "|---" * (len(_COLUMNS) + 1) + "|",
    ]
    why = []
    for k, rf in c.runs.items():
        qs = rf.quantities()
        lines.append(f"| {k:.3g} | " + " | ".join(_pm(*qs[q], fmt) for q, fmt in _COLUMNS) + " |")
        why += [f"- κ = {k:.3g}, {name}: {reason}" for name, reason in rf.reasons.items()]
    lines += ["", "Fits not made:", ""] + (why or ["- none"])
    lines += ["", "## Figures", ""]
    for name, d in figs.drawn.items():
        lines.append(f"- `{Path(d[0]).name}`: {figs.captions.get(name, '')}")
        lines += [f"  - not drawn: {n}" for n in d.notes]
    for name, reason in figs.skipped.items():
        lines.append(f"- {name}: not drawn ({reason})")
    for (k, name), d in field_maps.items():
        if isinstance(d, str):
            lines.append(f"- Fig. 1b of κ = {k:.3g}: not drawn ({d})")
            continue
        lines.append(
            f"- `{Path(d[0]).name}`: Fig. 1b of κ = {k:.3g} ({name}): raw frame left, von Mises field right"
        )
        lines += [f"  - {n}" for n in d.notes]
    return "\n".join(lines) + "\n"


def report_runs(
    paths: Sequence[str | Path],
    out_dir: str | Path,
    *,
    config: ReportConfig | None = None,
    allow_mixed: bool = False,
    frame: int | None = None,
    formats: Sequence[str] = ("png", "pdf"),
) -> Path:
    """Compare runs of several κ: figures, ``fits.csv`` and ``report.md`` in ``out_dir``.

    Parameters
    ----------
    paths : sequence of path
        Run files (``dic-run --particles`` outputs).
    out_dir : path
        Created if needed; nothing is written when the runs are refused.
    config : ReportConfig, optional
        ``kappa`` overrides the runs' own κ.
    allow_mixed : bool
        Go on without the runs :func:`check_runs` refuses.
    frame : int, optional
        Also draw Fig. 1b of this frame of every run (negative: from the end).
    formats : sequence of str

    Returns
    -------
    Path
        The Markdown report.

    Raises
    ------
    ValueError
        A run cannot be read, ``report.kappa`` does not give one κ per run, or runs are refused (one line per
        run); with ``allow_mixed``, only when no run is left.
    """
    cfg = config or ReportConfig()
    if not paths:
        raise ValueError("--report needs at least one run file")
    if cfg.kappa is not None and len(cfg.kappa) != len(paths):
        raise ValueError(f"report.kappa gives {len(cfg.kappa)} values for {len(paths)} runs")
    runs, kappas, left_out = [], [], []
    for i, p in enumerate(paths):
        try:
            runs.append(read_run(Path(p)))
        except ValueError as e:
            left_out.append(str(e))
            continue
        kappas.append(cfg.kappa[i] if cfg.kappa is not None else runs[-1].kappa)
    problems = check_runs(runs, kappas)
    left_out += list(problems.values())
    if left_out and not allow_mixed:
        raise ValueError("\n".join(left_out) + "\n(--allow-mixed goes on without these runs)")
    keep = {kappas[i]: r for i, r in enumerate(runs) if i not in problems}
    if not keep:
        raise ValueError("no run left to report on")
    for line in left_out:
        log.warning("left out: %s", line)
    keep = dict(sorted(keep.items()))
    comparison = mk.fit_runs(
        {k: r.summary for k, r in keep.items()},
        jamming_pressure={
            k: float(_setting(r, "metrics", "jamming_pressure") or JAMMING_PRESSURE_PA)
            for k, r in keep.items()
        },
        laws={
            k: {n: v for n, v in r.config.get("laws", {}).items() if n in mk.LETTER_LAWS}
            for k, r in keep.items()
        },
    )
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    from metrics import figures

    figs = figures.draw_letter_figures(comparison, out, formats=formats)
    field_maps = {}
    if frame is not None:
        from pipeline.fieldmap import draw_field_map

        for k, r in keep.items():
            name = f"fig1b_field_map_kappa{k:.3g}_frame{frame}".replace(
                ".", "p"
            )  # the suffix goes after a dot
            try:
                field_maps[(k, r.path.name)] = draw_field_map(r.path, frame, out / name, formats=formats)
            except ValueError as e:
                field_maps[(k, r.path.name)] = str(e)
    write_csv(out / "fits.csv", comparison, keep)
    report = out / "report.md"
    report.write_text(markdown(comparison, keep, left_out, figs, field_maps))
    log.info("report of %d runs in %s", len(keep), out)
    return report
