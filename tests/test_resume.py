"""Kill and resume at random moments, several times in a row (SIGKILL while particles, frames' metrics, the
summary or the figures are written): the resumed file equals an uninterrupted run dataset by dataset. And resume
trusts content, not names: a frame replaced on disk, or another force log, is refused naming the file."""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from pipeline.cli import main
from pipeline.demo import demo_config
from pipeline.store import KILL_AT_ENV
from tests.test_pipeline import SCENE, _cli_sets, _same, _walk

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def experiment(demo_experiment, demo_full_run):
    """The session's small experiment and its uninterrupted run (conftest.py, made once)."""
    scene, frames, force, _ = demo_experiment
    return scene, [str(p) for p in frames], str(force), demo_full_run


def _run(argv, kill_at: str | None = None, kill_after: float | None = None) -> int:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop(KILL_AT_ENV, None)
    if kill_at is not None:
        env[KILL_AT_ENV] = kill_at
    p = subprocess.Popen([sys.executable, "-m", "pipeline.cli", *argv], env=env, cwd=ROOT,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    if kill_after is not None:
        try:
            p.wait(timeout=kill_after)
        except subprocess.TimeoutExpired:
            p.kill()
    _, err = p.communicate(timeout=300)
    assert "Traceback" not in err, err
    return p.returncode


def _digest(path) -> str:
    return hashlib.blake2b(Path(path).read_bytes()).hexdigest()


def test_killed_again_and_again_then_resumed_equals_an_uninterrupted_run(experiment, tmp_path, capsys):
    scene, frames, force, ref = experiment
    rng = np.random.default_rng(14)
    out = tmp_path / "run.h5"
    argv = ["--particles", *frames, "--force", force, "--out", str(out), "--no-progress",
            *_cli_sets(demo_config(scene))]
    n_part = scene.n_particles
    # 1. in the middle of writing a particle's fields
    assert _run(argv, kill_at=f"particle:{rng.integers(1, n_part - 1)}") == -9
    assert out.exists()
    # a frame replaced on disk (same name, same size, other content) is refused, the file left as it was
    before = _digest(out)
    saved = tmp_path / "saved.tif"
    shutil.copy(frames[2], saved)
    shutil.copy(frames[3], frames[2])
    try:
        assert main([*argv, "--resume"]) == 2
    finally:  # the frames are the session's (conftest.py): put it back whatever happened
        shutil.copy(saved, frames[2])
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and frames[2] in err[0] and "changed" in err[0] and "same size" in err[0], err
    assert _digest(out) == before
    # a force log with other bytes is refused too, unless --redo-changed (its values are the same here)
    other_log = tmp_path / "force.csv"
    other_log.write_text("# the same samples, another file\n" + Path(force).read_text())
    argv2 = [a if a != force else str(other_log) for a in argv]
    assert main([*argv2, "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "force.csv" in err[0] and "--redo-changed" in err[0], err
    assert _digest(out) == before
    # 2. at a random moment (a SIGKILL from outside), 3. in the middle of a frame's metrics, 4. in the summary
    # or the figures; then the resume runs to the end. A run that gets past the moment meant for it (a fast
    # machine finishes within the random delay; the frame was done before) still dies before it is marked
    # complete, so that every kill leaves an unfinished file
    assert _run([*argv, "--resume"], kill_at="complete", kill_after=float(rng.uniform(2.0, 8.0))) == -9
    assert _run([*argv, "--resume"], kill_at=f"frame:{rng.integers(0, SCENE['n_steps'] + 1)},complete") == -9
    with h5py.File(out, "r") as f:
        assert not f.attrs["complete"]
    assert _run([*argv, "--resume"], kill_at=str(rng.choice(["summary", "figures", "complete"]))) == -9
    with h5py.File(out, "r") as f:
        assert not f.attrs["complete"]  # marked complete only after the figures and the report
    t = time.perf_counter()
    assert _run([*argv2, "--resume", "--redo-changed"]) == 0, "the last resume failed"
    assert time.perf_counter() - t < 120
    with h5py.File(ref, "r") as fa, h5py.File(out, "r") as fb:
        a, b = _walk(fa), _walk(fb)
    assert set(a) == set(b)
    diff = [k for k in a if k != "/@force_fingerprint" and not _same(a[k], b[k])]
    assert not diff, diff[:10]
    assert (out.parent / "run_figures" / "fig1b_field_map.png").stat().st_size > 1000
    assert "## Fits" in (out.parent / "run_report.md").read_text()
