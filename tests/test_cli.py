"""The command line's pair modes: the pair demo runs and reports, --pair reads files, bad input gives one
clear line (the particle pipeline and ``--demo``: test_pipeline.py)."""

from __future__ import annotations

import numpy as np
import pytest
import tifffile

from pipeline.cli import main
from synthetic import speckle as sy


def test_pair_demo_reports_measured_against_true(tmp_path, capsys):
    assert main(["--pair-demo", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "displacement error: RMS" in out
    rms = float(out.split("displacement error: RMS")[1].split("px")[0])
    assert rms < 0.03
    data = np.loadtxt(tmp_path / "demo_result.csv", delimiter=",", skiprows=1)
    assert data.shape[1] == 11 and np.isfinite(data[:, 2]).mean() > 0.95
    assert (tmp_path / "demo_error.png").stat().st_size > 1000


def test_pair_writes_csv(tmp_path, capsys):
    ref, de, _ = sy.image_pair((120, 160), sy.translation(0.4, -0.2), noise=1.0, seed=3)
    tifffile.imwrite(tmp_path / "a.tif", ref)
    tifffile.imwrite(tmp_path / "b.tif", de)
    out = tmp_path / "r.csv"
    assert main(["--pair", str(tmp_path / "a.tif"), str(tmp_path / "b.tif"), "--step", "20", "--out", str(out)]) == 0
    d = np.loadtxt(out, delimiter=",", skiprows=1)
    ok = d[:, 9] == 0
    assert ok.mean() > 0.9
    np.testing.assert_allclose(d[ok, 2], 0.4, atol=0.02)
    np.testing.assert_allclose(d[ok, 3], -0.2, atol=0.02)


def test_missing_file_and_bad_setting_fail_clearly(tmp_path, capsys):
    with pytest.raises(SystemExit, match="not found"):
        main(["--pair", str(tmp_path / "nope.tif"), str(tmp_path / "nope2.tif")])
    tifffile.imwrite(tmp_path / "a.tif", np.zeros((50, 60), np.uint8))
    assert main(["--pair", str(tmp_path / "a.tif"), str(tmp_path / "a.tif"), "--subset", "30"]) == 2
    assert "subset" in capsys.readouterr().err
