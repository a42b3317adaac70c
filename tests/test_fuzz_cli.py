"""Fuzzing ``dic-run --particles`` (seeded, a few hundred cases, :mod:`bench.fuzz_cli`): random settings (wrong
types, ranges, NaN/inf, huge values, unknown names), bad output paths, truncated or corrupted frames and force
logs. Every outcome is exit 0 with a complete run, or exit 2 with one line and nothing left behind; never a
traceback, another exit code or a hang. Longer runs: ``python -m bench.fuzz_cli --cases N``."""

from __future__ import annotations

from bench.fuzz_cli import fuzz


def test_cli_fuzz_every_outcome_is_a_complete_run_or_one_clear_line(tmp_path):
    res = fuzz(260, seed=14, root=tmp_path, max_runs=4)
    failures = [f"{f['outcome']} ({f['kind']}): dic-run {' '.join(f['argv'])}\n{f['detail']}" for f in res["failures"]]
    assert not failures, "\n\n".join(failures[:5])
    counts = res["counts"]
    kinds = {k for k, _ in counts}
    assert kinds == {"set", "out", "frame", "force", "config"}, counts
    assert sum(n for (_, o), n in counts.items() if o == "ok") >= 1, counts  # some cases ran to the end
    assert sum(n for (_, o), n in counts.items() if o == "refused") >= 200, counts
