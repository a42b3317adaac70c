"""Our own fuzzing of the DIC core (issue 14): seeded random inputs to dic.correlate and
dic.correlate_sequence (shapes, dtypes, NaN and inf blocks, constant and pure-noise images, masks, tiny and
huge values, points on the border, odd settings, starts), each outcome a clear ValueError/TypeError or a
result that keeps the invariants of tests/_fuzz.py. ``python bench/fuzz_dic.py --cases N`` runs more."""

from __future__ import annotations

import collections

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
