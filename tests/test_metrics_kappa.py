"""Several runs, one per κ: the per-κ and joint fits recover the laws the synthetic runs were made with, the
saturation point of a κ series is found, fits that cannot be made say why, truth comparison."""

from __future__ import annotations

import numpy as np
import pytest

from metrics import fit_saturation
from metrics import kappa as mk
from tests import kappa_runs as kr

SEEDS = [0, 1, 2]


@pytest.fixture(scope="module", params=SEEDS)
def comparison(request):
    sums = {k: kr.summary(k, seed=request.param) for k in kr.KAPPAS}
    return mk.fit_runs(sums, jamming_pressure=kr.THRESHOLD, laws=kr.LAWS)


def test_joint_fits_recover_the_collapse(comparison):
    # stated tolerances: k within 0.3 (6 %), alpha within 0.03; C_c within 2e-5; sigma_C slope within 3 %
    p = comparison.power_law
    assert abs(p["k"] - kr.K) <= 0.3 and abs(p["alpha"] - kr.ALPHA) <= 0.03, p.params
    assert 0 < p.stderr["k"] < 0.3 and 0 < p.stderr["alpha"] < 0.03
    assert p.n_points == sum(int(r.after.sum()) for r in comparison.runs.values())  # every run's frames
    c = comparison.crossover
    assert abs(c.C_c - kr.C_C) <= 2e-5 and 0 < c.C_c_stderr < 2e-5
    v = comparison.vm_std_linear
    assert v["slope"] == pytest.approx(kr.VM_STD_SLOPE, rel=0.03)
    assert not comparison.reasons


def test_per_kappa_fits_recover_each_run(comparison):
    assert list(comparison.runs) == sorted(kr.KAPPAS)
    for kappa, rf in comparison.runs.items():
        assert not rf.reasons, (kappa, rf.reasons)
        q = rf.quantities()
        # the jamming frame is the first above the threshold, JAM_OFFSET above the chosen phi_J
        assert q["phi_J"][0] == pytest.approx(kr.PHI_J + kr.JAM_OFFSET, abs=1e-12)
        assert q["Z_J"][0] == pytest.approx(kr.Z_J, abs=1e-12)
        # stated: phi_max within 0.004, slopes within 1 %, C_c within 5e-5, small-strain slope within 1 %,
        # sigma_C slope within 5 %, its cut-off within 0.003
        assert abs(q["phi_max"][0] - kr.phi_max(kappa)) <= 0.004, (kappa, q["phi_max"])
        assert q["asphericity_slope"][0] == pytest.approx(kr.rise(kappa, kr.A_PLATEAU), rel=0.01)
        assert q["contact_length_slope"][0] == pytest.approx(kr.rise(kappa, kr.L_PLATEAU), rel=0.01)
        assert abs(q["C_c"][0] - kr.C_C) <= 5e-5
        assert q["small_strain_slope"][0] == pytest.approx(kr.SMALL_SLOPE, rel=0.01)
        assert q["vm_std_slope"][0] == pytest.approx(kr.VM_STD_SLOPE, rel=0.05)
        assert abs(q["vm_std_cutoff"][0] - kr.cutoff(kappa)) <= 0.003
        # eq. (1) was fitted with the joint k, the run's own phi_J and Z_J
        assert rf.compaction.fixed["k"] == comparison.power_law["k"]
        assert rf.compaction.fixed["phi_0"] == q["phi_J"][0] and rf.compaction.fixed["Z_0"] == q["Z_J"][0]


def test_saturation_points_of_the_kappa_series(comparison):
    for name, plateau in (
        ("asphericity_slope", kr.A_PLATEAU),
        ("contact_length_slope", kr.L_PLATEAU),
        ("vm_std_cutoff", kr.cutoff(1.0)),
    ):
        ser = comparison.series[name]
        np.testing.assert_array_equal(ser.kappa, sorted(kr.KAPPAS))
        sat = ser.saturation
        assert abs(sat["x_s"] - kr.KAPPA_S) <= 0.1, (name, sat.params)  # the tolerance
        assert sat["plateau"] == pytest.approx(plateau, rel=0.03), name


@pytest.mark.parametrize("x_s", [0.55, 0.75, 0.8])
@pytest.mark.parametrize("seed", SEEDS)
def test_saturation_point_within_0_1(x_s, seed):
    """A slope against κ rising linearly to a plateau, with 4 % noise, its saturation between data points."""
    rng = np.random.default_rng(seed)
    k = np.round(np.arange(0.2, 1.01, 0.1), 2)
    plateau = 5e-7
    slope = plateau * np.minimum(k, x_s) / x_s
    err = 0.04 * plateau * np.ones(k.size)
    fit = fit_saturation(k, slope + err * rng.standard_normal(k.size), sigma=err)
    assert abs(fit["x_s"] - x_s) <= 0.1, fit.params
    assert fit["plateau"] == pytest.approx(plateau, rel=0.1)


def test_fits_that_cannot_be_made_say_why():
    s = kr.summary(0.5)
    no_force = dict(s, P=np.full(s["P"].size, np.nan))
    rf = mk.fit_run(no_force, kappa=0.5, jamming_pressure=kr.THRESHOLD)
    assert rf.jamming is None and "never jams" in rf.reasons["jamming"]
    assert all("jamming" in rf.reasons[n] for n in ("coordination", "compaction", "crossover", "vm_std"))
    assert all(np.isnan(v) and np.isnan(e) for v, e in rf.quantities().values())
    assert rf.reason("phi_max") == rf.reasons["compaction"]
    # kappa = 0: no soft grain, so no eq. (1), no asphericity, no strain
    rigid = dict(
        s,
        asphericity_soft=np.full(s["P"].size, np.nan),
        vm_mean_soft=np.full(s["P"].size, np.nan),
        vm_std_soft=np.full(s["P"].size, np.nan),
    )
    c = mk.fit_runs({0.0: rigid, 1.0: kr.summary(1.0)}, jamming_pressure=kr.THRESHOLD, laws=kr.LAWS)
    r0 = c.runs[0.0]
    assert "kappa must be positive" in r0.reasons["compaction"]
    assert "no finite data" in r0.reasons["asphericity"] and r0.coordination is not None
    assert c.runs[1.0].compaction is not None and not c.runs[1.0].reasons
    ser = c.series["asphericity_slope"]
    assert ser.saturation is None and "at least 4" in ser.reason and list(ser.missing) == [0.0]
    # the table names every fit not made
    rows = [r for r in c.rows() if r["scope"] == "run" and r["kappa"] == 0.0 and r["quantity"] == "phi_max"]
    assert rows[0]["reason"] == r0.reasons["compaction"] and np.isnan(rows[0]["value"])
    with pytest.raises(KeyError, match="vm_std_soft"):
        mk.fit_run({k: v for k, v in s.items() if k != "vm_std_soft"}, kappa=0.5)
    with pytest.raises(ValueError, match="no entry for kappa=1"):
        mk.fit_runs({0.5: s, 1.0: s}, jamming_pressure={0.5: 5.0})


def test_compare_fits_against_truth():
    truth = mk.fit_run(kr.summary(0.6, noise=0.01), kappa=0.6, jamming_pressure=kr.THRESHOLD, laws=kr.LAWS)
    measured = mk.fit_run(kr.summary(0.6, seed=4), kappa=0.6, jamming_pressure=kr.THRESHOLD, laws=kr.LAWS)
    rows = {a.quantity: a for a in mk.compare_fits(measured, truth, n_sigma=5.0)}
    kw = {"kappa": 0.6, "jamming_pressure": kr.THRESHOLD, "laws": kr.LAWS, "n_sigma": 5.0}
    assert mk.compare_summaries(kr.summary(0.6, seed=4), kr.summary(0.6, noise=0.01), **kw) == list(
        rows.values()
    )
    assert list(rows) == list(mk.QUANTITIES)
    for q in (
        "phi_max",
        "asphericity_slope",
        "contact_length_slope",
        "C_c",
        "vm_std_slope",
        "vm_std_cutoff",
        "k",
    ):
        assert rows[q].agree, rows[q]
    assert rows["phi_J"].n_sigma == 0.0 and rows["phi_J"].agree
    # a measurement whose asphericity slope is 20 % off disagrees, and says by how much
    off = kr.summary(0.6, seed=4)
    off["asphericity_soft"] = 1.001 + 1.2 * (off["asphericity_soft"] - 1.001)
    bad = mk.fit_run(off, kappa=0.6, jamming_pressure=kr.THRESHOLD, laws=kr.LAWS)
    a = {x.quantity: x for x in mk.compare_fits(bad, truth)}["asphericity_slope"]
    assert a.agree is False and a.n_sigma > 10
    # a quantity one side could not fit: no verdict, and the reason
    none = mk.fit_run(
        dict(kr.summary(0.6), vm_std_soft=np.full(33, np.nan)), kappa=0.6, jamming_pressure=kr.THRESHOLD
    )
    v = {x.quantity: x for x in mk.compare_fits(none, truth)}["vm_std_cutoff"]
    assert v.agree is None and "measured: fit_linear_regime_end" in v.reason


def test_z_j_uncertainty_holds_the_scatter_of_one_frames_count():
    """Z_J is one frame's Z: its standard error holds the scatter of Z about the power law (0.02 here), also
    when Z did not change from the frame before jamming (the frame spacing alone then gave 0)."""
    s = kr.summary(0.6, seed=5)
    s["Z"][1] = s["Z"][2]  # the frame before jamming has the jamming frame's Z
    rf = mk.fit_run(s, kappa=0.6, jamming_pressure=kr.THRESHOLD, laws=kr.LAWS)
    e = rf.quantities()["Z_J"][1]
    assert rf.coordination is not None
    assert e == pytest.approx(0.02, rel=0.35)
    n = rf.coordination.n_points
    assert e == pytest.approx(rf.coordination.residual * np.sqrt(n / (n - 2)), rel=1e-12)
    # with a step at jamming, both: the step over sqrt(12), and the scatter
    s2 = kr.summary(0.6, seed=5)
    rf2 = mk.fit_run(s2, kappa=0.6, jamming_pressure=kr.THRESHOLD, laws=kr.LAWS)
    step = abs(s2["Z"][2] - s2["Z"][1]) / np.sqrt(12.0)
    assert rf2.quantities()["Z_J"][1] == pytest.approx(np.hypot(step, rf2.coordination.residual * np.sqrt(
        rf2.coordination.n_points / (rf2.coordination.n_points - 2))), rel=1e-12)
