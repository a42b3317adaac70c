"""``dic-run --report``: run files of several κ in one report (figures drawn from the files' data, fits,
table), runs that cannot be compared refused in one line each, Fig. 1b of a run's frame, and
``dic-run --demo --set scene.kappa=...``."""

from __future__ import annotations

import csv

import h5py
import numpy as np
import pytest

from metrics import figures as fg
from metrics import kappa as mk
from pipeline.cli import main
from pipeline.compare import report_config, report_runs
from pipeline.config import read_sections
from pipeline.fieldmap import downsampled_frame, draw_field_map
from pipeline.store import read_run
from tests import kappa_runs as kr

KAPPAS = (0.2, 0.4, 0.6, 0.8, 1.0)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("runs")
    return [kr.write_run(d / f"run_k{k:g}.h5", kr.summary(k, seed=3), kappa=k) for k in KAPPAS]


def test_report_of_run_files(runs, tmp_path, capsys):
    out = tmp_path / "report"
    assert main(["--report", *map(str, runs), "--out", str(out)]) == 0
    assert "report.md" in capsys.readouterr().out
    text = (out / "report.md").read_text()
    assert "5 runs, κ = 0.2, 0.4, 0.6, 0.8, 1" in text and "Z - Z_J = k (φ - φ_J)^α: k = 4." in text
    assert "saturation point κ_s = 0.8" in text and "Fits not made:\n\n- none" in text
    for name in (
        "fig2a_coordination",
        "fig2b_compaction",
        "fig3a_asphericity",
        "fig3b_contact_length",
        "fig4a_strain_pressure",
        "fig4b_strain_packing",
        "fig4c_strain_std",
        "fig3a_inset_asphericity_slope",
        "fig3b_inset_contact_length_slope",
        "fig4c_inset_vm_std_cutoff",
        "fig1c_force_strain",
    ):
        assert (out / f"{name}.png").stat().st_size > 1000 and (out / f"{name}.pdf").read_bytes()[
            :5
        ] == b"%PDF-"
        assert f"`{name}.png`" in text
    with open(out / "fits.csv") as fh:
        rows = list(csv.DictReader(fh))
    table = {(r["scope"], r["kappa"], r["quantity"]): r for r in rows}
    for k, path in zip(KAPPAS, runs, strict=True):  # per κ, from the run named in the row
        r = table[("run", f"{k:g}", "phi_max")]
        assert r["run"] == path.name and abs(float(r["value"]) - kr.phi_max(k)) <= 0.004 and not r["reason"]
        assert float(table[("run", f"{k:g}", "phi_J")]["value"]) == pytest.approx(kr.PHI_J + kr.JAM_OFFSET)
    assert abs(float(table[("joint", "", "power_law.alpha")]["value"]) - kr.ALPHA) <= 0.03
    assert abs(float(table[("saturation", "", "asphericity_slope.x_s")]["value"]) - kr.KAPPA_S) <= 0.1


def test_figures_draw_what_the_run_files_hold(runs, tmp_path):
    """The same figures through the library, checked against the run files read with h5py."""
    data = [read_run(p) for p in runs]
    comp = mk.fit_runs({r.kappa: r.summary for r in data}, jamming_pressure=kr.THRESHOLD, laws=kr.LAWS)
    ax = fg.plot_contact_length(comp.curves(), tmp_path / "f", formats=("png",)).figure.axes[0]
    for p in runs:
        with h5py.File(p, "r") as f:
            kappa = float(f.attrs["kappa"])
            phi, P, ell = (f["summary"][k][()] for k in ("phi", "P", "rel_contact_length"))
        i = int(np.argmax(P > kr.THRESHOLD))  # the jamming frame: the first above the threshold
        (ln,) = [x for x in ax.lines if x.get_gid() == f"data:{kappa:.3g}"]
        np.testing.assert_array_equal(ln.get_xdata(), phi[i + 1 :] - phi[i])
        np.testing.assert_array_equal(ln.get_ydata(), ell[i + 1 :])
        assert ln.get_label() == f"κ = {kappa:.3g}"


def _bad(capsys, argv) -> list[str]:
    assert main(argv) == 2
    return capsys.readouterr().err.strip().splitlines()


def test_runs_that_cannot_be_compared_are_refused(runs, tmp_path, capsys):
    d = tmp_path
    s = kr.summary(0.5)
    bad = {
        "incomplete": kr.write_run(d / "incomplete.h5", s, kappa=0.5, complete=False),
        "version": kr.write_run(d / "old.h5", s, kappa=0.3, version="0.0.1"),
        "pixel": kr.write_run(d / "pixel.h5", s, kappa=0.45, cfg=kr.config(pixel_size_mm=0.02)),
        "height": kr.write_run(d / "height.h5", s, kappa=0.55, cfg=kr.config(grain_height_mm=10.0)),
        "wall": kr.write_run(d / "wall.h5", s, kappa=0.65, cfg=kr.config(piston_wall="y_max")),
        "again": kr.write_run(d / "again.h5", s, kappa=0.4),
    }
    out = d / "out"
    err = _bad(capsys, ["--report", *map(str, runs), *map(str, bad.values()), "--out", str(out)])
    assert len(err) == len(bad) + 1 and "--allow-mixed" in err[-1]
    want = {
        "incomplete": "incomplete (2 of 33 frames complete)",
        "version": "written by granular-dic 0.0.1",
        "pixel": "metrics.pixel_size_mm = 0.02",
        "height": "metrics.grain_height_mm = 10.0",
        "wall": "metrics.piston_wall = 'y_max'",
        "again": "kappa 0.4 again (also run_k0.4.h5)",
    }
    for line, (name, text) in zip(err, want.items(), strict=False):
        assert line.startswith(f"dic-run: {bad[name]}: ") and text in line, (name, line)
    assert not out.exists()  # nothing written
    # allowed mixed: the report goes on with the others and names the ones left out (the CLI flag: below)
    text = report_runs([runs[1], *bad.values()], out, allow_mixed=True, formats=("png",)).read_text()
    assert "1 run, κ = 0.4" in text and all(f"- {p}: " in text for p in bad.values())
    # a file that is not a run, a missing one
    (d / "junk.h5").write_bytes(b"junk")
    err = _bad(
        capsys, ["--report", str(runs[0]), str(d / "junk.h5"), str(d / "missing.h5"), "--out", str(d / "o2")]
    )
    assert "junk.h5: not an HDF5 run file" in err[0] and "run file not found" in err[1]


def test_report_settings(runs, tmp_path, capsys):
    out = tmp_path / "o"
    # the kinds of a run were overridden: give κ by hand, one per run (as --set report.kappa=[0.25, 0.45] does)
    cfg = report_config(read_sections(None, ["report.kappa=[0.25, 0.45]"])["report"])
    assert "κ = 0.25, 0.45" in report_runs(runs[:2], out, config=cfg, formats=("png",)).read_text()
    assert (
        "2 values for 3 runs"
        in _bad(
            capsys, ["--report", *map(str, runs[:3]), "--out", str(out), "--set", "report.kappa=0.1,0.2"]
        )[0]
    )
    assert (
        "unknown config key report.kapa"
        in _bad(capsys, ["--report", str(runs[0]), "--out", str(out), "--set", "report.kapa=1"])[0]
    )
    assert (
        "not [dic]"
        in _bad(capsys, ["--report", str(runs[0]), "--out", str(out), "--set", "dic.subset=21"])[0]
    )
    assert "--out" in _bad(capsys, ["--report", str(runs[0])])[0]


def test_field_map_of_a_run_frame(tmp_path):
    """Fig. 1b from a run file and its frame images: the drawn data is the run's and the frame's."""
    run, truth = kr.write_field_run(tmp_path)
    d = draw_field_map(run, -1, tmp_path / "fig1b", formats=("png",), max_side=200)
    ax = d.figure.axes[0]
    imgs = {im.get_gid(): im for im in ax.images}
    frame, f = downsampled_frame(tmp_path / "frame_001.tif", max_side=200)
    assert f == 2 and frame.shape == (125, 165)
    x0, x1, y1, y0 = imgs["raw"].get_extent()
    j0, j1, i0, i1 = (int(round((v / (25.4 / 2400) + 0.5) / f)) for v in (x0, x1, y0, y1))
    np.testing.assert_array_equal(imgs["raw"].get_array(), frame[i0:i1, j0:j1])
    # the downsampled frame is the block mean of the frame (rounded)
    import tifffile

    full = tifffile.imread(tmp_path / "frame_001.tif").astype(float)
    np.testing.assert_allclose(frame, full.reshape(125, 2, 165, 2).mean(axis=(1, 3)), atol=0.51)
    field = np.ma.filled(imgs["field"].get_array().astype(float), np.nan)
    bl = [ln.get_xydata()[:-1] / (25.4 / 2400) for ln in ax.lines if ln.get_gid() == "boundary"]  # mm -> px
    vals = field[np.isfinite(field)]
    x_field = imgs["field"].get_extent()[0] / (25.4 / 2400)  # px: the field's side starts there
    n_right = 0
    for row, drawn in zip(truth[1], bl, strict=True):
        np.testing.assert_allclose(drawn, row["boundary"], rtol=1e-9)
        if (
            row["kind"] == "soft" and row["boundary"][:, 0].max() > x_field + 40
        ):  # its (uniform) value is drawn
            n_right += 1
            assert np.isclose(vals, row["vm"], rtol=0, atol=1e-12).sum() > 300
    assert n_right >= 1
    soft = np.array([r["vm"] for r in truth[1] if r["kind"] == "soft"])
    assert np.all(np.isclose(vals[:, None], soft[None], rtol=0, atol=1e-12).any(axis=1))  # and nothing else
    assert any(c.get_gid() == "contacts" for c in ax.collections)
    # the same through the command line, beside the κ figures of the run; an incomplete run left out
    out = tmp_path / "rep"
    other = kr.write_run(tmp_path / "stopped.h5", kr.summary(0.5), kappa=0.5, complete=False)
    assert main(["--report", str(run), str(other), "--out", str(out), "--frame", "1", "--allow-mixed"]) == 0
    assert (out / "fig1b_field_map_kappa0p75_frame1.png").stat().st_size > 1000
    text = (out / "report.md").read_text()
    assert (
        "`fig1b_field_map_kappa0p75_frame1.png`: Fig. 1b of κ = 0.75" in text
        and f"- {other}: incomplete" in text
    )


def test_demo_with_several_kappa(tmp_path, capsys):
    """``dic-run --demo DIR --set scene.kappa=0,1``: one experiment per κ (right κ even with one kind only), then
    the κ report."""
    argv = [
        "--demo",
        str(tmp_path),
        "--no-progress",
        "--set",
        "scene.model=kinematic",  # its force log jams in 3 steps: the report's reasons are known
        "--set",
        "scene.kappa=0,1",
        "--set",
        "scene.n_steps=3",
        "--set",
        "scene.box_mm=[90, 60]",
        "--set",
        "scene.n_particles=6",
    ]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert out.count("measured against true") == 2 and "kappa report" in out
    for k in (0, 1):
        with h5py.File(tmp_path / f"kappa_{k}" / "run.h5", "r") as f:
            assert f.attrs["kappa"] == k and len(f["particles"]["id"]) == 6
        assert (tmp_path / f"kappa_{k}" / "run_figures" / "fig1b_field_map.png").is_file()
    text = (tmp_path / "report" / "report.md").read_text()
    assert "2 runs, κ = 0, 1" in text and "κ = 0, compaction: kappa must be positive" in text
    # the true kinds went to the segmentation (a single grey level is otherwise all "soft")
    assert read_run(tmp_path / "kappa_0" / "run.h5").config["segmentation"]["kinds"].endswith("kinds.csv")
    assert (
        "unknown config key scene.kapa" in _bad(capsys, ["--demo", str(tmp_path), "--set", "scene.kapa=1"])[0]
    )
    assert "scene.kappa=[1.5]" in _bad(capsys, ["--demo", str(tmp_path), "--set", "scene.kappa=1.5"])[0]
    assert (
        "unknown config key dic.subsetz"
        in _bad(capsys, ["--demo", str(tmp_path), "--set", "dic.subsetz=3"])[0]
    )


def test_help_lists_the_demo_and_report_sections(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    text = capsys.readouterr().out
    assert "[scene]" in text and "[report]" in text and "n_particles" in text and "--allow-mixed" in text
