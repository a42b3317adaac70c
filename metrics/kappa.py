"""Several runs, one per softness ratio κ: the letter's per-κ fits, its joint laws and its κ series.

A run enters as its per-frame summary: a mapping with the names of a run file's ``/summary`` (`SUMMARY_KEYS`:
``phi``, ``Z``, ``P`` in Pa, ``asphericity_soft``, ``rel_contact_length``, ``vm_mean_soft``, ``vm_std_soft``;
optional ``strain`` and ``force`` in N for Fig. 1c), so the same functions serve a run file, a truth summary
of a synthetic experiment and a notebook's own arrays.

Per run (`fit_run`, Figs. 2-4 of the letter)
    The jamming point (first frame with ``P`` above the threshold: ``φ_J``, ``Z_J``; their uncertainty is the
    frame spacing there over √12, since jamming lies anywhere between that frame and the one before, and for
    ``Z_J`` also the scatter of one frame's ``Z`` about the power law below, since ``Z_J`` is one frame's count:
    without it a ``Z`` that did not change from the frame before had an uncertainty of 0); then,
    over the frames after it: the power law ``Z - Z_J = k (φ - φ_J)^α``, ``φ_max`` of eq. (1) (with ``Z_0 =
    Z_J``, ``φ_0 = φ_J``, ``k`` from the joint power law when there is one, ``α`` and the material constants
    from ``laws``), the linear laws ``<a>(P)`` and ``<l>(φ - φ_J)``, the cross-over ``C_c`` with its two
    linear laws, and the linear regime of ``σ_C(φ - φ_J)`` with its cut-off.
Over all runs (`fit_runs`)
    One power law for ``Z - Z_J`` (the collapse of Fig. 2a), one cross-over ``C_c`` (Figs. 4a-b: the letter
    finds it independent of κ), one linear law of ``σ_C`` over every run's linear regime (Fig. 4c), and the
    κ series of the insets (slope of ``<a>(P)``, slope of ``<l>(φ - φ_J)``, cut-off of ``σ_C``), each with a
    saturation fit (`fit_saturation`: a linear rise up to ``κ_s``, then a plateau) when it has enough points.
Truth against measurement (`compare_fits`)
    The same quantities of two `RunFits` (e.g. a run and its synthetic truth) side by side, agreeing when
    they differ by at most ``n_sigma`` combined standard errors.

A fit that cannot be made is never numbers: its name maps to the reason in ``reasons``.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from metrics.config import JAMMING_PRESSURE_PA
from metrics.laws import (
    Crossover,
    FitResult,
    fit_compaction,
    fit_crossover,
    fit_linear,
    fit_linear_regime_end,
    fit_power_law,
    fit_saturation,
)
from metrics.loading import JammingPoint, jamming_point

logger = logging.getLogger(__name__)

__all__ = [
    "SUMMARY_KEYS",
    "LETTER_LAWS",
    "QUANTITIES",
    "RunFits",
    "KappaSeries",
    "Comparison",
    "Agreement",
    "fit_run",
    "fit_runs",
    "compare_fits",
    "compare_summaries",
]

#: per-frame arrays a summary must hold (the names of a run file's /summary)
SUMMARY_KEYS: tuple[str, ...] = (
    "phi",
    "Z",
    "P",
    "asphericity_soft",
    "rel_contact_length",
    "vm_mean_soft",
    "vm_std_soft",
)

#: constants of eq. (1) that are not fitted, as the letter gives them (Gamma: none printed, 1 here)
LETTER_LAWS: dict[str, float] = {"E0": 0.45e6, "nu": 0.5, "Gamma": 1.0, "mu_M": 0.25, "alpha": 0.7}
#: the letter's prefactor k, used in eq. (1) when no power law could be fitted
LETTER_K = 4.8

#: every quantity of a run's fits: (unit, meaning, the fit it comes from)
QUANTITIES: dict[str, tuple[str, str, str]] = {
    "phi_J": ("1", "packing fraction at jamming", "jamming"),
    "Z_J": ("1", "coordination at jamming", "jamming"),
    "k": ("1", "prefactor of Z - Z_J = k (phi - phi_J)^alpha", "coordination"),
    "alpha": ("1", "exponent of Z - Z_J = k (phi - phi_J)^alpha", "coordination"),
    "phi_max": ("1", "asymptotic maximum packing fraction of eq. (1)", "compaction"),
    "asphericity_slope": ("1/Pa", "slope of <a> against P", "asphericity"),
    "contact_length_slope": ("1", "slope of <l> against phi - phi_J", "contact_length"),
    "C_c": ("1", "cross-over value of <C>", "crossover"),
    "small_strain_slope": ("1", "slope of phi - phi_J against <C> above C_c", "crossover"),
    "large_strain_slope": ("Pa", "slope of P against <C> below C_c", "crossover"),
    "vm_std_slope": ("1", "slope of sigma_C against phi - phi_J in its linear regime", "vm_std"),
    "vm_std_cutoff": ("1", "phi - phi_J where sigma_C leaves its linear regime", "vm_std"),
}

#: the κ series of the letter's insets (Figs. 3a, 3b, 4c)
SERIES: tuple[str, ...] = ("asphericity_slope", "contact_length_slope", "vm_std_cutoff")

_NO_JAMMING = "no jamming point (needs a force log above the threshold)"


def _summary(summary: Mapping[str, object], what: str) -> dict[str, np.ndarray]:
    missing = [k for k in SUMMARY_KEYS if k not in summary]
    if missing:
        raise KeyError(f"{what}: summary has no {missing} (keys: {sorted(summary)})")
    s = {k: np.asarray(v, dtype=np.float64).ravel() for k, v in summary.items() if k != "box"}
    n = len(s["phi"])
    bad = [k for k, v in s.items() if len(v) != n]
    if bad:
        raise ValueError(f"{what}: {bad} do not have the {n} frames of 'phi'")
    return s


def _attempt(name: str, fn: Callable[[], object], reasons: dict[str, str]):
    try:
        return fn()
    except (ValueError, RuntimeError) as e:
        reasons[name] = str(e)
        logger.info("fit %s not made: %s", name, e)
        return None


def _jamming(s: dict[str, np.ndarray], threshold: float) -> JammingPoint:
    return jamming_point(s["phi"], s["P"], s["Z"], threshold=threshold)


def _step_stderr(values: np.ndarray, i: int) -> float:
    """Uncertainty of a value detected at frame ``i``: the change since frame ``i - 1`` over √12."""
    if i < 1:
        return float("nan")
    return float(abs(values[i] - values[i - 1]) / np.sqrt(12.0))


def _z_j_stderr(z: np.ndarray, i: int, coordination: FitResult | None) -> float:
    """`_step_stderr` of ``Z`` at frame ``i``, with the scatter of one frame's ``Z`` about the power law."""
    step = _step_stderr(z, i)
    if coordination is None or coordination.n_points <= 2:
        return step
    scatter = coordination.residual * np.sqrt(coordination.n_points / (coordination.n_points - 2))
    return float(np.hypot(step, scatter))


@dataclass(frozen=True)
class RunFits:
    """The letter's fits of one run (see the module docstring).

    Attributes
    ----------
    kappa : float
    jamming : JammingPoint or None
    phi_J_stderr, Z_J_stderr : float
        Frame spacing of ``φ`` and ``Z`` at jamming over √12 (NaN when the first frame is jammed); for ``Z_J``
        combined with the scatter of ``Z`` about this run's power law (its RMS residual, over ``n - 2``
        degrees of freedom) when there is one.
    coordination : FitResult or None
        This run's own power law ``Z - Z_J = k (φ - φ_J)^α``.
    compaction : FitResult or None
        Eq. (1) with ``phi_max`` fitted (the other parameters in ``fixed``).
    asphericity, contact_length : FitResult or None
        Linear laws ``<a>(P)`` (P in Pa) and ``<l>(φ - φ_J)``.
    crossover : Crossover or None
    vm_std : FitResult or None
        `fit_linear_regime_end` of ``σ_C`` against ``φ - φ_J`` (``x_end``: the cut-off).
    after : ndarray of bool, shape (T,)
        The frames the fits use (after the jamming frame).
    reasons : dict of str to str
        Fit name (``"jamming"``, ``"coordination"``, ``"compaction"``, ``"asphericity"``,
        ``"contact_length"``, ``"crossover"``, ``"vm_std"``) -> why it could not be made.
    """

    kappa: float
    jamming: JammingPoint | None
    phi_J_stderr: float
    Z_J_stderr: float
    coordination: FitResult | None
    compaction: FitResult | None
    asphericity: FitResult | None
    contact_length: FitResult | None
    crossover: Crossover | None
    vm_std: FitResult | None
    after: np.ndarray = field(repr=False)
    reasons: dict[str, str] = field(default_factory=dict)

    def quantities(self) -> dict[str, tuple[float, float]]:
        """Every quantity of `QUANTITIES` as ``(value, stderr)``, NaN for a fit not made."""
        nan = (float("nan"), float("nan"))
        jp, c = self.jamming, self.crossover

        def par(fit: FitResult | None, name: str) -> tuple[float, float]:
            return (fit.params[name], fit.stderr[name]) if fit is not None else nan

        return {
            "phi_J": (jp.phi_J, self.phi_J_stderr) if jp is not None else nan,
            "Z_J": (jp.Z_J, self.Z_J_stderr) if jp is not None else nan,
            "k": par(self.coordination, "k"),
            "alpha": par(self.coordination, "alpha"),
            "phi_max": par(self.compaction, "phi_max"),
            "asphericity_slope": par(self.asphericity, "slope"),
            "contact_length_slope": par(self.contact_length, "slope"),
            "C_c": (c.C_c, c.C_c_stderr) if c is not None else nan,
            "small_strain_slope": par(c.small_strain, "slope") if c is not None else nan,
            "large_strain_slope": par(c.large_strain, "slope") if c is not None else nan,
            "vm_std_slope": par(self.vm_std, "slope"),
            "vm_std_cutoff": par(self.vm_std, "x_end"),
        }

    def reason(self, quantity: str) -> str | None:
        """Why ``quantity`` has no value (None when it has one)."""
        return self.reasons.get(QUANTITIES[quantity][2])


def fit_run(
    summary: Mapping[str, object],
    *,
    kappa: float,
    jamming_pressure: float = JAMMING_PRESSURE_PA,
    laws: Mapping[str, float] | None = None,
    k: float | None = None,
) -> RunFits:
    """The letter's fits of one run from its per-frame summary.

    Parameters
    ----------
    summary : mapping of str to ndarray of shape (T,)
        At least `SUMMARY_KEYS`, in frame order (``P`` in Pa; NaN where unknown).
    kappa : float
        Softness ratio of the run (the ``kappa`` of eq. 1).
    jamming_pressure : float, default 1 kPa
        Threshold of the jamming point, Pa.
    laws : mapping, optional
        ``E0`` (Pa), ``nu``, ``Gamma``, ``mu_M``, ``alpha`` of eq. (1); default `LETTER_LAWS`.
    k : float, optional
        Prefactor ``k`` in eq. (1) (e.g. the joint power law's); default this run's own power law's, else the
        letter's 4.8.

    Returns
    -------
    RunFits

    Raises
    ------
    KeyError
        A key of `SUMMARY_KEYS` is missing.
    ValueError
        The arrays do not all have the frames of ``phi``.
    """
    s = _summary(summary, f"fit_run(kappa={kappa:g})")
    lw = dict(LETTER_LAWS, **(laws or {}))
    reasons: dict[str, str] = {}
    n = len(s["phi"])
    jp = _attempt("jamming", lambda: _jamming(s, jamming_pressure), reasons)
    if jp is None:
        for name in ("coordination", "compaction", "asphericity", "contact_length", "crossover", "vm_std"):
            reasons[name] = _NO_JAMMING
        return RunFits(
            float(kappa),
            None,
            np.nan,
            np.nan,
            None,
            None,
            None,
            None,
            None,
            None,
            np.zeros(n, dtype=bool),
            reasons,
        )
    after = np.arange(n) > jp.index
    phi, P = s["phi"][after], s["P"][after]
    dphi = phi - jp.phi_J
    coordination = _attempt("coordination", lambda: fit_power_law(dphi, s["Z"][after] - jp.Z_J), reasons)
    k_eq1 = k if k is not None else coordination["k"] if coordination is not None else LETTER_K
    params = {
        "E0": lw["E0"],
        "nu": lw["nu"],
        "kappa": kappa,
        "Gamma": lw["Gamma"],
        "mu_M": lw["mu_M"],
        "phi_max": 0.95,
        "phi_0": jp.phi_J,
        "Z_0": jp.Z_J,
        "k": k_eq1,
        "alpha": lw["alpha"],
    }
    compaction = _attempt(
        "compaction", lambda: fit_compaction(phi, P, params=params, free=("phi_max",)), reasons
    )
    asph = _attempt("asphericity", lambda: fit_linear(P, s["asphericity_soft"][after]), reasons)
    contact = _attempt("contact_length", lambda: fit_linear(dphi, s["rel_contact_length"][after]), reasons)
    cross = _attempt("crossover", lambda: fit_crossover(s["vm_mean_soft"][after], dphi, P), reasons)
    vm_std = _attempt("vm_std", lambda: fit_linear_regime_end(dphi, s["vm_std_soft"][after]), reasons)
    return RunFits(
        float(kappa),
        jp,
        _step_stderr(s["phi"], jp.index),
        _z_j_stderr(s["Z"], jp.index, coordination),
        coordination,
        compaction,
        asph,
        contact,
        cross,
        vm_std,
        after,
        reasons,
    )


@dataclass(frozen=True)
class KappaSeries:
    """One quantity of the runs against κ (an inset of the letter), with its saturation fit.

    Attributes
    ----------
    quantity : str
        A key of `QUANTITIES`.
    kappa, value, stderr : ndarray of shape (R,)
        Runs with a value only, by increasing κ.
    saturation : FitResult or None
        `fit_saturation` of ``value`` against ``kappa`` (params ``slope``, ``x_s``: the saturation point,
        ``plateau``).
    reason : str or None
        Why there is no saturation fit.
    missing : dict of float to str
        κ of the runs without a value -> why.
    """

    quantity: str
    kappa: np.ndarray
    value: np.ndarray
    stderr: np.ndarray
    saturation: FitResult | None
    reason: str | None
    missing: dict[float, str] = field(default_factory=dict)


def _series(name: str, runs: Mapping[float, RunFits]) -> KappaSeries:
    rows, missing = [], {}
    for kappa, rf in runs.items():
        v, e = rf.quantities()[name]
        if np.isfinite(v):
            rows.append((kappa, v, e))
        else:
            missing[kappa] = rf.reason(name) or "not a finite value"
    k, v, e = (np.array(c, dtype=np.float64) for c in zip(*rows, strict=True)) if rows else (np.zeros(0),) * 3
    reasons: dict[str, str] = {}
    sigma = e if e.size and np.all(np.isfinite(e) & (e > 0)) else None
    sat = _attempt(f"saturation of {name}", lambda: fit_saturation(k, v, sigma=sigma), reasons)
    return KappaSeries(name, k, v, e, sat, next(iter(reasons.values()), None), missing)


@dataclass(frozen=True)
class Comparison:
    """The runs of several κ side by side (see `fit_runs`).

    Attributes
    ----------
    summaries : dict of float to dict of str to ndarray
        Each run's summary, by increasing κ.
    runs : dict of float to RunFits
        Each run's fits (eq. 1 with the joint ``k``).
    power_law : FitResult or None
        ``Z - Z_J = k (φ - φ_J)^α`` over every run's frames after its jamming point.
    crossover : Crossover or None
        One ``C_c`` over every run's frames after jamming.
    vm_std_linear : FitResult or None
        ``σ_C = intercept + slope (φ - φ_J)`` over the frames of every run up to its cut-off.
    series : dict of str to KappaSeries
        The κ series of `SERIES`.
    reasons : dict of str to str
        ``"power_law"``, ``"crossover"``, ``"vm_std_linear"`` -> why not made.
    """

    summaries: dict[float, dict[str, np.ndarray]]
    runs: dict[float, RunFits]
    power_law: FitResult | None
    crossover: Crossover | None
    vm_std_linear: FitResult | None
    series: dict[str, KappaSeries]
    reasons: dict[str, str] = field(default_factory=dict)

    def curves(self) -> dict[float, dict[str, np.ndarray]]:
        """Per κ, the arrays the letter's figures draw (keys of `metrics.figures`).

        ``eps`` and ``f`` (Fig. 1c) over every frame; ``dphi`` (``φ - φ_J``), ``dz`` (``Z - Z_J``), ``P``
        (Pa), ``a``, ``l``, ``c_mean``, ``c_std`` over the frames after jamming, the frames the fits use
        (empty without a jamming point).
        """
        out = {}
        for kappa, s in self.summaries.items():
            rf = self.runs[kappa]
            n = len(s["phi"])
            c = {"eps": s.get("strain", np.full(n, np.nan)), "f": s.get("force", np.full(n, np.nan))}
            a = rf.after
            phi_j = rf.jamming.phi_J if rf.jamming is not None else np.nan
            z_j = rf.jamming.Z_J if rf.jamming is not None else np.nan
            c.update(
                dphi=s["phi"][a] - phi_j,
                dz=s["Z"][a] - z_j,
                P=s["P"][a],
                a=s["asphericity_soft"][a],
                l=s["rel_contact_length"][a],
                c_mean=s["vm_mean_soft"][a],
                c_std=s["vm_std_soft"][a],
            )
            out[kappa] = c
        return out

    def rows(self) -> list[dict[str, object]]:
        """The whole table, one row per quantity: ``scope`` (``"run"``, ``"joint"`` or ``"saturation"``),
        ``kappa`` (NaN for the others), ``quantity``, ``value``, ``stderr``, ``unit``, ``n_points``,
        ``reason`` (empty when fitted)."""
        out: list[dict[str, object]] = []

        def row(scope, kappa, quantity, value, stderr, unit, n_points, reason):
            out.append(
                {
                    "scope": scope,
                    "kappa": kappa,
                    "quantity": quantity,
                    "value": value,
                    "stderr": stderr,
                    "unit": unit,
                    "n_points": n_points,
                    "reason": reason or "",
                }
            )

        nan = float("nan")
        for name, fit, pars in (
            ("power_law", self.power_law, ("k", "alpha")),
            ("vm_std_linear", self.vm_std_linear, ("slope", "intercept")),
        ):
            for p in pars:
                if fit is None:
                    row("joint", nan, f"{name}.{p}", nan, nan, "1", 0, self.reasons.get(name))
                else:
                    row("joint", nan, f"{name}.{p}", fit[p], fit.stderr[p], "1", fit.n_points, None)
        c = self.crossover
        if c is None:
            row("joint", nan, "C_c", nan, nan, "1", 0, self.reasons.get("crossover"))
        else:
            row("joint", nan, "C_c", c.C_c, c.C_c_stderr, "1", c.two_regime.n_points, None)
        for name, ser in self.series.items():
            sat = ser.saturation
            for p in ("x_s", "plateau", "slope"):
                if sat is None:
                    row("saturation", nan, f"{name}.{p}", nan, nan, "", len(ser.kappa), ser.reason)
                else:
                    row("saturation", nan, f"{name}.{p}", sat[p], sat.stderr[p], "", sat.n_points, None)
        for kappa, rf in self.runs.items():
            for q, (v, e) in rf.quantities().items():
                row("run", kappa, q, v, e, QUANTITIES[q][0], int(rf.after.sum()), rf.reason(q))
        return out


def _of_kappa(value, kappa: float, what: str):
    """``value`` itself, or ``value[kappa]`` when it is a mapping keyed by κ."""
    if isinstance(value, Mapping) and value and all(isinstance(k, (int, float)) for k in value):
        if kappa not in value:
            raise ValueError(f"fit_runs: {what} has no entry for kappa={kappa:g} (has {sorted(value)})")
        return value[kappa]
    return value


def _pooled(runs: Mapping[float, RunFits], summaries, fn) -> tuple[np.ndarray, ...]:
    """Concatenate ``fn(summary, runfits)`` (a tuple of arrays) over the runs with a jamming point."""
    parts = [fn(summaries[k], rf) for k, rf in runs.items() if rf.jamming is not None]
    if not parts:
        raise ValueError(f"no run has a jamming point ({_NO_JAMMING})")
    return tuple(np.concatenate(p) for p in zip(*parts, strict=True))


def fit_runs(
    summaries: Mapping[float, Mapping[str, object]],
    *,
    jamming_pressure: float | Mapping[float, float] = JAMMING_PRESSURE_PA,
    laws: Mapping[str, float] | Mapping[float, Mapping[str, float]] | None = None,
) -> Comparison:
    """Fit every run, the joint laws over all of them and the κ series (module docstring).

    Parameters
    ----------
    summaries : mapping of float to mapping of str to ndarray
        κ -> that run's per-frame summary (`fit_run`).
    jamming_pressure : float or mapping of float to float
        Threshold of the jamming point, Pa: one for all runs, or one per κ.
    laws : mapping, optional
        Constants of eq. (1) (`fit_run`): one mapping for all runs, or one per κ.

    Returns
    -------
    Comparison

    Raises
    ------
    ValueError
        No run given.
    """
    if not summaries:
        raise ValueError("fit_runs: no run given")
    kappas = sorted(float(k) for k in summaries)
    sums = {k: _summary(summaries[k], f"fit_runs(kappa={k:g})") for k in kappas}

    def fit(kappa, k=None):
        return fit_run(
            sums[kappa],
            kappa=kappa,
            jamming_pressure=_of_kappa(jamming_pressure, kappa, "jamming_pressure"),
            laws=_of_kappa(laws, kappa, "laws"),
            k=k,
        )

    reasons: dict[str, str] = {}
    first = {k: fit(k) for k in kappas}

    def z_of(s, rf):
        return s["phi"][rf.after] - rf.jamming.phi_J, s["Z"][rf.after] - rf.jamming.Z_J

    power = _attempt("power_law", lambda: fit_power_law(*_pooled(first, sums, z_of)), reasons)
    k_joint = power["k"] if power is not None else None
    runs = {k: fit(k, k_joint) for k in kappas} if k_joint is not None else first

    def c_of(s, rf):
        a = rf.after
        return s["vm_mean_soft"][a], s["phi"][a] - rf.jamming.phi_J, s["P"][a]

    cross = _attempt("crossover", lambda: fit_crossover(*_pooled(runs, sums, c_of)), reasons)

    def linear_part(s, rf):
        if rf.vm_std is None:
            return np.zeros(0), np.zeros(0)
        dphi = s["phi"][rf.after] - rf.jamming.phi_J
        keep = dphi <= rf.vm_std["x_end"]
        return dphi[keep], s["vm_std_soft"][rf.after][keep]

    def vm_linear():
        if all(rf.vm_std is None for rf in runs.values()):
            raise ValueError("no run has a linear regime of sigma_C (every vm_std fit failed)")
        return fit_linear(*_pooled(runs, sums, linear_part))

    vm_lin = _attempt("vm_std_linear", vm_linear, reasons)
    series = {name: _series(name, runs) for name in SERIES}
    return Comparison(sums, runs, power, cross, vm_lin, series, reasons)


@dataclass(frozen=True)
class Agreement:
    """One quantity of two fits side by side (`compare_fits`).

    Attributes
    ----------
    quantity : str
    measured, measured_stderr, truth, truth_stderr : float
    n_sigma : float
        ``|measured - truth|`` over the combined standard error ``sqrt(σ_m² + σ_t²)``.
    agree : bool or None
        ``n_sigma`` within the allowed number; None when either value or the combined error is missing.
    reason : str
        Why ``agree`` is None (empty otherwise).
    """

    quantity: str
    measured: float
    measured_stderr: float
    truth: float
    truth_stderr: float
    n_sigma: float
    agree: bool | None
    reason: str = ""


def compare_fits(measured: RunFits, truth: RunFits, *, n_sigma: float = 2.0) -> list[Agreement]:
    """Every quantity of ``measured`` against the same quantity of ``truth``.

    Parameters
    ----------
    measured, truth : RunFits
        E.g. `fit_run` of a run's ``/summary`` and of its synthetic experiment's truth summary (same names).
    n_sigma : float, default 2
        Largest accepted difference, in combined standard errors.

    Returns
    -------
    list of Agreement
        In the order of `QUANTITIES`.
    """
    qm, qt = measured.quantities(), truth.quantities()
    out = []
    for q in QUANTITIES:
        (m, em), (t, et) = qm[q], qt[q]
        sigma = float(np.hypot(np.nan_to_num(em), np.nan_to_num(et)))
        if not (np.isfinite(m) and np.isfinite(t)):
            why = "; ".join(
                f"{who}: {r}"
                for who, r in (("measured", measured.reason(q)), ("truth", truth.reason(q)))
                if r
            )
            out.append(Agreement(q, m, em, t, et, np.nan, None, why or "not a finite value"))
        elif not (np.isfinite(em) or np.isfinite(et)) or sigma == 0:
            out.append(Agreement(q, m, em, t, et, np.nan, None, "no standard error"))
        else:
            ns = abs(m - t) / sigma
            out.append(Agreement(q, m, em, t, et, float(ns), bool(ns <= n_sigma)))
    return out


def compare_summaries(
    measured: Mapping[str, object],
    truth: Mapping[str, object],
    *,
    kappa: float,
    jamming_pressure: float = JAMMING_PRESSURE_PA,
    laws: Mapping[str, float] | None = None,
    n_sigma: float = 2.0,
) -> list[Agreement]:
    """`fit_run` of a run's summary and of its truth's summary (same names), then `compare_fits`.

    Parameters
    ----------
    measured, truth : mapping of str to ndarray of shape (T,)
        E.g. a run file's ``/summary`` and the synthetic experiment's exact observables per frame.
    kappa, jamming_pressure, laws
        As `fit_run`, the same for both.
    n_sigma : float, default 2

    Returns
    -------
    list of Agreement
    """
    kw = {"kappa": kappa, "jamming_pressure": jamming_pressure, "laws": laws}
    return compare_fits(fit_run(measured, **kw), fit_run(truth, **kw), n_sigma=n_sigma)
