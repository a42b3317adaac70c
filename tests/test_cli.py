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


def test_pair_reads_colour_and_16_bit_files_by_the_frame_rule(tmp_path, capsys):
    """--pair reads images through dic.frames like every frame: an RGB PNG of a grey pair gives the grey
    pair's result (luma of equal channels is the grey value), a 16-bit TIFF keeps its depth."""
    import cv2

    ref, de, _ = sy.image_pair((120, 160), sy.translation(0.4, -0.2), noise=1.0, seed=3)
    tifffile.imwrite(tmp_path / "a.tif", ref)
    tifffile.imwrite(tmp_path / "b.tif", de)
    cv2.imwrite(str(tmp_path / "a.png"), np.dstack([ref] * 3))
    cv2.imwrite(str(tmp_path / "b.png"), np.dstack([de] * 3))
    tifffile.imwrite(tmp_path / "a16.tif", ref.astype(np.uint16) * 257)
    tifffile.imwrite(tmp_path / "b16.tif", de.astype(np.uint16) * 257)
    out = {}
    for name, (a, b) in {"grey": ("a.tif", "b.tif"), "rgb": ("a.png", "b.png"), "16": ("a16.tif", "b16.tif")}.items():
        csv = tmp_path / f"{name}.csv"
        assert main(["--pair", str(tmp_path / a), str(tmp_path / b), "--step", "20", "--out", str(csv)]) == 0
        out[name] = np.loadtxt(csv, delimiter=",", skiprows=1)
    np.testing.assert_array_equal(out["rgb"], out["grey"])
    np.testing.assert_allclose(out["16"][:, 2:4], out["grey"][:, 2:4], atol=1e-6)  # ZNSSD: scale-free
