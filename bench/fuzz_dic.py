"""Long fuzzing runs of the DIC core: the cases of tests/_fuzz.py for as many seeds as asked.

    python bench/fuzz_dic.py --cases 5000 [--start 0]

Prints a table of outcomes per kind of input and the machine it ran on; every failure with its seed
(replay one with ``python -c "from tests._fuzz import run_case; run_case(SEED)"``). Exit status 1 if any.
"""

from __future__ import annotations

import argparse
import collections
import sys
import time
import traceback
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench._common import machine, table  # noqa: E402
from tests._fuzz import KINDS, run_case  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=1000)
    ap.add_argument("--start", type=int, default=0)
    args = ap.parse_args()
    print(f"machine: {machine()}")
    stats = {k: collections.Counter() for k in KINDS}
    failures = []
    t0 = time.perf_counter()
    slowest = (0.0, None)
    for seed in range(args.start, args.start + args.cases):
        try:
            out = run_case(seed)
        except Exception as e:  # report every kind of failure, including unexpected exception types
            failures.append((seed, f"{type(e).__name__}: {e}"))
            traceback.print_exc(limit=3)
            continue
        c = stats[out.kind]
        c["cases"] += 1
        c[out.result] += 1
        c["points"] += out.points
        c["converged"] += out.converged
        slowest = max(slowest, (out.seconds, seed))
    rows = [
        {
            "kind": k,
            "cases": c["cases"],
            "results": c["ok"],
            "ValueError": c["ValueError"],
            "TypeError": c["TypeError"],
            "points": c["points"],
            "converged": c["converged"],
        }
        for k, c in stats.items()
    ]
    print(f"\n{args.cases} cases from seed {args.start} in {time.perf_counter() - t0:.0f} s "
          f"(slowest: seed {slowest[1]}, {slowest[0]:.1f} s); failures: {len(failures)}")
    print(table(rows, [("kind", "s"), ("cases", "d"), ("results", "d"), ("ValueError", "d"), ("TypeError", "d"),
                       ("points", "d"), ("converged", "d")]))
    for seed, msg in failures:
        print(f"FAILED seed {seed}: {msg}")
    return 1 if failures else 0


if __name__ == "__main__":
    raise SystemExit(main())
