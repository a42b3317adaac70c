"""The letter's laws: compaction law, power law, linear laws, cross-over, end of a linear regime, saturation.

Every fit returns a frozen `FitResult` (parameters, standard errors, rms residual, points used, a ``predict``
method) and follows the same rules:

- Points where ``x``, ``y`` (or ``sigma``) is not finite are dropped and counted in ``n_dropped``; points
  outside a law's domain (e.g. ``x <= 0`` for a power law) are left out and counted in ``n_excluded``.
- A fit refuses to return numbers when too few points remain (fewer than the number of parameters plus one,
  or fewer than ``min_per_regime`` on one side of a break) or when all data are NaN: it raises ``ValueError``
  saying why. There is no "invalid" result object to check.
- Standard errors come from the covariance of the least-squares estimate: scaled by the residual variance
  when ``sigma`` is omitted, absolute (``sigma`` in the unit of ``y``) when it is given.

Two-regime model
----------------
`fit_two_regime` fits two straight lines meeting at the cross-over ``x_c`` (continuous piecewise linear,
the default): a grid search over ``x_c`` with the lines solved exactly at each candidate, refined by a joint
nonlinear least-squares fit that gives ``x_c`` its standard error. ``continuous=False`` fits two independent
lines on either side of the best split; its ``x_c`` is the midpoint of the gap between the two data points
around the split and its standard error half the span of the splits whose residual sum of squares is within
one residual variance of the best (at least half that gap).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import curve_fit

logger = logging.getLogger(__name__)

__all__ = [
    "FitResult",
    "effective_modulus",
    "compaction_pressure",
    "COMPACTION_PARAMETERS",
    "fit_compaction",
    "fit_power_law",
    "fit_linear",
    "fit_two_regime",
    "Crossover",
    "fit_crossover",
    "fit_linear_regime_end",
    "fit_saturation",
]


# ---------------------------------------------------------------------------------------------------------
# models


def effective_modulus(E0: float, nu: float, kappa: float) -> float:
    """Mean effective Young modulus ``E* = E0 / (2 κ (1 - ν²))``, in the unit of ``E0`` (Pa).

    Parameters
    ----------
    E0 : float
        Young modulus of the soft grains, Pa.
    nu : float
        Their Poisson ratio.
    kappa : float
        Softness ratio ``n_soft / n`` in (0, 1].
    """
    if not kappa > 0:
        raise ValueError(f"kappa must be positive, got {kappa}")
    return E0 / (2.0 * kappa * (1.0 - nu * nu))


#: parameters of `compaction_pressure`, in order
COMPACTION_PARAMETERS: tuple[str, ...] = (
    "E0",
    "nu",
    "kappa",
    "Gamma",
    "mu_M",
    "phi_max",
    "phi_0",
    "Z_0",
    "k",
    "alpha",
    "phi_J",
)


def compaction_pressure(
    phi: np.ndarray | float,
    *,
    E0: float,
    nu: float,
    kappa: float,
    Gamma: float,
    mu_M: float,
    phi_max: float,
    phi_0: float,
    Z_0: float,
    k: float,
    alpha: float = 0.7,
    phi_J: float | None = None,
) -> np.ndarray:
    r"""Equation (1) of the letter: the stress of a packing compressed to ``phi``.

    .. math::

        P = \frac{E^*}{4\Gamma} (1+\mu_M) \frac{\phi_{max}-\phi_J}{\phi_J}
            \left(Z_0 + k(\phi-\phi_J)^\alpha\right) \phi \ln\frac{\phi_{max}-\phi_0}{\phi_{max}-\phi},
        \qquad E^* = \frac{E_0}{2\kappa(1-\nu^2)}

    Parameters
    ----------
    phi : float or ndarray of shape (K,)
        Packing fraction.
    E0 : float
        Young modulus of the soft grains, Pa.
    nu, kappa : float
        Poisson ratio and softness ratio (see `effective_modulus`).
    Gamma : float
        Geometrical parameter (slope of local vs. global strain).
    mu_M : float
        Macroscopic friction coefficient (about 0.25 in 2-D).
    phi_max : float
        Asymptotic maximum packing fraction.
    phi_0 : float
        Packing fraction where the logarithm vanishes (the compaction starts).
    Z_0, k, alpha : float
        Coordination law ``Z = Z_0 + k (φ - φ_J)^α`` (the letter prints α = 0.7).
    phi_J : float, optional
        Jamming packing fraction; default ``phi_0`` (the letter writes both symbols; in the model of Cantor
        et al. the compaction starts at jamming, where ``Z = Z_0``).

    Returns
    -------
    ndarray of shape (K,) (0-d for a scalar)
        Stress, in the unit of ``E0`` (Pa). NaN outside the domain ``phi_J <= phi < phi_max``.

    References
    ----------
    D. Cantor, M. Cárdenas-Barrantes, I. Preechawuttipong, M. Renouf, E. Azéma, Phys. Rev. Lett. 124, 208003
    (2020), doi:10.1103/PhysRevLett.124.208003.
    """
    phi = np.asarray(phi, dtype=np.float64)
    phi_J = phi_0 if phi_J is None else phi_J
    e_star = effective_modulus(E0, nu, kappa)
    inside = (phi >= phi_J) & (phi < phi_max)
    with np.errstate(invalid="ignore", divide="ignore"):
        dphi = np.where(inside, phi - phi_J, 0.0)
        z = Z_0 + k * dphi**alpha
        log_term = np.log((phi_max - phi_0) / np.where(inside, phi_max - phi, 1.0))
        p = e_star / (4.0 * Gamma) * (1.0 + mu_M) * (phi_max - phi_J) / phi_J * z * phi * log_term
    return np.where(inside, p, np.nan)


def _linear(x, intercept, slope):
    return intercept + slope * x


def _power(x, k, alpha):
    x = np.asarray(x, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        return np.where(x >= 0, k * np.abs(x) ** alpha, np.nan)


def _hinge(x, x_c, y_c, slope_below, slope_above):
    d = np.asarray(x, dtype=np.float64) - x_c
    return y_c + slope_below * np.minimum(d, 0.0) + slope_above * np.maximum(d, 0.0)


def _split_lines(x, x_c, intercept_below, slope_below, intercept_above, slope_above):
    x = np.asarray(x, dtype=np.float64)
    return np.where(x < x_c, intercept_below + slope_below * x, intercept_above + slope_above * x)


def _regime_end(x, intercept, slope, x_end, slope_after):
    x = np.asarray(x, dtype=np.float64)
    return intercept + slope * x + (slope_after - slope) * np.maximum(x - x_end, 0.0)


def _saturation(x, slope, x_s, plateau):
    return plateau + slope * (np.minimum(np.asarray(x, dtype=np.float64), x_s) - x_s)


def _compaction(x, **kw):
    return compaction_pressure(x, **kw)


_MODELS: dict[str, Callable[..., np.ndarray]] = {
    "linear": _linear,
    "power_law": _power,
    "two_regime": _hinge,
    "two_regime_discontinuous": _split_lines,
    "linear_regime_end": _regime_end,
    "saturation": _saturation,
    "compaction": _compaction,
}


# ---------------------------------------------------------------------------------------------------------
# result


@dataclass(frozen=True)
class FitResult:
    """Outcome of a fit.

    Attributes
    ----------
    model : str
        ``"linear"``, ``"power_law"``, ``"two_regime"``, ``"two_regime_discontinuous"``,
        ``"linear_regime_end"``, ``"saturation"`` or ``"compaction"``.
    params, stderr : dict of str to float
        Fitted parameters and their standard errors (units: those of x and y in the fit).
    residual : float
        Root-mean-square of ``y - predict(x)`` over the points used, unit of ``y``.
    n_points : int
        Points used.
    n_dropped : int
        Points dropped because a value was NaN or infinite.
    n_excluded : int
        Finite points outside the law's domain, left out.
    covariance : ndarray of shape (q, q)
        Covariance of ``params`` in their order.
    fixed : dict of str to float
        Parameters held fixed (used by ``predict``).
    """

    model: str
    params: dict[str, float]
    stderr: dict[str, float]
    residual: float
    n_points: int
    n_dropped: int
    n_excluded: int = 0
    covariance: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)), repr=False)
    fixed: dict[str, float] = field(default_factory=dict)

    def predict(self, x: np.ndarray | float) -> np.ndarray:
        """Evaluate the fitted law at ``x`` (unit of the fit's x), ndarray of the shape of ``x``."""
        return _MODELS[self.model](np.asarray(x, dtype=np.float64), **self.params, **self.fixed)

    def __getitem__(self, name: str) -> float:
        return self.params[name]


# ---------------------------------------------------------------------------------------------------------
# helpers


def _prepare(
    x: np.ndarray, y: np.ndarray, sigma: np.ndarray | None, *, what: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, int]:
    x = np.asarray(x, dtype=np.float64).ravel()
    y = np.asarray(y, dtype=np.float64).ravel()
    if x.shape != y.shape:
        raise ValueError(f"{what}: x and y must have the same length, got {x.size} and {y.size}")
    ok = np.isfinite(x) & np.isfinite(y)
    if sigma is not None:
        sigma = np.broadcast_to(np.asarray(sigma, dtype=np.float64), x.shape).ravel()
        ok &= np.isfinite(sigma) & (sigma > 0)
    if x.size == 0 or not np.any(ok):
        raise ValueError(f"{what}: no finite data ({x.size} points, all NaN or empty)")
    n_dropped = int((~ok).sum())
    if n_dropped:
        logger.info("%s: dropped %d of %d points with NaN/inf values", what, n_dropped, x.size)
    return x[ok], y[ok], (sigma[ok] if sigma is not None else None), n_dropped


def _need(n: int, n_min: int, what: str) -> None:
    if n < n_min:
        raise ValueError(f"{what}: needs at least {n_min} usable points, got {n}")


def _stderr(pcov: np.ndarray) -> np.ndarray:
    d = np.diag(pcov) if pcov.size else np.zeros(0)
    return np.sqrt(np.where(d >= 0, d, np.nan))


def _result(model, names, popt, pcov, x, y, n_dropped, *, n_excluded=0, fixed=None) -> FitResult:
    params = {k: float(v) for k, v in zip(names, popt, strict=True)}
    err = _stderr(np.asarray(pcov))
    fixed = dict(fixed or {})
    pred = _MODELS[model](x, **params, **fixed)
    rms = float(np.sqrt(np.mean((y - pred) ** 2)))
    return FitResult(
        model=model,
        params=params,
        stderr={k: float(e) for k, e in zip(names, err, strict=True)},
        residual=rms,
        n_points=int(x.size),
        n_dropped=n_dropped,
        n_excluded=int(n_excluded),
        covariance=np.asarray(pcov, dtype=np.float64),
        fixed=fixed,
    )


def _curve_fit(f, x, y, p0, sigma, bounds=(-np.inf, np.inf)):
    popt, pcov = curve_fit(
        f, x, y, p0=p0, sigma=sigma, absolute_sigma=sigma is not None, bounds=bounds, maxfev=20000
    )
    return popt, pcov


def _wls(A: np.ndarray, y: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, float]:
    """Weighted linear least squares; returns coefficients and the weighted residual sum of squares."""
    sw = np.sqrt(w)
    coef, *_ = np.linalg.lstsq(A * sw[:, None], y * sw, rcond=None)
    r = (A @ coef - y) * sw
    return coef, float(r @ r)


def _weights(sigma: np.ndarray | None, n: int) -> np.ndarray:
    return np.ones(n) if sigma is None else 1.0 / sigma**2


def _grid(xs: np.ndarray, lo: int, hi: int, n: int = 400) -> np.ndarray:
    """Candidate break positions between the sorted x's ``xs[lo]`` and ``xs[hi]`` (inclusive)."""
    return np.unique(np.concatenate([np.linspace(xs[lo], xs[hi], n), xs[lo : hi + 1]]))


# ---------------------------------------------------------------------------------------------------------
# fits


def fit_linear(x: np.ndarray, y: np.ndarray, *, sigma: np.ndarray | None = None) -> FitResult:
    """Straight line ``y = intercept + slope x`` (the letter's <a> vs P, <l> vs φ - φ_J, <C> laws).

    Parameters
    ----------
    x, y : ndarray of shape (K,)
        Any units; ``slope`` is in unit(y)/unit(x).
    sigma : ndarray of shape (K,), optional
        Standard deviations of ``y``.

    Returns
    -------
    FitResult
        ``model="linear"``, params ``intercept``, ``slope``.

    Raises
    ------
    ValueError
        All-NaN data or fewer than 3 usable points.
    """
    x, y, sigma, nd = _prepare(x, y, sigma, what="fit_linear")
    _need(x.size, 3, "fit_linear")
    if np.ptp(x) == 0:
        raise ValueError("fit_linear: all x values are equal")
    A = np.stack([np.ones_like(x), x], axis=1)
    coef, _ = _wls(A, y, _weights(sigma, x.size))
    popt, pcov = _curve_fit(_linear, x, y, coef, sigma)
    return _result("linear", ("intercept", "slope"), popt, pcov, x, y, nd)


def fit_power_law(dphi: np.ndarray, dz: np.ndarray, *, sigma: np.ndarray | None = None) -> FitResult:
    """Power law ``Z - Z_J = k (φ - φ_J)^α`` (the letter: α ≈ 0.7, k ≈ 4.8).

    Parameters
    ----------
    dphi : ndarray of shape (K,)
        ``φ - φ_J``; points with ``dphi <= 0`` (at or below jamming) are excluded.
    dz : ndarray of shape (K,)
        ``Z - Z_J``.
    sigma : ndarray of shape (K,), optional
        Standard deviations of ``dz``.

    Returns
    -------
    FitResult
        ``model="power_law"``, params ``k``, ``alpha``; ``predict(dphi)`` gives ``Z - Z_J``.

    Raises
    ------
    ValueError
        All-NaN data or fewer than 3 usable points above jamming; or points that do not determine a power
        law: ``k`` or ``alpha`` smaller than its standard error (Z - Z_J does not grow beyond its scatter;
        ``k`` and ``alpha`` are correlated, so ``k`` is often known to only tens of %), a standard error that
        is not finite, or ``alpha`` at 5 or more (a step, not a
        power: the fit then puts ``k`` at 1e13 with a meaningless covariance).

    Notes
    -----
    Nonlinear least squares on ``dz`` itself (additive noise), started from a log-log straight line.
    """
    x, y, sigma, nd = _prepare(dphi, dz, sigma, what="fit_power_law")
    keep = x > 0
    n_ex = int((~keep).sum())
    x, y = x[keep], y[keep]
    sigma = sigma[keep] if sigma is not None else None
    _need(x.size, 3, "fit_power_law")
    pos = y > 0
    if pos.sum() >= 2 and np.ptp(np.log(x[pos])) > 0:
        b, a = np.polyfit(np.log(x[pos]), np.log(y[pos]), 1)
        p0 = [float(np.exp(a)), float(np.clip(b, 0.05, 5.0))]
    else:
        p0 = [max(float(np.mean(y)), 1e-3), 0.7]
    popt, pcov = _curve_fit(_power, x, y, p0, sigma, bounds=([0.0, 0.0], [np.inf, 10.0]))
    fit = _result("power_law", ("k", "alpha"), popt, pcov, x, y, nd, n_excluded=n_ex)
    for name, v in fit.params.items():
        e = fit.stderr[name]
        if not np.isfinite(e) or v < e:
            raise ValueError(f"fit_power_law: {name} = {v:.3g} +- {e:.2g} is not determined by these {x.size} "
                             "points (its standard error exceeds it, or is not finite)")
    if fit.params["alpha"] >= 5.0:
        raise ValueError(f"fit_power_law: alpha = {fit.params['alpha']:.3g} >= 5: a step, not a power law, "
                         f"over these {x.size} points")
    return fit


def fit_compaction(
    phi: np.ndarray,
    P: np.ndarray,
    *,
    params: Mapping[str, float],
    free: Sequence[str] = ("phi_max",),
    sigma: np.ndarray | None = None,
) -> FitResult:
    """Fit free parameters of equation (1) (by default only ``phi_max``) to a compaction curve.

    Parameters
    ----------
    phi : ndarray of shape (K,)
        Packing fraction.
    P : ndarray of shape (K,)
        Stress, Pa (same unit as ``params["E0"]``).
    params : mapping
        Values of every parameter of `compaction_pressure`; those named in ``free`` are initial guesses.
        ``alpha`` defaults to 0.7 and ``phi_J`` to the value given for ``phi_0`` (then held fixed unless
        ``"phi_J"`` is in ``free``).
    free : sequence of str, default ("phi_max",)
        Parameters to fit.
    sigma : ndarray of shape (K,), optional
        Standard deviations of ``P``, Pa (e.g. proportional to ``P`` for relative errors).

    Returns
    -------
    FitResult
        ``model="compaction"``; ``params`` holds the free parameters, ``fixed`` the others.

    Raises
    ------
    ValueError
        Unknown parameter names, all-NaN data, or fewer than ``len(free) + 1`` usable points. Points with
        ``phi < phi_J`` (and, for a fixed ``phi_max``, ``phi >= phi_max``) are excluded.
    """
    allp = dict(params)
    allp.setdefault("alpha", 0.7)
    allp.setdefault("phi_J", allp.get("phi_0"))
    missing = [p for p in COMPACTION_PARAMETERS if p not in allp]
    unknown = [p for p in list(allp) + list(free) if p not in COMPACTION_PARAMETERS]
    if missing or unknown:
        raise ValueError(f"fit_compaction: missing parameters {missing}, unknown parameters {unknown}")
    free = tuple(free)
    if not free:
        raise ValueError("fit_compaction: nothing to fit (free is empty)")
    x, y, sigma, nd = _prepare(phi, P, sigma, what="fit_compaction")
    fixed = {k: float(v) for k, v in allp.items() if k not in free}
    phi_j = allp["phi_J"] if "phi_J" in fixed else float(np.min(x))
    keep = x >= phi_j
    if "phi_max" in fixed:
        keep &= x < fixed["phi_max"]
    n_ex = int((~keep).sum())
    x, y = x[keep], y[keep]
    sigma = sigma[keep] if sigma is not None else None
    _need(x.size, len(free) + 1, "fit_compaction")

    lower = np.full(len(free), -np.inf)
    upper = np.full(len(free), np.inf)
    p0 = np.array([float(allp[p]) for p in free])
    for i, name in enumerate(free):
        if name == "phi_max":
            lower[i] = float(x.max()) * (1 + 1e-9) + 1e-12
            upper[i] = 1.5
            p0[i] = min(max(p0[i], lower[i] + 1e-3), upper[i] - 1e-6)
        elif name in ("E0", "Gamma", "kappa", "k", "alpha", "phi_J", "phi_0"):
            lower[i] = 0.0 if name != "kappa" else 1e-9

    def f(xx, *vals):
        return compaction_pressure(xx, **fixed, **dict(zip(free, vals, strict=True)))

    popt, pcov = _curve_fit(f, x, y, p0, sigma, bounds=(lower, upper))
    return _result("compaction", free, popt, pcov, x, y, nd, n_excluded=n_ex, fixed=fixed)


def _fit_break(x, y, sigma, *, basis, grid, start, names, model, what, xc_index, n_dropped):
    """Grid search over a break position with the linear coefficients solved exactly, then joint refinement.

    ``basis(x, xc)`` gives the (K, q) design matrix at a fixed break, ``start(xc, coef)`` the initial
    parameters of ``model`` (break at ``xc_index``), bounded by the grid's ends.
    """
    if np.ptp(x) == 0:
        raise ValueError(f"{what}: all x values are equal, no break can be located")
    w = _weights(sigma, x.size)
    best = None
    for xc in grid:
        coef, sse = _wls(basis(x, xc), y, w)
        if best is None or sse < best[0]:
            best = (sse, xc, coef)
    _, xc, coef = best
    p0 = np.array(start(xc, coef), dtype=np.float64)
    lo = np.full(len(names), -np.inf)
    hi = np.full(len(names), np.inf)
    lo[xc_index], hi[xc_index] = grid[0], grid[-1]
    eps = 1e-9 * max(grid[-1] - grid[0], 1e-300)
    p0[xc_index] = np.clip(p0[xc_index], grid[0] + eps, grid[-1] - eps)
    try:
        popt, pcov = _curve_fit(_MODELS[model], x, y, p0, sigma, bounds=(lo, hi))
    except RuntimeError as exc:  # refinement failed: keep the grid optimum, uncertainty unknown
        logger.warning("%s: refinement did not converge (%s); grid optimum kept", what, exc)
        popt, pcov = p0, np.full((len(names), len(names)), np.nan)
    return _result(model, names, popt, pcov, x, y, n_dropped)


def _sorted(x, y, sigma):
    o = np.argsort(x, kind="stable")
    return x[o], y[o], (sigma[o] if sigma is not None else None)


def fit_two_regime(
    x: np.ndarray,
    y: np.ndarray,
    *,
    continuous: bool = True,
    sigma: np.ndarray | None = None,
    min_per_regime: int = 3,
) -> FitResult:
    """Two straight lines with a cross-over ``x_c`` (the letter's ``C_c``; model in the module docstring).

    Parameters
    ----------
    x, y : ndarray of shape (K,)
        E.g. ``x = <C>`` and ``y = φ - φ_J`` (see `fit_crossover`).
    continuous : bool, default True
        Lines meeting at ``x_c`` (params ``x_c``, ``y_c``, ``slope_below``, ``slope_above``) or independent
        lines (params ``x_c``, ``intercept_below``, ``slope_below``, ``intercept_above``, ``slope_above``,
        model ``"two_regime_discontinuous"``).
    sigma : ndarray of shape (K,), optional
        Standard deviations of ``y``.
    min_per_regime : int, default 3
        Fewest points on each side of ``x_c`` (at least 2, or 3 when ``continuous=False``).

    Returns
    -------
    FitResult

    Raises
    ------
    ValueError
        All-NaN data, or fewer than ``2 * min_per_regime`` (and than parameters + 1) usable points.
    """
    what = "fit_two_regime"
    x, y, sigma, nd = _prepare(x, y, sigma, what=what)
    n_par = 4 if continuous else 5
    min_per_regime = max(int(min_per_regime), 2 if continuous else 3)
    _need(x.size, max(2 * min_per_regime, n_par + 1), what)
    x, y, sigma = _sorted(x, y, sigma)
    if continuous:
        lo_i, hi_i = min_per_regime - 1, x.size - min_per_regime

        def basis(xx, xc):
            d = xx - xc
            return np.stack([np.ones_like(xx), np.minimum(d, 0.0), np.maximum(d, 0.0)], axis=1)

        return _fit_break(
            x,
            y,
            sigma,
            basis=basis,
            grid=_grid(x, lo_i, hi_i),
            start=lambda xc, c: [xc, *c],
            names=("x_c", "y_c", "slope_below", "slope_above"),
            model="two_regime",
            what=what,
            xc_index=0,
            n_dropped=nd,
        )

    w = _weights(sigma, x.size)
    splits = range(min_per_regime, x.size - min_per_regime + 1)
    sse = []
    for m in splits:
        _, s1 = _wls(np.stack([np.ones(m), x[:m]], axis=1), y[:m], w[:m])
        _, s2 = _wls(np.stack([np.ones(x.size - m), x[m:]], axis=1), y[m:], w[m:])
        sse.append(s1 + s2)
    sse = np.array(sse)
    splits = np.array(list(splits))
    mids = 0.5 * (x[splits - 1] + x[splits])
    ib = int(np.argmin(sse))
    m = int(splits[ib])
    below = fit_linear(x[:m], y[:m], sigma=sigma[:m] if sigma is not None else None)
    above = fit_linear(x[m:], y[m:], sigma=sigma[m:] if sigma is not None else None)
    s2 = sse[ib] / max(x.size - n_par, 1) if sigma is None else 1.0
    accepted = mids[sse <= sse[ib] + s2]
    xc_err = max(0.5 * np.ptp(accepted), 0.5 * (x[m] - x[m - 1]))
    popt = [mids[ib], below["intercept"], below["slope"], above["intercept"], above["slope"]]
    pcov = np.zeros((5, 5))
    pcov[0, 0] = xc_err**2
    pcov[1:3, 1:3] = below.covariance
    pcov[3:5, 3:5] = above.covariance
    names = ("x_c", "intercept_below", "slope_below", "intercept_above", "slope_above")
    return _result("two_regime_discontinuous", names, popt, pcov, x, y, nd)


@dataclass(frozen=True)
class Crossover:
    """The letter's two strain regimes, split at the cross-over ``C_c``.

    Attributes
    ----------
    C_c, C_c_stderr : float
        Cross-over value of ``<C>`` (dimensionless) and its standard error.
    two_regime : FitResult
        The two-regime fit of ``φ - φ_J`` against ``<C>`` that locates ``C_c``.
    small_strain : FitResult
        Linear law ``φ - φ_J`` against ``<C>`` over the frames with ``<C> >= C_c``.
    large_strain : FitResult
        Linear law ``P`` against ``<C>`` over the frames with ``<C> < C_c`` (slope in Pa).
    """

    C_c: float
    C_c_stderr: float
    two_regime: FitResult
    small_strain: FitResult
    large_strain: FitResult


def fit_crossover(
    c_mean: np.ndarray,
    dphi: np.ndarray,
    P: np.ndarray,
    *,
    continuous: bool = True,
    min_per_regime: int = 3,
) -> Crossover:
    """Cross-over strain ``C_c`` and the linear laws on either side (letter, Fig. 4a-b).

    ``<C>`` falls linearly with ``φ - φ_J`` above ``C_c`` (small strains) and with ``P`` below it (large
    strains, where ``φ`` saturates). ``C_c`` is the break of a `fit_two_regime` of ``φ - φ_J`` against
    ``<C>``; the two linear laws are then fitted (`fit_linear`) on their side of it.

    Parameters
    ----------
    c_mean : ndarray of shape (K,)
        Mean von Mises measure over the soft particles of each frame.
    dphi : ndarray of shape (K,)
        ``φ - φ_J``.
    P : ndarray of shape (K,)
        Stress, Pa.
    continuous, min_per_regime
        Passed to `fit_two_regime`.

    Returns
    -------
    Crossover

    Raises
    ------
    ValueError
        As the fits it runs (too few points on a side, all-NaN data).
    """
    c = np.asarray(c_mean, dtype=np.float64).ravel()
    two = fit_two_regime(c, dphi, continuous=continuous, min_per_regime=min_per_regime)
    cc = two["x_c"]
    small, large = c >= cc, c < cc  # NaN frames in neither
    small_fit = fit_linear(c[small], np.asarray(dphi, dtype=np.float64).ravel()[small])
    large_fit = fit_linear(c[large], np.asarray(P, dtype=np.float64).ravel()[large])
    return Crossover(cc, two.stderr["x_c"], two, small_fit, large_fit)


def fit_linear_regime_end(
    x: np.ndarray, y: np.ndarray, *, sigma: np.ndarray | None = None, min_per_regime: int = 3
) -> FitResult:
    """A linear law and where it ends (the letter's σ_C against φ - φ_J and its cut-off, Fig. 4c).

    Model ``y = intercept + slope x`` up to ``x_end``, continued with ``slope_after`` beyond it (a continuous
    two-regime model whose first branch is the linear regime). ``x_end`` is found by the grid search and
    joint refinement of `fit_two_regime`.

    Parameters
    ----------
    x, y : ndarray of shape (K,)
    sigma : ndarray of shape (K,), optional
        Standard deviations of ``y``.
    min_per_regime : int, default 3
        Fewest points on each side of ``x_end`` (at least 2).

    Returns
    -------
    FitResult
        ``model="linear_regime_end"``, params ``intercept``, ``slope``, ``x_end``, ``slope_after``.

    Raises
    ------
    ValueError
        All-NaN data or fewer than ``max(2 * min_per_regime, 5)`` usable points.
    """
    what = "fit_linear_regime_end"
    x, y, sigma, nd = _prepare(x, y, sigma, what=what)
    min_per_regime = max(int(min_per_regime), 2)
    _need(x.size, max(2 * min_per_regime, 5), what)
    x, y, sigma = _sorted(x, y, sigma)
    lo_i, hi_i = min_per_regime - 1, x.size - min_per_regime

    def basis(xx, xe):
        return np.stack([np.ones_like(xx), xx, np.maximum(xx - xe, 0.0)], axis=1)

    # at a fixed break the coefficients are (intercept, slope, slope_after - slope)
    return _fit_break(
        x,
        y,
        sigma,
        basis=basis,
        grid=_grid(x, lo_i, hi_i),
        start=lambda xe, c: [c[0], c[1], xe, c[1] + c[2]],
        names=("intercept", "slope", "x_end", "slope_after"),
        model="linear_regime_end",
        what=what,
        xc_index=2,
        n_dropped=nd,
    )


def fit_saturation(
    x: np.ndarray, y: np.ndarray, *, sigma: np.ndarray | None = None, min_below: int = 2
) -> FitResult:
    """Linear rise up to a saturation point, then a plateau (a slope against κ, letter Figs. 3-4 insets).

    Model ``y = plateau + slope (min(x, x_s) - x_s)``: continuous, piecewise linear, flat beyond ``x_s``.

    Parameters
    ----------
    x, y : ndarray of shape (K,)
        E.g. ``x = κ`` and ``y`` the slope of a linear law per κ.
    sigma : ndarray of shape (K,), optional
        Standard deviations of ``y`` (e.g. the slopes' stderr).
    min_below : int, default 2
        Fewest points below ``x_s``.

    Returns
    -------
    FitResult
        ``model="saturation"``, params ``slope``, ``x_s``, ``plateau``.

    Raises
    ------
    ValueError
        All-NaN data or fewer than 4 usable points.
    """
    what = "fit_saturation"
    x, y, sigma, nd = _prepare(x, y, sigma, what=what)
    _need(x.size, max(4, min_below + 1), what)
    x, y, sigma = _sorted(x, y, sigma)
    lo_i, hi_i = max(min_below, 2) - 1, x.size - 1

    def basis(xx, xs):
        return np.stack([np.ones_like(xx), np.minimum(xx, xs) - xs], axis=1)

    return _fit_break(
        x,
        y,
        sigma,
        basis=basis,
        grid=_grid(x, lo_i, hi_i),
        start=lambda xs, c: [c[1], xs, c[0]],
        names=("slope", "x_s", "plateau"),
        model="saturation",
        what=what,
        xc_index=1,
        n_dropped=nd,
    )
