"""Fuzzing ``dic-run --particles``: random settings, paths, frames and force logs (seeded).

Every outcome must be exit 0 with a complete run file, or exit 2 with one ``dic-run:`` line on stderr and
nothing left behind (a new output not created, an existing one unchanged); never a traceback, another exit
code, or a hang. ``tests/test_fuzz_cli.py`` runs a few hundred cases; longer runs::

    python -m bench.fuzz_cli --cases 2000 [--seed 1]

prints a table of outcomes by kind of case and every failure with its command line.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import io
import json
import logging
import shutil
import signal
import sys
import tempfile
import time
import traceback
from collections import Counter
from dataclasses import dataclass, fields
from pathlib import Path

import h5py
import numpy as np
import tifffile

#: the tiny scene of the fuzz: 4 particles, 2 frames (a full run takes a few seconds)
SCENE = {"px_per_mm": 4.0, "n_steps": 1, "n_particles": 4, "box_mm": (50.0, 40.0), "seed": 5}

#: values tried for a setting, as a user would type them after ``--set key=``
VALUES = ["abc", "nan", "inf", "-inf", "1e308", "-1", "0", "1", "3", "7.5", "2", "99999999999999999999999",
          "true", "false", "[1, 2]", "[]", "none", '"fixed"', "[nan]", "[0, 400, 0, 300]", "-0.0", "0.5",
          "1e-300", "[1, 2, 3, 4, 5]", "x_min", "auto", "[5, 4, 3]", "{a = 1}"]


@dataclass
class Inputs:
    """The tiny experiment's files, made once."""

    frames: list[str]
    force: str
    sets: list[str]
    root: Path


def make_inputs(root: Path) -> Inputs:
    from pipeline.demo import demo_config, demo_scene, write_demo_inputs

    scene = demo_scene(**SCENE)
    frames, force = write_demo_inputs(scene, root / "inputs")
    cfg = demo_config(scene)
    default = type(cfg)()
    sets = []
    for sec, values in cfg.to_dict().items():
        for key, value in values.items():
            if value != getattr(getattr(default, sec), key):
                sets += ["--set", f"{sec}.{key}={json.dumps(list(value) if isinstance(value, tuple) else value)}"]
    return Inputs([str(p) for p in frames], str(force), sets, root)


def _keys() -> list[str]:
    from pipeline.config import SECTIONS

    keys = [f"{sec}.{f.name}" for sec, cls in SECTIONS.items() for f in fields(cls)]
    return keys + ["bogus.key", "dic.bogus", "grid", "scene.kappa", "dic.subset.x", ".x", "dic."]


def _digest(path: Path) -> str | None:
    if not path.is_file():
        return None
    return hashlib.blake2b(path.read_bytes()).hexdigest()


def make_case(rng: np.random.Generator, inp: Inputs, d: Path) -> tuple[str, list[str], Path]:
    """One case in folder ``d``: (kind, argv, output path)."""
    frames, force = list(inp.frames), inp.force
    out = d / "out" / "run.h5"
    extra: list[str] = []
    kind = str(rng.choice(["set", "set", "set", "set", "out", "frame", "frame", "force", "force", "config"]))
    if kind == "set":
        keys = _keys()
        for _ in range(int(rng.integers(1, 4))):
            extra += ["--set", f"{rng.choice(keys)}={rng.choice(VALUES)}"]
        if rng.random() < 0.05:
            extra += ["--set", "noequals"]
    elif kind == "out":
        what = rng.choice(["in_file", "dir", "junk_resume", "h5_resume", "exists", "empty_resume"])
        (d / "out").mkdir(parents=True)
        if what == "in_file":
            (d / "out" / "FILE").write_text("x")
            out = d / "out" / "FILE" / "run.h5"
        elif what == "dir":
            out = d / "out"
            extra.append("--resume") if rng.random() < 0.5 else None
        elif what in ("junk_resume", "exists", "empty_resume"):
            out.write_bytes(b"" if what == "empty_resume" else rng.bytes(int(rng.integers(1, 5000))))
            extra += [] if what == "exists" else ["--resume"]
        else:
            with h5py.File(out, "w") as f:
                f.attrs["config"] = "{}" if rng.random() < 0.5 else "not json"
            extra.append("--resume")
    elif kind == "frame":
        k = int(rng.integers(0, len(frames)))
        bad = d / f"bad{k}.tif"
        data = Path(frames[k]).read_bytes()
        what = rng.choice(["truncate", "corrupt", "empty", "text", "missing", "nan", "constant", "size", "one"])
        if what == "truncate":
            bad.write_bytes(data[: int(rng.integers(0, len(data)))])
        elif what == "corrupt":
            b = bytearray(data)
            at = rng.integers(0, len(b), size=int(rng.integers(1, 200)))
            b_arr = np.frombuffer(rng.bytes(len(at)), dtype=np.uint8)
            for i, v in zip(at, b_arr, strict=True):
                b[int(i)] = int(v)
            bad.write_bytes(bytes(b))
        elif what == "empty":
            bad.write_bytes(b"")
        elif what == "text":
            bad.write_text("this is not an image\n")
        elif what == "nan":
            img = tifffile.imread(frames[k]).astype(np.float32)
            r = int(rng.integers(0, img.shape[0]))
            img[r, : int(rng.integers(1, img.shape[1]))] = rng.choice([np.nan, np.inf, -np.inf])
            tifffile.imwrite(bad, img)
        elif what == "constant":
            tifffile.imwrite(bad, np.full(tifffile.imread(frames[k]).shape, int(rng.integers(0, 256)), np.uint8))
        elif what == "size":
            tifffile.imwrite(bad, tifffile.imread(frames[k])[:-int(rng.integers(1, 50))])
        if what == "one":
            frames = frames[:1]
        else:
            frames[k] = str(bad)
    elif kind == "force":
        bad = d / "force.csv"
        text = Path(force).read_text()
        lines = text.splitlines()
        what = rng.choice(["truncate", "garbage", "empty", "negate", "shuffle", "one_column", "missing", "binary",
                           "cut_line", "short"])
        if what == "truncate":
            bad.write_text(text[: int(rng.integers(0, len(text)))])
        elif what == "garbage":
            b = list(lines)
            for i in rng.integers(1, len(b), size=int(rng.integers(1, 20))):
                b[int(i)] = rng.choice(["abc,def", ",,,", "1e400,1,1", "nan,nan,nan", "-5,1,1", "1;2;3"])
            bad.write_text("\n".join(b))
        elif what == "empty":
            bad.write_text("")
        elif what == "negate":
            bad.write_text("\n".join([lines[0]] + ["-" + ln if rng.random() < 0.9 else ln for ln in lines[1:]]))
        elif what == "shuffle":
            body = lines[1:]
            i, j = sorted(rng.integers(0, len(body), size=2))
            body[i], body[j] = body[j], body[i]
            bad.write_text("\n".join([lines[0], *body]))
        elif what == "one_column":
            bad.write_text("\n".join(ln.split(",")[0] for ln in lines))
        elif what == "binary":
            bad.write_bytes(rng.bytes(2000))
        elif what == "cut_line":
            bad.write_text("\n".join(lines[: len(lines) // 2]) + "\n12.3,")
        elif what == "short":
            bad.write_text("\n".join(lines[: int(rng.integers(1, 5))]))
        force = str(bad) if what != "missing" else str(d / "missing.csv")
    else:
        toml = d / "run.toml"
        keys = _keys()
        body = []
        for _ in range(int(rng.integers(1, 4))):
            key = str(rng.choice(keys))
            sec, _, name = key.partition(".")
            body.append(f"[{sec}]\n{name or 'x'} = {rng.choice(VALUES)}\n")
        if rng.random() < 0.2:
            body.append("not toml at all [[[")
        toml.write_text("\n".join(body))
        extra += ["--config", str(toml)]
    argv = ["--particles", *frames, "--force", force, "--out", str(out), "--no-progress", *inp.sets, *extra]
    return kind, argv, out


class Hang(Exception):
    pass


def _alarm(signum, frame):
    raise Hang()


def run_case(argv: list[str], out: Path, *, limit_s: int = 120) -> tuple[str, str]:
    """Run one case in this process: ``(outcome, detail)``; outcome ``ok``, ``refused`` or ``FAIL ...``."""
    from pipeline.cli import main

    before = _digest(out)
    was_dir = out.is_dir()
    err, std = io.StringIO(), io.StringIO()
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(limit_s)
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(std):
            rc = main(argv)
    except Hang:
        return "FAIL hang", f"more than {limit_s} s"
    except SystemExit as e:
        rc = e.code
    except BaseException:  # noqa: BLE001 - the point of the fuzz: anything escaping main is a failure
        return "FAIL exception", traceback.format_exc(limit=-3)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    lines = [ln for ln in err.getvalue().splitlines() if ln.startswith("dic-run:")]
    if "Traceback" in err.getvalue():
        return "FAIL traceback", err.getvalue()[-2000:]
    if rc == 0:
        try:
            with h5py.File(out, "r") as f:
                complete = bool(f.attrs.get("complete", False))
        except OSError as e:
            return "FAIL exit 0 without a run file", str(e)
        return ("ok", "") if complete else ("FAIL exit 0, run not complete", "")
    if rc != 2:
        return f"FAIL exit {rc}", err.getvalue()[-2000:]
    if len(lines) != 1:
        return "FAIL not one line", "\n".join(lines)
    if was_dir:
        return "refused", lines[0]
    if _digest(out) != before:
        left = "left behind" if before is None else "changed"
        return f"FAIL output {left}", lines[0]
    if before is None and out.parent.exists() and out.parent.name == "out" and any(out.parent.iterdir()):
        return "FAIL output folder not empty", lines[0]
    return "refused", lines[0]


def fuzz(n_cases: int, *, seed: int = 0, root: Path | None = None, max_runs: int | None = None,
         verbose: bool = False) -> dict:
    """``n_cases`` cases; returns ``{"counts": Counter((kind, outcome)), "failures": [...], "seconds": s}``.

    ``max_runs``: cases that would run the whole pipeline beyond this many are replaced by new ones (keeps a
    CI run short).
    """
    logging.getLogger().addHandler(logging.NullHandler())  # no log lines on stderr: only dic-run's own
    logging.getLogger().setLevel(logging.WARNING)
    rng = np.random.default_rng(seed)
    own = root is None
    root = Path(tempfile.mkdtemp(prefix="fuzz_cli_")) if own else Path(root)
    try:
        inp = make_inputs(root)
        counts: Counter = Counter()
        failures = []
        runs = 0
        t0 = time.perf_counter()
        i = 0
        while sum(counts.values()) < n_cases:
            d = root / f"case{i:05d}"
            d.mkdir()
            kind, argv, out = make_case(rng, inp, d)
            i += 1
            if max_runs is not None and runs >= max_runs and _would_run(argv):
                shutil.rmtree(d)
                continue
            t = time.perf_counter()
            outcome, detail = run_case(argv, out)
            runs += outcome == "ok"
            counts[(kind, outcome)] += 1
            if verbose:
                print(f"{i:5d} {kind:6s} {outcome:10s} {time.perf_counter() - t:6.2f} s {detail[:110]}")
            if outcome.startswith("FAIL"):
                failures.append({"kind": kind, "outcome": outcome, "detail": detail, "argv": argv})
            shutil.rmtree(d, ignore_errors=True)
        return {"counts": counts, "failures": failures, "seconds": time.perf_counter() - t0}
    finally:
        if own:
            shutil.rmtree(root, ignore_errors=True)


def _would_run(argv: list[str]) -> bool:
    """Whether a case passes the checks made before any work (then it may run the whole pipeline)."""
    from pipeline import config
    from pipeline.run import check_inputs

    sets = [argv[i + 1] for i, a in enumerate(argv) if a == "--set"]
    cfg = argv[argv.index("--config") + 1] if "--config" in argv else None
    frames = argv[1:argv.index("--force")]
    try:
        check_inputs(frames, Path(argv[argv.index("--out") + 1]), config=config.load(cfg, sets),
                     force=Path(argv[argv.index("--force") + 1]), resume="--resume" in argv)
    except (ValueError, OSError):
        return False
    except Exception:  # noqa: BLE001 - a bug: let run_case meet it and report it
        return True
    return True


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cases", type=int, default=300)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-runs", type=int, default=None, help="full pipeline runs at most (default: no limit)")
    p.add_argument("-v", "--verbose", action="store_true")
    a = p.parse_args(argv)
    res = fuzz(a.cases, seed=a.seed, max_runs=a.max_runs, verbose=a.verbose)
    print(f"dic-run fuzz: {a.cases} cases, seed {a.seed}, {res['seconds']:.0f} s")
    print("| kind | outcome | cases |\n|---|---|---|")
    for (kind, outcome), n in sorted(res["counts"].items()):
        print(f"| {kind} | {outcome} | {n} |")
    for f in res["failures"]:
        print(f"\n{f['outcome']} ({f['kind']}): dic-run {' '.join(f['argv'])}\n{f['detail']}")
    return 1 if res["failures"] else 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
