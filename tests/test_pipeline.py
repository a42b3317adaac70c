"""``dic-run --particles``: a small synthetic experiment end to end against its truth, interrupt and resume,
and bad input stopped up front with one clear line."""

from __future__ import annotations

import json
import shutil

import h5py
import numpy as np
import pytest
import tifffile

from pipeline import config as config_mod
from pipeline.cli import main
from pipeline.demo import compare_with_truth, demo_config
from pipeline.run import STOP_AFTER_ENV

# small enough for CI: 11 particles (3 rigid) of 40 and 60 px, 4 piston steps, 432 x 312 px frames
SCENE = {"px_per_mm": 4.0, "n_steps": 4, "box_mm": (100.0, 70.0), "seed": 3}


@pytest.fixture
def experiment(demo_experiment):
    """The session's small experiment (conftest.py: ``SCENE``, written once)."""
    return demo_experiment


@pytest.fixture
def full_run(demo_full_run):
    """Its uninterrupted run (conftest.py, run once)."""
    return demo_full_run


def test_small_demo_meets_error_bounds(experiment, full_run):
    scene = experiment[0]
    rows = compare_with_truth(full_run, scene)["frames"]
    assert len(rows) == SCENE["n_steps"] + 1
    for r in rows:
        assert r["converged"] >= 0.9, r
        assert r["disp_rms"] <= 0.04, r  # measured ~0.020 px (noise-limited: 21 px subsets, 1.5 grey levels)
        assert r["disp_max"] <= 0.5, r
        assert r["vm_rms"] <= 3e-3, r  # measured ~1e-3
        assert abs(r["phi"] - r["phi_true"]) <= 1e-3, r  # measured <= 1e-4
        assert abs(r["Z"] - r["Z_true"]) <= 0.2, r
    with h5py.File(full_run, "r") as f:
        assert f.attrs["complete"] and f.attrs["software"] == "granular-dic" and f.attrs["version"]
        cfg = json.loads(f.attrs["config"])
        assert cfg["dic"]["subset"] == 21 and cfg["sequence"]["rigid_reference"] == "fixed"
        assert len(f["particles"]["id"]) == scene.n_particles
        g = f["frames"]["00004"]["particles"]["0000"]
        for name in ("u", "v", "grad", "C", "von_mises", "zncc", "status", "boundary"):
            assert "units" in g[name].attrs, name
        # failed points carry NaN and a status, converged ones finite values
        st, u = g["status"][()], g["u"][()]
        assert np.all(np.isfinite(u[st == 0])) and np.all(np.isnan(u[st != 0]))
        assert f.attrs["seconds_per_frame"] > 0 and f.attrs["seconds_per_particle_frame"] > 0
        assert f["frames"]["00002"].attrs["seconds"] > 0
        assert len(f["summary"]["phi"]) == SCENE["n_steps"] + 1
        assert "jamming" in f["fits"]
    base = full_run.with_suffix("")
    assert (base.parent / "run_summary.csv").stat().st_size > 100
    report = (base.parent / "run_report.md").read_text()
    assert "## Fits" in report and "per particle" in report
    assert (base.parent / "run_figures" / "fig1b_field_map.png").stat().st_size > 1000


def test_every_dataset_and_attribute_of_a_run_is_in_the_layout(full_run):
    """The README's table (pipeline.store.LAYOUT) is the file: nothing in a run is left out of it, and every
    dataset carries the unit and description the table gives it."""
    from pipeline.store import LAYOUT, _template

    datasets = {(i.where, i.name): i for i in LAYOUT if not i.attr}
    attrs = {(i.where, i.name) for i in LAYOUT if i.attr}
    seen = set()

    def check_attrs(obj, where):
        for k in obj.attrs:
            if isinstance(obj, h5py.Dataset) and k in ("units", "description"):
                continue
            assert (where, k) in attrs, f"attribute {k} of {obj.name} not in LAYOUT"
            seen.add((where, k))

    def visit(name, obj):
        where = _template("/" + name)
        if isinstance(obj, h5py.Dataset):
            group, leaf = where.rsplit("/", 1)
            item = datasets.get((group or "/", leaf))
            assert item is not None, f"dataset /{name} not in LAYOUT"
            assert obj.attrs["units"] == item.units and obj.attrs["description"] == item.description, name
            seen.add((item.where, item.name))
        check_attrs(obj, where)

    with h5py.File(full_run, "r") as f:
        check_attrs(f, "/")
        f.visititems(visit)
    # and the table lists nothing a run does not write (the fits' optional attributes aside)
    unused = {(i.where, i.name) for i in LAYOUT} - seen
    assert {w for w, _ in unused} <= {"/fits/NAME", "/frames/KKKKK/contacts"}, sorted(unused)


def _cli_sets(cfg) -> list[str]:
    """``--set`` arguments for every setting of ``cfg`` that differs from the default."""
    sets = []
    default = config_mod.build({})
    for sec, values in cfg.to_dict().items():
        for key, value in values.items():
            if value != getattr(getattr(default, sec), key):
                sets += ["--set", f"{sec}.{key}={json.dumps(list(value) if isinstance(value, tuple) else value)}"]
    return sets


def _walk(f: h5py.File) -> dict:
    """Every dataset's value and every attribute, except timings and dates."""
    items = {}

    def skip(name: str) -> bool:
        return name.startswith(("seconds", "poi_per_second")) or name == "created"

    for k, v in f.attrs.items():
        if not skip(k):
            items[f"/@{k}"] = v

    def visit(name, obj):
        for k, v in obj.attrs.items():
            if not skip(k):
                items[f"{name}@{k}"] = v
        if isinstance(obj, h5py.Dataset) and not skip(name.rsplit("/", 1)[-1]):
            items[name] = obj[()]

    f.visititems(visit)
    return items


#: floats of two runs agree to this (relative, absolute): a process that compiled a numba kernel itself and one
#: that loaded it from the on-disk cache can round differently in the last bits (seen on an AMD EPYC with
#: numba 0.68.1 and a cold cache: |du| <= 4e-15 px over a whole run, the run that compiled against resumed or
#: dask-worker processes that loaded; numba/numba#10617 reports the two optimised differently), while a wrong
#: resume or a lost task moves values by far more; integers, strings and NaN positions must be identical
FLOAT_AGREEMENT = (1e-9, 1e-12)
#: ... and the fits' JSON parameters and standard errors to this relative difference: a fit of a few frames
#: amplifies those bits (4e-8 on a contact-length slope in that run), and the standard error of a 3-point fit
#: whose residual is itself near the rounding of its values moves by 1e-4 (asphericity_vs_P: residuals ~1e-9 on
#: values of 1.0001 that differed by 5e-14)
FIT_AGREEMENT = 1e-3


def _same(a, b) -> bool:
    if isinstance(a, (str, bytes)) and isinstance(b, (str, bytes)) and a != b:
        try:
            ja, jb = json.loads(a), json.loads(b)
        except ValueError:
            return False
        if not (isinstance(ja, dict) and isinstance(jb, dict) and ja.keys() == jb.keys()):
            return False
        return all(isinstance(ja[k], (int, float)) and isinstance(jb[k], (int, float))
                   and bool(np.isclose(ja[k], jb[k], rtol=FIT_AGREEMENT, atol=1e-12, equal_nan=True)) for k in ja)
    a, b = np.asarray(a), np.asarray(b)
    if a.dtype.kind in "fc":
        rtol, atol = FLOAT_AGREEMENT
        return a.shape == b.shape and bool(np.allclose(a, b, rtol=rtol, atol=atol, equal_nan=True))
    return a.shape == b.shape and np.array_equal(a, b)


def test_interrupted_run_resumes_to_the_same_output(experiment, full_run, monkeypatch, capsys):
    scene, frames, force, d = experiment
    cfg = demo_config(scene)
    out = d / "resumed" / "run.h5"
    out.parent.mkdir()
    args = ["--particles", *map(str, frames), "--force", str(force), "--out", str(out), "--no-progress"]
    sets = _cli_sets(cfg)  # the demo's configuration through --set, as a user would give it
    monkeypatch.setenv(STOP_AFTER_ENV, "3")
    assert main(args + sets) == 130
    assert "--resume" in capsys.readouterr().err
    with h5py.File(out, "r") as f:
        assert not f.attrs["complete"]
        assert not any(f["frames"][k].attrs["complete"] for k in f["frames"])  # no frame is complete yet
        done = [k for k in f["particles"]["points"] if f["particles"]["points"][k].attrs.get("done")]
        assert len(done) == 3
    # a particle cut off half-way (killed while writing its fields) is never taken for a done one
    with h5py.File(out, "r+") as f:
        g = f["frames"]["00002"]["particles"].require_group("0007")
        g.create_dataset("u", data=np.zeros(3))
        f["frames"]["00002"].create_group("observables").attrs["phi"] = -1.0
    monkeypatch.delenv(STOP_AFTER_ENV)
    # without --resume the existing output is refused and left alone
    assert main(args + sets) == 2
    assert "exists" in capsys.readouterr().err
    # a different configuration cannot resume it
    assert main(args + sets[:-2] + ["--resume"]) == 2
    assert "configuration" in capsys.readouterr().err
    assert main(args + sets + ["--resume"]) == 0
    assert "per particle and frame" in capsys.readouterr().out
    with h5py.File(full_run, "r") as fa, h5py.File(out, "r") as fb:
        a, b = _walk(fa), _walk(fb)
    assert set(a) == set(b)
    diff = [k for k in a if not _same(a[k], b[k])]
    assert not diff, diff[:10]


def _bad(capsys, argv) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def test_bad_input_stops_up_front_naming_the_culprit(experiment, tmp_path, capsys):
    scene, frames, force, d = experiment
    out = tmp_path / "run.h5"
    base = ["--force", str(force), "--out", str(out), "--no-progress"]
    fr = [str(p) for p in frames]
    assert "missing.tif" in _bad(capsys, ["--particles", *fr[:2], str(tmp_path / "missing.tif"), *base])
    junk = tmp_path / "junk.tif"
    junk.write_bytes(b"not a tiff")
    assert "junk.tif" in _bad(capsys, ["--particles", *fr[:2], str(junk), *base])
    small = tmp_path / "small.tif"
    tifffile.imwrite(small, np.zeros((100, 120), np.uint8))
    assert "small.tif" in _bad(capsys, ["--particles", *fr[:2], str(small), *base])
    assert "unknown config key dic.subsetz" in _bad(capsys, ["--particles", *fr, *base, "--set", "dic.subsetz=21"])
    toml = tmp_path / "bad.toml"
    toml.write_text("[grids]\nstep = 7\n")
    assert "[grids]" in _bad(capsys, ["--particles", *fr, *base, "--config", str(toml)])
    log = tmp_path / "force.csv"
    log.write_text("time,f\n0,1\n1,2\n")
    msg = _bad(capsys, ["--particles", *fr, "--force", str(log), "--out", str(out), "--set",
                        "force.frame_times=[100, 200, 300, 400, 500]"])
    assert "force log" in msg
    assert "frame_times" in _bad(capsys, ["--particles", *fr, *base, "--set", "force.frame_times=[1, 2]"])
    assert not out.exists()  # nothing was written


def test_toml_config_is_read_and_help_lists_every_setting(experiment, tmp_path, capsys):
    toml = tmp_path / "run.toml"
    toml.write_text("[dic]\nsubset = 25\n\n[grid]\nstep = 9\n\n[sequence]\nsoft_reference = 'incremental'\n")
    cfg = config_mod.load(toml, ["grid.step=11"])
    assert cfg.dic.subset == 25 and cfg.grid.step == 11 and cfg.sequence.soft_reference == "incremental"
    with pytest.raises(ValueError, match="soft_reference"):
        config_mod.load(None, ["sequence.soft_reference=sometimes"])
    with pytest.raises(SystemExit):
        main(["--help"])
    text = capsys.readouterr().out
    for sec in config_mod.SECTIONS:
        assert f"[{sec}]" in text
    assert "update_zncc" in text and "contact_tolerance" in text


def test_demo_command_is_the_same_pipeline(tmp_path, capsys, monkeypatch):
    """``dic-run --demo`` simulates the mechanical compaction, renders it, runs the pipeline and prints measured
    against true (here a small experiment, set through its [scene] section), with truth.h5 beside the frames."""
    monkeypatch.setenv("GRANULAR_DIC_CACHE", str(tmp_path / "cache"))
    sets = [f"--set=scene.{k}={json.dumps(list(v) if isinstance(v, tuple) else v)}" for k, v in SCENE.items()]
    assert main(["--demo", str(tmp_path / "demo"), "--no-progress", *sets]) == 0
    out = capsys.readouterr().out
    assert "measured against true" in out and "per particle and frame" in out and "mechanical compaction" in out
    d = tmp_path / "demo"
    table = d.joinpath("demo_truth.md").read_text().split("## fits")[0]
    rows = [r.split("|")[1:-1] for r in table.splitlines() if r.startswith("| ") and r[2].isdigit()]
    with h5py.File(d / "truth.h5", "r") as t, h5py.File(d / "run.h5", "r") as f:
        assert len(rows) == len(t["summary"]["phi"]) == len(f["summary"]["phi"]) == SCENE["n_steps"] + 1
        # the run and its truth name their per-frame observables alike, and agree where the images can tell
        assert set(t["summary"]) - {"frame"} <= set(f["summary"])
        assert np.max(np.abs(f["summary"]["phi"][()] - t["summary"]["phi"][()])) <= 3e-3
    assert list(sorted(p.name for p in (tmp_path / "cache").iterdir()))[0].startswith("compaction-")
    for r in rows[1:]:  # displacement RMS, px, against the finite-element map (the frames are rendered from it)
        assert float(r[2]) <= 0.06, r
    shutil.rmtree(d / "frames")


def test_dask_cluster_gives_the_local_result(experiment, full_run, tmp_path, monkeypatch):
    """Particles as tasks on a local dask cluster (2 worker processes), one of which dies in the middle of a
    task: the task runs again elsewhere and the output equals the local run's."""
    pytest.importorskip("dask.distributed")
    from pipeline.tasks import KILL_ENV

    scene, frames, force, d = experiment
    out = tmp_path / "run.h5"
    marker = tmp_path / "killed.txt"
    monkeypatch.setenv(KILL_ENV, f"5:{marker}")
    argv = ["--particles", *map(str, frames), "--force", str(force), "--out", str(out), "--no-progress",
            "--workers", "2", *_cli_sets(demo_config(scene))]
    assert main(argv) == 0
    assert marker.exists()  # a worker was lost
    with h5py.File(full_run, "r") as fa, h5py.File(out, "r") as fb:
        a, b = _walk(fa), _walk(fb)
    assert set(a) == set(b)
    diff = [k for k in a if not _same(a[k], b[k])]
    assert not diff, diff[:10]


def test_stored_metrics_settings_are_the_runs():
    """A finished run's metrics settings, rebuilt from its stored configuration: the values it ran with, the
    defaults for keys it lacks, keys of another version ignored."""
    from pipeline.config import RunConfig, build, stored_metrics

    cfg = build({"metrics": {"contact_gap": 0.35, "box": [1.0, 2.0, 3.0, 4.0], "piston_wall": "y_min"}})
    assert stored_metrics(cfg.to_dict()) == cfg.metrics
    stored = {"metrics": {"contact_tolerance": 1.5, "no_such_key": 3}}
    assert stored_metrics(stored) == RunConfig().metrics.__class__(contact_tolerance=1.5)
    assert stored_metrics({}) == RunConfig().metrics


def test_a_frame_the_tracker_lost_is_correlated_from_the_particles_own_field(experiment):
    """A particle the tracker lost in a frame (its stored track status DIVERGED there) is not skipped when its
    field converged in the frame before: the window is placed by that field and the correlation goes on from
    its last increment. The same points converge, to the same displacement as with the track, to 0.01 px;
    with no converged field to place it (lost in two frames in a row after a failed one), it is skipped."""
    import dataclasses

    from dic.status import Status
    from pipeline.run import _tasks, segment_reference
    from pipeline.tasks import FIELD_MOTION_POINTS, ParticleResult, _field_motion, correlate_particle
    from tracking import track
    from tracking.track import TrackStatus

    scene, frames, _, _ = experiment
    cfg = demo_config(scene)
    particles = segment_reference(frames[0], cfg, None)
    tracks = track(frames, particles, settings=cfg.tracking)
    tasks = _tasks(particles, tracks, frames, cfg)
    task = next(t for t in tasks if t.particle.kind == "soft" and not t.particle.on_border
                and np.all(t.track_status == TrackStatus.OK))
    status = task.track_status.copy()
    status[2] = TrackStatus.DIVERGED
    lost = dataclasses.replace(task, track_status=status)
    a, b = correlate_particle(task), correlate_particle(lost)
    ok = (a.status[2] == Status.CONVERGED) & (b.status[2] == Status.CONVERGED)
    assert ok.mean() >= 0.9 * (a.status[2] == Status.CONVERGED).mean() > 0.8
    assert np.max(np.hypot(a.u[2][ok] - b.u[2][ok], a.v[2][ok] - b.v[2][ok])) < 0.01
    nxt = (a.status[3] == Status.CONVERGED) & (b.status[3] == Status.CONVERGED)  # and it goes on
    assert nxt.mean() > 0.8 and np.max(np.hypot(a.u[3][nxt] - b.u[3][nxt], a.v[3][nxt] - b.v[3][nxt])) < 0.01
    # a field too thin to place a window: none, and the frame is skipped (every point NOT_COMPUTED)
    thin = ParticleResult(0, a.points, u=a.u.copy(), v=a.v.copy(), grad=a.grad, zncc=a.zncc, status=a.status.copy(),
                          reference=a.reference, iterations=a.iterations, seconds_io=a.seconds_io,
                          seconds_dic=a.seconds_dic)
    thin.status[1, FIELD_MOTION_POINTS - 1:] = Status.DIVERGED
    assert _field_motion(task.particle, a.points, thin, 1) is None
    assert _field_motion(task.particle, a.points, a, 1) is not None
    status[1] = TrackStatus.DIVERGED
    never = dataclasses.replace(task, track_status=status)
    real = correlate_particle.__globals__["_field_motion"]
    try:
        correlate_particle.__globals__["_field_motion"] = lambda *args: None
        c = correlate_particle(never)
    finally:
        correlate_particle.__globals__["_field_motion"] = real
    assert np.all(c.status[1] == Status.NOT_COMPUTED) and np.all(c.status[2] == Status.NOT_COMPUTED)
