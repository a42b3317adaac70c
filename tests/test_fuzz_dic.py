"""Our own fuzzing of the DIC core (issue 14): seeded random inputs to dic.correlate and
dic.correlate_sequence (shapes, dtypes, NaN and inf blocks, constant and pure-noise images, masks, tiny and
huge values, points on the border, odd settings, starts), each outcome a clear ValueError/TypeError or a
result that keeps the invariants of tests/_fuzz.py. ``python bench/fuzz_dic.py --cases N`` runs more."""

from __future__ import annotations

import collections

import pytest

from tests._fuzz import KINDS, run_case

CASES = 240


def test_fuzz_dic():
    failures, seen = [], collections.Counter()
    for seed in range(CASES):
        try:
            out = run_case(seed)
        except AssertionError as e:
            failures.append(f"seed {seed}: {e}")
            continue
        seen[(out.kind, out.result)] += 1
    assert not failures, "\n".join(failures)
    kinds = {k for k, _ in seen}
    assert kinds == set(KINDS), seen
    # the suite exercises both kinds of outcome: refusals and results with converged points
    assert sum(v for (k, r), v in seen.items() if r != "ok") >= 20
    assert seen[("related", "ok")] >= 10


def test_a_start_that_overflows_is_no_start():
    # seed 50655: unrelated images, RANSAC on three near-degenerate feature matches gave an affine map that
    # overflowed at the point; its NaN start was then refused as if the caller had given it ("init holds NaN
    # or inf") although no init was given. Now the point has no feature start, and nothing converges.
    out = run_case(50655)
    assert out.kind == "unrelated" and out.result == "ok" and out.converged == 0, out


@pytest.mark.parametrize("seed", [105801, 100765])
def test_a_point_measured_off_its_subset_centre_is_verified_where_it_is_reported(seed):
    # 105801: an edge point (11 px subsets, noise 5) converged from a neighbour's start with a wrong gradient;
    # the inward-shifted verification subset agreed with it at the subset's centre, and the displacement at
    # the point, 0.5 px off the centre, was 1.04 px off the truth. 100765: a quadratic subset shifted 8 px off
    # its point (the point's own subset left the image) was decisive, so never verified, and its warp carried
    # back to the point was 1.93 px off. The verification now compares the warps at the point, and a shifted
    # subset is always verified there.
    out = run_case(seed)
    assert out.result == "ok" and out.converged > 0, out


def test_a_subset_too_thin_for_the_texture_tests_is_not_vouched_for():
    # seed 205400: a masked subset whose sampled valid count fell just under the threshold skipped the
    # one-sided and repeat tests (leverage inf: its texture has no extent across), the kernel's exact count
    # passed, and it converged 4.45 px off. A converged match now needs the texture tests' verdict.
    out = run_case(205400)
    assert out.kind == "half" and out.result == "ok", out


@pytest.mark.parametrize("seed", [201070, 205953])
def test_a_verification_with_no_own_deviation_does_not_agree_with_anything(seed):
    # 201070 (a one-sided 7 px subset, leverage inf) and 205953 (a 7 px subset matched with ZNCC exactly 1 on
    # a saturated two-level texture): the subset's own deviation was inf, so the verification's tolerance
    # was inf and any gap agreed: converged 1.02 and 1.20 px off. The point must now agree with the larger
    # subset within that subset's own deviation.
    out = run_case(seed)
    assert out.result == "ok", out
    if seed == 201070:
        assert out.converged > 0, out  # the points whose deviation is known still converge


def test_a_subset_of_few_pixels_is_never_decisive_by_itself():
    # seed 200147: a 7 px subset of fine speckle (correlation length 1.3 px) on a half-textured image, started
    # by the caller 6.5 px off the truth with search_radius 0: the false-match envelope called it decisive,
    # and the kernel's match 2 px from the start (ZNCC 0.979, residual test passed) was 5.69 px off. A subset
    # of fewer than uq.DECISIVE_MIN_PX valid pixels is now verified by a larger one.
    import dic.uniqueness as uq

    assert 7 * 7 < uq.DECISIVE_MIN_PX <= 9 * 9
    out = run_case(200147)
    assert out.kind == "half" and out.result == "ok" and out.converged > 0, out


@pytest.mark.parametrize("seed", [302581, 310985])
def test_a_verification_never_agrees_across_half_a_pixel(seed):
    # 7 and 9 px subsets (noise 5 and 1.5) whose own deviation was 0.26-0.29 px: 4 deviations let a point
    # 1.06 px from its larger subset's value agree, and it was 1.07 (1.00) px off the truth. The tolerance is
    # now at most uq.AGREE_MAX px.
    import dic.uniqueness as uq

    assert uq.AGREE_MAX <= 0.5
    out = run_case(seed)
    assert out.kind == "related" and out.result == "ok" and out.converged > 0, out
