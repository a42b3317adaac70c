"""``dic-run`` refuses what it cannot mean, up front: every case ends with exit 2, one line on stderr naming the
culprit (setting, file, value), no traceback, and nothing left behind (an existing output untouched)."""

from __future__ import annotations

import hashlib
import json
import os
import time
import typing
from dataclasses import fields

import h5py
import numpy as np
import pytest
import tifffile

from pipeline import config as config_mod
from pipeline.cli import main
from pipeline.demo import SceneConfig, demo_config
from pipeline.run import run_particles


@pytest.fixture
def experiment(demo_experiment):
    """test_pipeline.py's small scene (conftest.py, written once): 11 particles, 4 piston steps, 432 x 312 px
    frames."""
    scene, frames, force, d = demo_experiment
    return scene, [str(p) for p in frames], str(force), d


def _refused(capsys, argv: list[str], *, left: list | None = None) -> str:
    """Run ``argv``: exit 2 and one stderr line (returned); the paths ``left`` do not exist afterwards."""
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert "Traceback" not in err[0]
    for p in left or []:
        assert not os.path.exists(p), f"{p} left behind"
    return err[0]


def _digest(path) -> str:
    return hashlib.blake2b(open(path, "rb").read()).hexdigest()


@pytest.mark.parametrize(
    ("setting", "named"),
    [
        ("grid.step=abc", "grid.step='abc'"),
        ("grid.rim=abc", "grid.rim='abc'"),
        ("grid.step=7.5", "grid.step=7.5: expected an integer"),
        ("grid.step=0", "grid.step=0: must be >= 1"),
        ("grid.step=24", "grid.strain_window=30 px holds 5 DIC point(s)"),
        ("metrics.box=5", "metrics.box=5"),
        ("metrics.box=[1, 2, 3]", "expected 4 values"),
        ("metrics.box=[10, 5, 0, 100]", "x_min < x_max"),
        ("metrics.box=[1, 2, 3, 4]", "holds 0 of the"),
        ("metrics.box=[5000, 9000, 0, 100]", "lies mostly outside"),
        ("bogus.key=1", "[bogus]"),
        ("dic.bogus=1", "dic.bogus"),
        ("dic.subset=nan", "dic.subset=nan"),
        ("dic.subset=30", "must be odd"),
        ("dic.min_zncc=inf", "finite"),
        ("dic.tolerance=-1", "dic.tolerance"),
        ("dic.search_radius=1e9", "dic.search_radius"),
        ("dic.subset=99999999999999999999999999", "dic.subset"),
        ("sequence.soft_reference=sometimes", "sequence.soft_reference"),
        ("segmentation.dark_particles=1", "expected true or false"),
        ("segmentation.min_radius=50", "segmentation.min_radius=50.0 is above"),
        ("tracking.gauss_size=4", "tracking.gauss_size"),
        ("force.time_scale=-1", "force.time_scale"),
        ("force.frame_times=[5, 4, 3, 2, 1]", "increase"),
        ("force.force_columns=[1.5]", "force.force_columns=[1.5]: value 0 (1.5): expected an integer"),
        ("metrics.jamming_pressure=none", "metrics.jamming_pressure: cannot be none"),
        ("laws.nu=0.7", "laws.nu"),
    ],
)
def test_bad_setting_is_refused_naming_it(experiment, tmp_path, capsys, setting, named):
    _, frames, force, _ = experiment
    out = tmp_path / "sub" / "run.h5"
    sets = ["--set", setting] + (["--set", "segmentation.max_radius=40"] if "min_radius" in setting else [])
    msg = _refused(capsys, ["--particles", *frames, "--force", force, "--out", str(out), "--no-progress", *sets],
                   left=[out, out.parent])
    assert named in msg, msg


def _wrong_values(hint) -> list:
    """Values of the wrong type for a setting declared ``hint``."""
    alts = [a for a in config_mod._alternatives(hint) if a is not type(None)]
    origin = typing.get_origin(alts[0]) or alts[0]
    wrong = {int: ["abc", 7.5, True, [1]], float: ["abc", float("nan"), float("inf"), True, [1.0]],
             bool: ["yes", 1, 0.0], str: [5, 1.5, True, ["a"]], tuple: ["abc", 5, [float("nan")], ["a"]]}[origin]
    return wrong + ([] if type(None) in config_mod._alternatives(hint) else [None])


@pytest.mark.parametrize("section", [*config_mod.SECTIONS, "scene"])
def test_every_setting_is_checked_against_its_declared_type(section):
    """One generic mechanism: every setting of every section refuses values of the wrong type (a string for a
    number, a fraction for an integer, NaN or inf for a float, a number for a string or a flag, none where it
    is not optional) with ValueError naming it; integers without a declared range still refuse values no C int
    holds."""
    from pipeline.demo import SCENE_LIMITS, scene_config

    cls = SceneConfig if section == "scene" else config_mod.SECTIONS[section]
    hints = typing.get_type_hints(cls)
    for f in fields(cls):
        for value in _wrong_values(hints[f.name]):
            if section == "scene" and f.name in ("kappa", "box_mm") and isinstance(value, (int, float)) \
                    and not isinstance(value, bool) and np.isfinite(value):
                continue  # one number is a list of one
            with pytest.raises(ValueError, match=rf"{section}\.{f.name}"):
                if section == "scene":
                    scene_config({f.name: value})
                else:
                    config_mod.build({section: {f.name: value}})
        lim = (SCENE_LIMITS if section == "scene" else config_mod.LIMITS).get(f"{section}.{f.name}")
        if hints[f.name] in (int, "int") or (lim is None and int in config_mod._alternatives(hints[f.name])):
            with pytest.raises(ValueError, match=rf"{section}\.{f.name}"):
                config_mod.checked(f"{section}.{f.name}", 2**70, hints[f.name], lim)
    # every LIMITS entry names a real setting
    for key in config_mod.LIMITS:
        sec, name = key.split(".")
        assert name in {f.name for f in fields(config_mod.SECTIONS[sec])}, key


def test_settings_keep_their_type_and_the_python_api_is_held_to_the_same_rules():
    cfg = config_mod.load(None, ["grid.rim=2", "force.frame_times=[0, 10]", "grid.step=9"])
    assert isinstance(cfg.grid.rim, float) and cfg.grid.rim == 2.0 and cfg.grid.step == 9
    assert cfg.force.frame_times == (0.0, 10.0) and isinstance(cfg.force.frame_times[0], float)
    with pytest.raises(ValueError, match="grid.step=7.5"):
        config_mod.GridConfig(step=7.5)
    toml_cfg = config_mod.load(None, ['metrics.box=[0, 400, 0, 300]'])
    assert toml_cfg.metrics.box == (0.0, 400.0, 0.0, 300.0)


def test_bad_output_location_is_refused(experiment, tmp_path, capsys):
    _, frames, force, _ = experiment
    base = ["--particles", *frames, "--force", force, "--no-progress"]
    a_file = tmp_path / "FILE"
    a_file.write_text("x")
    msg = _refused(capsys, [*base, "--out", str(a_file / "run.h5")])
    assert "FILE" in msg and "not a directory" in msg and a_file.read_text() == "x"
    a_dir = tmp_path / "adir"
    a_dir.mkdir()
    assert "is a directory" in _refused(capsys, [*base, "--out", str(a_dir)])
    assert "is a directory" in _refused(capsys, [*base, "--out", str(a_dir), "--resume"])
    assert list(a_dir.iterdir()) == []
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5 at all")
    before = _digest(junk)
    msg = _refused(capsys, [*base, "--out", str(junk), "--resume"])
    assert "junk.h5" in msg and "not a dic-run output" in msg and _digest(junk) == before
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f.attrs["something"] = 1
    before = _digest(other)
    assert "not a dic-run output" in _refused(capsys, [*base, "--out", str(other), "--resume"])
    assert _digest(other) == before
    msg = _refused(capsys, [*base, "--out", str(other)])
    assert "exists" in msg and _digest(other) == before


def test_unwritable_output_folder_is_refused(experiment, tmp_path, capsys):
    _, frames, force, _ = experiment
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        if os.access(locked, os.W_OK):  # root: permissions are not enforced
            pytest.skip("permissions are not enforced for this user")
        msg = _refused(capsys, ["--particles", *frames, "--force", force, "--no-progress",
                                "--out", str(locked / "deeper" / "run.h5")])
        assert "locked" in msg and "permission" in msg
    finally:
        locked.chmod(0o700)
    assert list(locked.iterdir()) == []


def test_unmeasurable_frames_are_refused_naming_the_file(experiment, tmp_path, capsys):
    _, frames, force, _ = experiment
    out = tmp_path / "run.h5"
    base = ["--force", force, "--out", str(out), "--no-progress"]
    img = tifffile.imread(frames[1]).astype(np.float32)
    img[100:110, 200:220] = np.nan
    tifffile.imwrite(tmp_path / "nan.tif", img)
    msg = _refused(capsys, ["--particles", frames[0], str(tmp_path / "nan.tif"), *frames[2:], *base], left=[out])
    assert "nan.tif" in msg and "200 non-finite" in msg
    tifffile.imwrite(tmp_path / "black.tif", np.zeros_like(tifffile.imread(frames[0])))
    msg = _refused(capsys, ["--particles", str(tmp_path / "black.tif"), *frames[1:], *base], left=[out])
    assert "black.tif" in msg and "every pixel has the value 0" in msg
    trunc = tmp_path / "trunc.tif"
    data = open(frames[2], "rb").read()
    trunc.write_bytes(data[: len(data) // 2])
    assert "trunc.tif" in _refused(capsys, ["--particles", *frames[:2], str(trunc), *base], left=[out])


def test_pure_noise_reference_is_refused_quickly(experiment, tmp_path, capsys):
    """A noise frame used to "segment" thousands of 0.7 px particles over a minute: the plausibility test
    (median radius, count) refuses it before any region is refined, naming the threshold and radii used."""
    _, frames, force, _ = experiment
    shape = tifffile.imread(frames[0]).shape
    noise = np.random.default_rng(0).integers(0, 256, size=(3 * shape[0], 3 * shape[1]), dtype=np.uint8)
    tifffile.imwrite(tmp_path / "noise0.tif", noise)
    tifffile.imwrite(tmp_path / "noise1.tif", noise[::-1].copy())
    out = tmp_path / "run.h5"
    t = time.perf_counter()
    msg = _refused(capsys, ["--particles", str(tmp_path / "noise0.tif"), str(tmp_path / "noise1.tif"),
                            "--out", str(out), "--no-progress"], left=[out])
    assert time.perf_counter() - t < 20
    assert "noise0.tif" in msg and "implausible" in msg and "threshold" in msg and "min radius" in msg
    assert "min_plausible_radius" in msg
    # the test is settable: max_particles refuses the small scene's 11 particles when set below
    msg = _refused(capsys, ["--particles", *frames, "--out", str(out), "--no-progress",
                            "--set", "segmentation.max_particles=5"], left=[out])
    assert "max_particles=5" in msg


def _log(path, t, f):
    np.savetxt(path, np.column_stack([t, f / 2, f / 2]), delimiter=",", header="time_s,a,b", comments="",
               fmt="%.4f")
    return str(path)


def test_meaningless_force_logs_are_refused(experiment, tmp_path, capsys):
    _, frames, force, _ = experiment
    out = tmp_path / "run.h5"
    base = ["--particles", *frames, "--out", str(out), "--no-progress"]
    t = np.arange(0, 450, 0.5)
    f = np.linspace(0, 10, len(t))
    msg = _refused(capsys, [*base, "--force", _log(tmp_path / "neg.csv", -t, f)], left=[out])
    assert "neg.csv" in msg and "goes back" in msg
    t1 = t.copy()
    t1[300] = -5.0
    msg = _refused(capsys, [*base, "--force", _log(tmp_path / "one.csv", t1, f)], left=[out])
    assert "one.csv" in msg and "-5" in msg
    t2 = t.copy()
    t2[[300, 301]] = t2[[301, 300]]
    assert "goes back" in _refused(capsys, [*base, "--force", _log(tmp_path / "swap.csv", t2, f)], left=[out])
    msg = _refused(capsys, [*base, "--force", _log(tmp_path / "neg0.csv", t - 10, f)], left=[out])
    assert "negative time" in msg
    msg = _refused(capsys, [*base, "--force", _log(tmp_path / "short.csv", t, f),
                            "--set", "force.frame_times=[60, 120, 240, 480, 960]"], left=[out])
    assert "short.csv" in msg and "does not cover frame 3" in msg
    (tmp_path / "junk.csv").write_bytes(b"\x00\xff" * 100)
    assert "junk.csv" in _refused(capsys, [*base, "--force", str(tmp_path / "junk.csv")], left=[out])
    msg = _refused(capsys, [*base, "--force", force, "--set", "force.time_column=7"], left=[out])
    assert "force" in msg


def test_a_failure_after_writing_began_says_what_was_kept(experiment, tmp_path, monkeypatch):
    import metrics

    scene, frames, force, _ = experiment

    def broken(*a, **k):
        raise ValueError("boom in the metrics")

    monkeypatch.setattr(metrics, "frame_observables", broken)
    out = tmp_path / "run.h5"
    with pytest.raises(ValueError, match=r"boom in the metrics .*keeps the particles .*--resume"):
        run_particles(frames[:2], out, config=demo_config(scene), force=None, progress=False)
    assert out.exists()


def test_demo_honours_set_and_refuses_unknown_keys(tmp_path, capsys):
    out = tmp_path / "demo"
    assert "[bogus]" in _refused(capsys, ["--demo", str(out), "--set", "bogus.key=1"], left=[out])
    assert "scene.n_steps" in _refused(capsys, ["--demo", str(out), "--set", "scene.n_steps=2.5"], left=[out])
    assert "grid.step" in _refused(capsys, ["--demo", str(out), "--set", "grid.step=abc"], left=[out])
    toml = tmp_path / "demo.toml"
    toml.write_text("[grid]\nstepz = 3\n")
    assert "grid.stepz" in _refused(capsys, ["--demo", str(out), "--config", str(toml)], left=[out])
    a_file = tmp_path / "FILE"
    a_file.write_text("x")
    assert "FILE" in _refused(capsys, ["--demo", str(a_file)])
    toml.write_text("[scene]\nn_steps = 1\nn_particles = 4\nbox_mm = [80, 60]\n[grid]\nstep = 9\n")
    assert main(["--demo", str(out), "--no-progress", "--config", str(toml), "--set", "dic.subset=19"]) == 0
    with h5py.File(out / "run.h5", "r") as f:
        cfg = json.loads(f.attrs["config"])
        assert cfg["grid"]["step"] == 9 and cfg["dic"]["subset"] == 19 and f.attrs["n_frames"] == 2
