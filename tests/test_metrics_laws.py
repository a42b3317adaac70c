"""The letter's laws: equation (1) by hand, each fit on noisy synthetic data, and refusals."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from metrics import (
    COMPACTION_PARAMETERS,
    compaction_pressure,
    effective_modulus,
    fit_compaction,
    fit_crossover,
    fit_linear,
    fit_linear_regime_end,
    fit_power_law,
    fit_saturation,
    fit_two_regime,
)

SEEDS = [0, 1, 2]

LETTER = dict(
    E0=0.45e6, nu=0.5, kappa=0.5, Gamma=2.0, mu_M=0.25, phi_max=0.95, phi_0=0.80, Z_0=3.8, k=4.8, alpha=0.7
)


def within(fit, name, true, tol, n_sigma=4.0):
    """|estimate - truth| <= tol (stated per test) and consistent with the reported stderr."""
    est, err = fit.params[name], fit.stderr[name]
    assert abs(est - true) <= tol, (name, est, true, tol)
    assert np.isfinite(err) and err > 0
    assert abs(est - true) <= n_sigma * err + 1e-12 * abs(true), (name, est, true, err)


# ------------------------------------------------------------------------------------------------ eq. (1)


def test_equation_1_at_three_points_by_hand():
    # E* = E0 / (2 kappa (1 - nu^2)) = 0.45e6 / (2 * 0.5 * 0.75) = 600000 Pa
    assert effective_modulus(0.45e6, 0.5, 0.5) == pytest.approx(600000.0, rel=1e-15)
    # prefactor E* / (4 Gamma) (1 + mu_M) (phi_max - phi_J) / phi_J, with phi_J = phi_0 = 0.80:
    #   600000 / 8 = 75000;  * 1.25 = 93750;  * 0.15 / 0.80 = 0.1875  ->  17578.125 Pa
    # phi = 0.85: (0.05)^0.7 = 0.1228228026;  Z = 3.8 + 4.8 * 0.1228228026 = 4.3895494525
    #             ln((0.95 - 0.80) / (0.95 - 0.85)) = ln(1.5) = 0.4054651081
    #             P = 17578.125 * 4.3895494525 * 0.85 * 0.4054651081 = 26592.85146 Pa
    # phi = 0.90: (0.10)^0.7 = 0.1995262315;  Z = 4.7577259112;  ln(3) = 1.0986122887
    #             P = 17578.125 * 4.7577259112 * 0.90 * 1.0986122887 = 82691.13053 Pa
    # phi = 0.94: (0.14)^0.7 = 0.2525164208;  Z = 5.0120788199;  ln(15) = 2.7080502011
    #             P = 17578.125 * 5.0120788199 * 0.94 * 2.7080502011 = 224271.97370 Pa
    want = np.array([26592.85146, 82691.13053, 224271.97370])
    got = compaction_pressure(np.array([0.85, 0.90, 0.94]), **LETTER)
    np.testing.assert_allclose(got, want, rtol=1e-9)
    # phi_J defaults to phi_0; passing it explicitly changes nothing, and P vanishes at phi_0
    np.testing.assert_allclose(compaction_pressure(0.90, **LETTER, phi_J=0.80), want[1], rtol=1e-9)
    assert compaction_pressure(0.80, **LETTER) == 0.0
    # outside the domain phi_J <= phi < phi_max: NaN, not a number that looks like a pressure
    assert np.all(np.isnan(compaction_pressure(np.array([0.79, 0.95, 0.97]), **LETTER)))


def test_equation_1_scales_as_the_letter_writes_it():
    """Properties of eq. (1) that do not depend on how it is evaluated: P is proportional to E0 (1 + mu_M),
    inversely proportional to Gamma and to kappa (through E* = E0 / (2 kappa (1 - nu^2))), grows with phi and
    diverges logarithmically at phi_max: P / ln((phi_max - phi_0) / (phi_max - phi)) tends to a constant."""
    phi = np.array([0.82, 0.88, 0.93])
    base = compaction_pressure(phi, **LETTER)
    for name, factor, power in (("E0", 3.0, 1), ("Gamma", 2.5, -1), ("kappa", 0.4, -1)):
        other = compaction_pressure(phi, **{**LETTER, name: LETTER[name] * factor})
        np.testing.assert_allclose(other, base * factor**power, rtol=1e-12, err_msg=name)
    more = compaction_pressure(phi, **{**LETTER, "mu_M": 0.5})
    np.testing.assert_allclose(more, base * 1.5 / 1.25, rtol=1e-12)
    assert np.all(np.diff(compaction_pressure(np.linspace(0.801, 0.949, 50), **LETTER)) > 0)
    near = LETTER["phi_max"] - np.array([1e-6, 1e-9])
    log = np.log((LETTER["phi_max"] - LETTER["phi_0"]) / (LETTER["phi_max"] - near))
    ratio = compaction_pressure(near, **LETTER) / log
    assert ratio[1] == pytest.approx(ratio[0], rel=1e-5)


# ------------------------------------------------------------------------------------------------ fits


@pytest.mark.parametrize("seed", SEEDS)
def test_power_law_fit_recovers_k_and_alpha(seed):
    rng = np.random.default_rng(seed)
    dphi = np.linspace(0.005, 0.15, 40)
    dz = 4.8 * dphi**0.7 + rng.normal(0.0, 0.03, dphi.size)
    # points at and below jamming are excluded, NaN points dropped; both counted
    dphi = np.concatenate([dphi, [-0.01, 0.0, np.nan]])
    dz = np.concatenate([dz, [0.0, 0.0, 1.0]])
    fit = fit_power_law(dphi, dz)
    within(fit, "k", 4.8, 0.5)  # stated tolerance: k within 0.5 (10 %), alpha within 0.04
    within(fit, "alpha", 0.7, 0.04)
    assert (fit.n_points, fit.n_dropped, fit.n_excluded) == (40, 1, 2)
    assert fit.residual == pytest.approx(0.03, rel=0.4)  # rms of the residuals estimates the noise
    np.testing.assert_allclose(fit.predict(0.1), fit["k"] * 0.1 ** fit["alpha"])


@pytest.mark.parametrize("seed", SEEDS)
def test_linear_fit_recovers_slope_and_intercept(seed):
    rng = np.random.default_rng(seed)
    P = np.linspace(0.0, 60e3, 25)  # Pa
    a = 1.001 + 5e-7 * P + rng.normal(0.0, 5e-4, P.size)  # <a> against P, the letter's slope
    fit = fit_linear(P, a)
    within(fit, "slope", 5e-7, 5e-8)  # stated: slope within 10 %, intercept within 1e-3
    within(fit, "intercept", 1.001, 1e-3)
    # against numpy's least squares
    np.testing.assert_allclose([fit["slope"], fit["intercept"]], np.polyfit(P, a, 1), rtol=1e-7)


@pytest.mark.parametrize("seed", SEEDS)
def test_compaction_fit_recovers_phi_max(seed):
    rng = np.random.default_rng(seed)
    true = dict(LETTER, kappa=0.6, phi_max=0.93)
    phi = np.linspace(0.80, 0.92, 30)
    P = compaction_pressure(phi, **true) * (1.0 + rng.normal(0.0, 0.03, phi.size))
    P[0] = 0.0  # exactly at jamming
    guess = dict(true, phi_max=0.97)
    fit = fit_compaction(phi, P, params=guess, sigma=0.03 * np.maximum(P, 100.0))
    within(fit, "phi_max", 0.93, 0.003)  # stated: phi_max within 0.003
    assert fit.fixed["kappa"] == 0.6 and "phi_max" not in fit.fixed
    np.testing.assert_allclose(
        fit.predict(0.9), compaction_pressure(0.9, **dict(true, phi_max=fit["phi_max"]))
    )


def crossover_data(rng, *, jump=0.0, n=40):
    """<C> from 1 to 0.975; phi - phi_J linear in <C> above C_c = 0.991, slower below; P linear below."""
    c = np.linspace(1.0, 0.975, n)
    dphi = np.where(c >= 0.991, -5.4 * (c - 1.0), -5.4 * (0.991 - 1.0) + jump - 1.5 * (c - 0.991))
    P = np.where(c < 0.991, 1e3 + 2.2e6 * (0.991 - c), 0.0)
    return c, dphi + rng.normal(0.0, 5e-4, n), P + rng.normal(0.0, 200.0, n)


@pytest.mark.parametrize("seed", SEEDS)
def test_two_regime_fit_finds_the_crossover(seed):
    rng = np.random.default_rng(seed)
    c, dphi, _ = crossover_data(rng)
    fit = fit_two_regime(c, dphi)
    within(fit, "x_c", 0.991, 5e-4)  # stated: C_c within 5e-4, slopes within 7 %
    within(fit, "slope_above", -5.4, 0.38)
    within(fit, "slope_below", -1.5, 0.105)
    # discontinuous lines: a jump of 0.005 at the cross-over
    c, dphi, _ = crossover_data(rng, jump=0.005)
    fd = fit_two_regime(c, dphi, continuous=False)
    within(fd, "x_c", 0.991, 1e-3)  # stated: within one data spacing (6.4e-4) plus its half
    within(fd, "slope_above", -5.4, 0.38)
    within(fd, "slope_below", -1.5, 0.105)
    jump = fd["intercept_below"] - fd["intercept_above"] + (fd["slope_below"] - fd["slope_above"]) * 0.991
    assert jump == pytest.approx(0.005, abs=1e-3)
    assert fd.predict(fd["x_c"] - 1e-9) - fd.predict(fd["x_c"] + 1e-9) > 0.002


@pytest.mark.parametrize("seed", SEEDS)
def test_crossover_and_its_two_linear_laws(seed):
    rng = np.random.default_rng(seed)
    c, dphi, P = crossover_data(rng)
    cr = fit_crossover(c, dphi, P)
    assert abs(cr.C_c - 0.991) <= 5e-4 and 0 < cr.C_c_stderr < 5e-4
    # stated: slopes within 7 % (no stderr check: a frame put on the wrong side of C_c biases the laws
    # beyond their own stderr, which does not include the uncertainty of C_c)
    assert cr.small_strain["slope"] == pytest.approx(-5.4, rel=0.07)
    assert cr.large_strain["slope"] == pytest.approx(-2.2e6, rel=0.07)
    assert cr.small_strain.n_points + cr.large_strain.n_points == c.size


@pytest.mark.parametrize("seed", SEEDS)
def test_end_of_the_linear_regime(seed):
    rng = np.random.default_rng(seed)
    x = np.linspace(0.0, 0.12, 30)  # phi - phi_J
    y = np.where(x <= 0.06, 1e-3 + 0.04 * x, 1e-3 + 0.04 * 0.06 + 0.12 * (x - 0.06))  # sigma_C
    y = y + rng.normal(0.0, 1e-4, x.size)
    fit = fit_linear_regime_end(x, y)
    within(fit, "x_end", 0.06, 0.005)  # stated: cut-off within 0.005, slopes within 12.5 %
    within(fit, "slope", 0.04, 0.005)
    within(fit, "slope_after", 0.12, 0.015)


@pytest.mark.parametrize("seed", SEEDS)
def test_slope_against_kappa_with_saturation(seed):
    rng = np.random.default_rng(seed)
    kappa = np.linspace(0.2, 1.0, 9)
    slope = 5e-7 + 6e-7 * (np.minimum(kappa, 0.8) - 0.8) + rng.normal(0.0, 1.5e-8, kappa.size)
    fit = fit_saturation(kappa, slope, sigma=np.full(kappa.size, 1.5e-8))
    within(fit, "x_s", 0.8, 0.06)  # stated: saturation point within 0.06, plateau within 5 %
    within(fit, "plateau", 5e-7, 2.5e-8)
    within(fit, "slope", 6e-7, 0.9e-7)
    assert fit.predict(0.95) == pytest.approx(fit["plateau"])


# ------------------------------------------------------------------------------------------------ refusals

FITS = {
    "linear": (fit_linear, 3),
    "power_law": (fit_power_law, 3),
    "two_regime": (fit_two_regime, 6),
    "linear_regime_end": (fit_linear_regime_end, 6),
    "saturation": (fit_saturation, 4),
    "compaction": (lambda x, y: fit_compaction(0.8 + x, y, params=LETTER), 2),
}


@pytest.mark.parametrize("name", list(FITS))
def test_fits_refuse_too_few_points_and_all_nan(name):
    fit, n_min = FITS[name]
    x = np.linspace(0.01, 0.1, n_min - 1)
    y = 1.0 + x
    with pytest.raises(ValueError, match="at least"):
        fit(x, y)
    with pytest.raises(ValueError, match="NaN"):
        fit(np.full(20, np.nan), np.full(20, np.nan))
    with pytest.raises(ValueError):
        fit(np.zeros(0), np.zeros(0))
    # enough points, but NaN ones do not count towards the minimum
    xs = np.concatenate([x, [np.nan, 0.05]])
    ys = np.concatenate([y, [1.0, np.nan]])
    with pytest.raises(ValueError, match="at least"):
        fit(xs, ys)


def test_breaks_need_distinct_x():
    for fit in (fit_two_regime, fit_linear_regime_end, fit_saturation, fit_linear):
        with pytest.raises(ValueError, match="equal"):
            fit(np.ones(12), np.arange(12.0))


def test_nan_points_are_dropped_counted_and_do_not_change_the_fit():
    rng = np.random.default_rng(4)
    x = np.linspace(0.0, 1.0, 20)
    y = 2.0 - 3.0 * x + rng.normal(0.0, 0.01, 20)
    clean = fit_linear(x, y)
    xn, yn = np.append(x, [np.nan, 0.5, np.inf]), np.append(y, [1.0, np.nan, 2.0])
    dirty = fit_linear(xn, yn)
    assert (dirty.n_dropped, dirty.n_points) == (3, 20)
    assert dirty.params == pytest.approx(clean.params, rel=1e-12)
    with pytest.raises(dataclasses.FrozenInstanceError):
        dirty.residual = 0.0


def test_compaction_fit_validates_parameter_names():
    assert set(LETTER) | {"phi_J"} == set(COMPACTION_PARAMETERS)
    phi = np.linspace(0.8, 0.9, 10)
    with pytest.raises(ValueError, match="missing"):
        fit_compaction(phi, phi, params={k: v for k, v in LETTER.items() if k != "Gamma"})
    with pytest.raises(ValueError, match="unknown"):
        fit_compaction(phi, phi, params=LETTER, free=("phimax",))


def test_power_law_refuses_points_that_do_not_determine_it():
    """Z - Z_J that only scatters (the truth of a 24-grain, 10-step demo: 0, 1/12, 1/12, 0, -1/6, 1/6, 1/3
    over a decade of φ - φ_J) or jumps at the last point is no power law: not fitted, with the reason,
    rather than α = 8 and k = 4e13 with a covariance of 1e-16; a clean law still fits."""
    dphi = np.array([0.0025, 0.005, 0.0074, 0.0098, 0.0124, 0.0161, 0.0186])
    with pytest.raises(ValueError, match="not determined|a step"):
        fit_power_law(dphi, np.array([0.0, 1, 1, 0, -2, 2, 4]) / 12.0)
    with pytest.raises(ValueError, match="not determined|a step"):
        fit_power_law(dphi, np.array([0, 0, 0, 0, 0, 0, 0.5]) + 1e-3 * np.arange(7))
    fit = fit_power_law(dphi, 4.8 * dphi**0.7)
    assert fit["alpha"] == pytest.approx(0.7, rel=1e-6)
