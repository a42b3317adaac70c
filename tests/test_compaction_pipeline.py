"""The particle pipeline on a small simulated compaction, against its exact truth (issue 10).

A row of four grains (two soft, two rigid: `tests.test_compaction.ROW`, cached per session) rendered at
4 px/mm and run through ``dic-run --particles`` with the demo's configuration: the packing fraction, the soft
grains' asphericity and the contacts of every frame past step 0 against the simulation's; and at 10 px/mm, its
first and last steps only: the displacements at every DIC point against the finite-element map. The figures are those
`bench/bench_compaction_pipeline.py` measures on random packings; here they fail when segmentation (contours at
the frame's threshold: φ off by 3e-3) or the contact rule (a tolerance of px: contacts where grains only touch,
lengths of tens of px) regress.
"""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.demo import nearest
from pipeline.mechanical import compare_with_compaction_truth, write_inputs
from pipeline.run import run_particles
from pipeline.store import Store
from synthetic.compaction import ExperimentSpec, simulate
from tests.test_compaction import ROW

PX_PER_MM = 4.0


def _run(d, exp, px_per_mm, steps=None):
    """The demo's pipeline on ``exp`` rendered at ``px_per_mm`` (the piston ``steps`` framed, default all)."""
    layout = exp.layout(px_per_mm=px_per_mm)
    paths, force, cfg = write_inputs(exp, layout, d, steps=steps)
    out = d / "run.h5"
    run_particles(paths, out, config=cfg, force=force, progress=False)
    return out, layout


@pytest.fixture(scope="module")
def row_experiment(tmp_path_factory):
    return simulate(ExperimentSpec(**ROW), cache_dir=tmp_path_factory.mktemp("compaction-cache"))


@pytest.fixture(scope="module")
def compared(tmp_path_factory, row_experiment):
    d, exp = tmp_path_factory.mktemp("compaction-pipeline"), row_experiment
    out, layout = _run(d, exp, PX_PER_MM)
    with Store(out) as store:
        match = nearest(store.centroids(), layout.to_px(exp.reference_centers_mm))
        found = {k: {tuple(sorted((int(match[a]), int(match[b])))) for a, b in store.contacts(k)["pairs"]}
                 for k in store.complete_frames()}
        last = store.complete_frames()[-1]
        seen = {"soft": [], "rigid": []}
        for i in range(store.n_particles):
            t = store.fields(last, i, (), optional=("edge_offset",))["edge_offset"]  # None: not measured
            seen[store.kinds()[i]].append(0.0 if t is None else np.isfinite(t).mean())
    return exp, found, compare_with_compaction_truth(out, exp, layout), seen


def test_packing_fraction_and_asphericity_match_the_truth(compared):
    *_, res, seen = compared
    rows = [r for r in res["frames"] if r["frame"] > 0]
    assert rows
    dphi = max(abs(r["phi"] - r["phi_true"]) for r in rows)
    da = max(abs(r["asphericity_soft"] - r["asphericity_soft_true"]) for r in rows)
    assert dphi <= 1.2e-3, dphi  # 1.8e-3 with the contours at the frame's threshold
    # 2.7e-4 with the soft grains' shapes at their visible edges (tracking.edges); 7.7e-4 from the field's
    # boundaries alone; 2e-3 with the contours at the frame's threshold
    assert da <= 6e-4, da
    # the edges are seen all round a soft grain but where its neighbours hide them; never for a rigid one
    assert 0.5 < min(seen["soft"]) and max(seen["soft"]) < 1.0 and max(seen["rigid"]) == 0.0, seen


def test_the_spread_of_the_strain_reaches_the_whole_grains_through_the_contact_zones(compared):
    """σ𝒞 of the soft grains, three ways: measured, exact over the whole grains, and exact at the run's points
    (weighted as the run weighs them). Pressed grains strain most within a millimetre of their contacts, where
    no point of a 4 px/mm run lies: the exact spread at the points is a third below the whole grains'. The
    measured one adds each contact's Hertz field where the points do not reach (`metrics.hertz`,
    `metrics.contact_zones`, each point reading the zones' strain through its strain window): it follows the
    whole grains' (16, 13, 9 and 4 % above them in frames 4-7, the measurement's noise, 1.6e-3 on unloaded
    frames, adding in quadrature; 8.1e-3 for 7.8e-3 in the last frame; without the zones it followed the
    points': 4.9e-3)."""
    *_, res, _ = compared
    loaded = [r for r in res["frames"] if r["vm_std_soft_true"] > 1e-3]
    assert len(loaded) >= 3 and sum(r["vm_std_soft_true_at_points"] > 2e-3 for r in loaded) >= 3, res["frames"]
    for r in loaded:
        at, whole, got = r["vm_std_soft_true_at_points"], r["vm_std_soft_true"], r["vm_std_soft"]
        assert 0.0 < at < 0.8 * whole, (r["frame"], at, whole)
        if at > 2e-3:  # below, the measurement's own noise (1.6e-3 on unloaded frames) is most of what it sees
            assert abs(got - whole) < min(0.2 * whole, 0.5 * abs(got - at)), (r["frame"], got, at, whole)


def test_contacts_are_the_loaded_ones_and_their_lengths_those_of_the_truth(compared):
    exp, found, res, _ = compared
    soft = np.array([k == "soft" for k in exp.kinds])
    wrong, n_true = [], 0
    for k in range(1, exp.n_frames):
        true = {tuple(int(g) for g in p) for p in exp.contacts(k).pairs}
        n_true += len(true)
        # a rigid pair carries its force through a point: its Hertz width (a tenth of a px) and indentation are
        # far below the boundary error, so no image tells it from two rigid grains that merely touch
        wrong += [(k, p) for p in true ^ found[k] if soft[list(p)].any()]
    assert n_true >= 10
    # 9 with a tolerance of 2 px (every touching pair before jamming); today 2: a soft pair in each of frames 1
    # and 2 whose boundaries touch before the truth's first force (no image tells zero force from a light one)
    assert len(wrong) <= 2, wrong
    errs = [r["contact_length_rel_err"] for r in res["frames"] if r["frame"] > 0]
    loaded = [e for e in errs if np.isfinite(e)]
    assert len(loaded) >= 4
    # the median relative error of the lengths in the last frame (1.25 with a tolerance of 2 px): the median of
    # three, a rigid pair (measured 0: its Hertz width is a tenth of a px), the soft-rigid one (7 % short) and
    # the soft-soft one, long by 19 % on the machine this was written on and by 31 % on another (AMD EPYC,
    # numpy 2.4.6, scipy 1.17.1; where the two runs part was not traced), the soft-soft lengthening of issue
    # 10 (the field's boundaries do not flatten at a contact)
    assert loaded[-1] <= 0.36, errs
    assert np.median(loaded) <= 1.0, errs


def test_displacements_at_10_px_per_mm_follow_the_contacts(tmp_path_factory, row_experiment):
    d, exp = tmp_path_factory.mktemp("compaction-pipeline-10"), row_experiment
    steps = [0, exp.n_frames - 1]  # the reference and the most loaded step: the largest strain gradients
    out, layout = _run(d, exp, 10.0, steps=steps)
    (row,) = [r for r in compare_with_compaction_truth(out, exp, layout, steps=steps)["frames"] if r["frame"] > 0]
    # the bound; 0.091 px with subsets of 5.25 mm (53 px, whose affine shape cannot follow the
    # gradients near the contacts), 0.039 with the demo's 21 px (pipeline.mechanical.DEMO_SUBSET_MAX_PX)
    assert row["disp_rms"] <= 0.05, row["disp_rms"]
    assert abs(row["phi"] - row["phi_true"]) <= 1e-3, row
    # 2e-4 with 53 px subsets, 1.6-2.0e-3 with 21 px from the field's boundaries (noisier points make a rougher
    # boundary); 1.8e-4 with the soft grains' shapes at their visible edges (tracking.edges)
    assert abs(row["asphericity_soft"] - row["asphericity_soft_true"]) <= 1e-3, row
