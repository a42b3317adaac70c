"""Figures checked for content: the data each axis draws (read back from its matplotlib artists) equals the
data given, every curve is labelled with its κ, NaN points are never drawn and never dropped silently, the
fits drawn are the fits made, and Fig. 1b fills each soft grain up to its deformed boundary."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from matplotlib.collections import LineCollection
from matplotlib.image import imread
from matplotlib.path import Path as MplPath

from metrics import compaction_pressure, find_contacts
from metrics import figures as fg
from metrics import kappa as mk
from tests import kappa_runs as kr

KAPPAS = (0.2, 0.5, 0.8, 1.0)
NAN_AT = {0.5: ("asphericity_soft", 7), 0.8: ("vm_mean_soft", 12)}


@pytest.fixture(scope="module")
def drawn(tmp_path_factory):
    sums = {k: kr.summary(k, seed=5) for k in KAPPAS}
    for k, (key, i) in NAN_AT.items():
        sums[k][key][i] = np.nan  # a frame whose value is unknown
    comp = mk.fit_runs(sums, jamming_pressure=kr.THRESHOLD, laws=kr.LAWS)
    out = tmp_path_factory.mktemp("figures")
    return comp, fg.draw_letter_figures(comp, out), out


def data_lines(ax) -> dict[str, object]:
    return {ln.get_gid(): ln for ln in ax.lines if (ln.get_gid() or "").startswith("data:")}


def gid(kappa: float) -> str:
    return f"data:{kappa:.3g}"


def expected(comp, kappa, x, y, *, xscale=1.0, yscale=1.0, log=False):
    """What must be drawn for one κ: the run's frames after jamming, finite (and positive on log axes)."""
    s, rf = comp.summaries[kappa], comp.runs[kappa]
    a = rf.after
    cols = {
        "dphi": s["phi"][a] - rf.jamming.phi_J,
        "dz": s["Z"][a] - rf.jamming.Z_J,
        "P": s["P"][a],
        "a": s["asphericity_soft"][a],
        "l": s["rel_contact_length"][a],
        "c_mean": s["vm_mean_soft"][a],
        "c_std": s["vm_std_soft"][a],
    }
    xx, yy = cols[x] * xscale, cols[y] * yscale
    ok = np.isfinite(xx) & np.isfinite(yy)
    if log:
        ok &= (xx > 0) & (yy > 0)
    return xx[ok], yy[ok], int((~np.isfinite(xx) | ~np.isfinite(yy)).sum())


FIGS = {  # name -> x key, y key, x scale, y scale, log axes
    "fig2a_coordination": ("dphi", "dz", 1.0, 1.0, True),
    "fig2b_compaction": ("dphi", "P", 1.0, 1e-3, False),
    "fig3a_asphericity": ("P", "a", 1e-3, 1.0, False),
    "fig3b_contact_length": ("dphi", "l", 1.0, 1.0, False),
    "fig4a_strain_pressure": ("c_mean", "P", 1.0, 1e-3, False),
    "fig4b_strain_packing": ("c_mean", "dphi", 1.0, 1.0, False),
    "fig4c_strain_std": ("dphi", "c_std", 1.0, 1.0, False),
}


@pytest.mark.parametrize("name", list(FIGS))
def test_each_curve_is_its_runs_data(drawn, name):
    comp, figs, out = drawn
    x, y, xs, ys, log = FIGS[name]
    d = figs.drawn[name]
    assert [p.name for p in d] == [f"{name}.png", f"{name}.pdf"]
    assert imread(d[0]).shape[0] > 200 and d[1].read_bytes()[:5] == b"%PDF-"
    ax = d.figure.axes[0]
    assert (ax.get_xscale(), ax.get_yscale()) == (("log", "log") if log else ("linear", "linear"))
    lines = data_lines(ax)
    assert sorted(lines) == sorted(gid(k) for k in KAPPAS)  # one curve per κ
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    for k in KAPPAS:
        ln = lines[gid(k)]
        ex, ey, n_nan = expected(comp, k, x, y, xscale=xs, yscale=ys, log=log)
        np.testing.assert_array_equal(ln.get_xdata(), ex)
        np.testing.assert_array_equal(ln.get_ydata(), ey)
        assert np.all(np.isfinite(ln.get_xydata()))  # no NaN drawn
        assert ln.get_label().startswith(f"κ = {k:.3g}") and ln.get_label() in legend
        if n_nan:  # dropped, but not silently: in the label and in the notes
            assert f"({n_nan} NaN not drawn)" in ln.get_label()
            assert any(n.startswith(f"κ = {k:.3g}: {n_nan} NaN") for n in d.notes), d.notes
    assert len(d.notes) == sum(1 for k in KAPPAS if expected(comp, k, x, y)[2])


def test_the_fits_drawn_are_the_fits_made(drawn):
    comp, figs, _ = drawn
    fit = {n: {ln.get_gid(): ln for ln in figs.drawn[n].figure.axes[0].lines} for n in figs.drawn}
    # 2a: the joint power law, quoted in the legend
    ln = fit["fig2a_coordination"]["fit"]
    np.testing.assert_allclose(ln.get_ydata(), comp.power_law.predict(ln.get_xdata()))
    assert (
        f"$\\alpha$ = {comp.power_law['alpha']:.2f} ± {comp.power_law.stderr['alpha']:.2f}" in ln.get_label()
    )
    # 2b: eq. (1) per κ with that run's phi_J, Z_J, the joint k and its fitted phi_max
    for k, rf in comp.runs.items():
        ln = fit["fig2b_compaction"][f"eq1:{k:.3g}"]
        p = dict(rf.compaction.fixed, **rf.compaction.params)
        np.testing.assert_allclose(
            ln.get_ydata(), compaction_pressure(rf.jamming.phi_J + ln.get_xdata(), **p) / 1e3
        )
        assert p["k"] == comp.power_law["k"] and f"κ = {k:.3g}" in ln.get_label()
        # 3a, 3b: each run's linear laws
        ln = fit["fig3a_asphericity"][f"fit:{k:.3g}"]
        np.testing.assert_allclose(ln.get_ydata(), rf.asphericity.predict(ln.get_xdata() * 1e3))
        ln = fit["fig3b_contact_length"][f"fit:{k:.3g}"]
        np.testing.assert_allclose(ln.get_ydata(), rf.contact_length.predict(ln.get_xdata()))
    # 4a, 4b: the joint cross-over and its band
    c = comp.crossover
    for name in ("fig4a_strain_pressure", "fig4b_strain_packing"):
        ax = figs.drawn[name].figure.axes[0]
        assert fit[name]["C_c"].get_xdata()[0] == c.C_c
        band = next(p for p in ax.patches if p.get_gid() == "C_c band")
        np.testing.assert_allclose(
            [band.get_x(), band.get_x() + band.get_width()], [c.C_c - c.C_c_stderr, c.C_c + c.C_c_stderr]
        )
    ln = fit["fig4b_strain_packing"]["fit"]
    np.testing.assert_allclose(ln.get_ydata(), c.small_strain.predict(ln.get_xdata()))
    # 4c: the joint linear law, up to the largest cut-off
    ln = fit["fig4c_strain_std"]["fit"]
    v = comp.vm_std_linear
    np.testing.assert_allclose(ln.get_ydata(), v["intercept"] + v["slope"] * ln.get_xdata())
    assert ln.get_xdata().max() == pytest.approx(max(r.vm_std["x_end"] for r in comp.runs.values()))


@pytest.mark.parametrize(
    "name,quantity",
    [
        ("fig3a_inset_asphericity_slope", "asphericity_slope"),
        ("fig3b_inset_contact_length_slope", "contact_length_slope"),
        ("fig4c_inset_vm_std_cutoff", "vm_std_cutoff"),
    ],
)
def test_insets_are_figures_of_their_own(drawn, name, quantity):
    comp, figs, _ = drawn
    ax = figs.drawn[name].figure.axes[0]
    ser = comp.series[quantity]
    pts = next(ln for ln in ax.lines if ln.get_gid() == "data:series")
    np.testing.assert_array_equal(pts.get_xdata(), KAPPAS)
    np.testing.assert_array_equal(pts.get_ydata(), [comp.runs[k].quantities()[quantity][0] for k in KAPPAS])
    sat = next(ln for ln in ax.lines if ln.get_gid() == "saturation")
    assert sat.get_xdata()[0] == ser.saturation["x_s"] and "saturation" in sat.get_label()
    assert ax.get_xlabel() == r"$\kappa$"


def test_an_inset_inside_its_figure(drawn, tmp_path):
    comp = drawn[0]
    ser = comp.series["asphericity_slope"]
    d = fg.plot_asphericity(comp.curves(), tmp_path / "a", inset=ser, formats=("png",))
    (sub,) = d.figure.axes[0].child_axes
    pts = next(ln for ln in sub.lines if ln.get_gid() == "data:series")
    np.testing.assert_array_equal(pts.get_xydata(), np.column_stack([ser.kappa, ser.value]))


def test_nan_is_logged_and_a_curve_without_points_is_named(tmp_path, caplog):
    curves = {
        0.3: {"eps": [0.0, 0.01, np.nan, 0.03], "f": [0.0, 1.0, 2.0, np.nan]},
        0.7: {"eps": [np.nan, np.nan], "f": [1.0, 2.0]},
    }
    with caplog.at_level(logging.INFO, logger="metrics.figures"):
        d = fg.plot_force_strain(curves, tmp_path / "f", formats=("png",))
    lines = data_lines(d.figure.axes[0])
    assert lines["data:0.3"].get_label() == "κ = 0.3 (2 NaN not drawn)"
    np.testing.assert_array_equal(lines["data:0.3"].get_xydata(), [[0.0, 0.0], [0.01, 1.0]])
    assert (
        lines["data:0.7"].get_label() == "κ = 0.7 (no point to draw)"
        and len(lines["data:0.7"].get_xdata()) == 0
    )
    assert len(d.notes) == 2 and all(n in caplog.text for n in d.notes)
    # a run with no value at all on the axes (one that never jams, in the kappa report): named the same way
    d = fg.plot_force_strain({0.0: {"eps": [], "f": []}, 0.5: {"eps": [0.0, 0.01], "f": [0.0, 1.0]}},
                             tmp_path / "e", formats=("png",))
    lines = data_lines(d.figure.axes[0])
    assert lines["data:0"].get_label() == "κ = 0 (no point to draw)" and lines["data:0.5"].get_label() == "κ = 0.5"
    # on log axes, points that are not positive are dropped and named the same way
    d = fg.plot_coordination(
        {0.5: {"dphi": [0.0, 0.01, 0.02], "dz": [0.0, 0.1, -0.1]}}, tmp_path / "c", formats=("png",)
    )
    assert data_lines(d.figure.axes[0])["data:0.5"].get_label() == "κ = 0.5 (2 not positive not drawn)"
    d = fg.plot_coordination(
        {0.5: {"dphi": [-0.01, 0.0], "dz": [0.1, 0.2]}}, tmp_path / "c0", formats=("png",)
    )
    assert d.notes == ["κ = 0.5: 2 not positive of 2 points of dz against dphi not drawn"]  # drawn, empty


def test_missing_curve_key_is_reported(tmp_path):
    with pytest.raises(KeyError, match="'f'"):
        fg.plot_force_strain({0.5: {"eps": [0, 1]}}, tmp_path / "x")


def test_one_run_and_no_jamming(tmp_path):
    """One run: no κ series figure (named); a run without a jamming point: no curve, and the caption says so."""
    s = kr.summary(0.5)
    one = fg.draw_letter_figures(
        mk.fit_runs({0.5: s}, jamming_pressure=kr.THRESHOLD), tmp_path / "one", formats=("png",)
    )
    assert (
        "two runs or more" in one.skipped["fig3a_inset_asphericity_slope"]
        and "fig2a_coordination" in one.drawn
    )
    none = mk.fit_runs({0.5: dict(s, P=np.full(s["P"].size, np.nan))})
    res = fg.draw_letter_figures(none, tmp_path / "none", formats=("png",), insets=False)
    assert list(res.drawn) == ["fig1c_force_strain"] and "jamming point" in res.skipped["fig2a_coordination"]
    both = mk.fit_runs({0.5: s, 1.0: dict(s, P=np.full(s["P"].size, np.nan))}, jamming_pressure=kr.THRESHOLD)
    res = fg.draw_letter_figures(both, tmp_path / "both", formats=("png",), insets=False)
    assert "no curve for κ = 1 (no jamming point)" in res.captions["fig2a_coordination"]


# ------------------------------------------------------------------------------------------ Fig. 1b


def _grains():
    """Three soft grains with a known, uniform von Mises value each, one rigid; DIC points well inside."""
    rng = np.random.default_rng(2)
    out = []
    for i, (cx, cy, r) in enumerate(
        [(60.0, 60.0, 40.0), (141.0, 60.0, 40.0), (60.0, 148.0, 45.0), (150.0, 150.0, 45.0)]
    ):
        t = np.linspace(0, 2 * np.pi, 300, endpoint=False)
        b = np.column_stack([cx + r * np.cos(t), cy + 1.02 * r * np.sin(t)])
        rr, th = (r - 9.0) * np.sqrt(rng.uniform(0, 1, 150)), rng.uniform(0, 2 * np.pi, 150)
        pts = np.column_stack([cx + rr * np.cos(th), cy + rr * np.sin(th)])
        vm = np.full(150, 0.99 - 0.005 * i)
        vm[:5] = np.nan  # failed points
        out.append({"boundary": b, "rigid": i == 1, "points": pts, "vm": vm})
    return out


def _cols_rows(im, f: int, s: float) -> tuple[slice, slice]:
    """The coarse pixels an image artist holds, from its extent (mm) and the factor."""
    x0, x1, y1, y0 = im.get_extent()
    j = [int(round((v / s + 0.5) / f)) for v in (x0, x1)]
    i = [int(round((v / s + 0.5) / f)) for v in (y0, y1)]
    return slice(*i), slice(*j)


def test_field_map_fills_each_grain_to_its_boundary(tmp_path):
    parts = _grains()
    f, s = 2, 0.1
    image = np.arange(110 * 120, dtype=np.uint16).reshape(110, 120)  # a frame of 220 x 240 px, downsampled
    contacts = find_contacts([p["boundary"] for p in parts], tolerance=3.0)
    assert contacts.n_contacts >= 2
    d = fg.plot_field_map(
        parts, tmp_path / "fig1b", image=image, factor=f, contacts=contacts, pixel_size_mm=s
    )
    ax = d.figure.axes[0]
    imgs = {im.get_gid(): im for im in ax.images}
    rows, cols = _cols_rows(imgs["raw"], f, s)
    np.testing.assert_array_equal(imgs["raw"].get_array(), image[rows, cols])  # the raw frame, on the left
    frows, fcols = _cols_rows(imgs["field"], f, s)
    assert frows == rows and fcols.start == cols.stop  # the field takes over where the frame stops
    b_all = np.concatenate([p["boundary"] for p in parts])
    assert cols.start * f <= b_all[:, 0].min() and fcols.stop * f >= b_all[:, 0].max()  # every grain in view
    assert abs(cols.stop * f - b_all[:, 0].mean()) < 0.2 * np.ptp(b_all[:, 0])  # split near the middle
    field = np.ma.filled(imgs["field"].get_array().astype(float), np.nan)
    jj, ii = np.meshgrid(np.arange(fcols.start, fcols.stop), np.arange(frows.start, frows.stop))
    centres = np.column_stack([f * jj.ravel() + 0.5, f * ii.ravel() + 0.5])  # coarse pixel centres, frame px
    covered = np.zeros(field.size, bool)
    for p in parts:
        inside = MplPath(p["boundary"]).contains_points(centres)
        covered |= inside
        if p["rigid"]:
            assert np.all(np.isnan(field.ravel()[inside]))
        elif inside.any():  # every coarse pixel inside the boundary, the band beyond the DIC points too
            np.testing.assert_allclose(field.ravel()[inside], np.nanmax(p["vm"]), rtol=0, atol=1e-12)
    assert np.all(np.isnan(field.ravel()[~covered]))
    assert covered.sum() > 1000
    # boundaries red over everything, in mm; rigid grains blue (opaque right, tinted left); contacts white
    bl = [ln for ln in ax.lines if ln.get_gid() == "boundary"]
    assert len(bl) == 4
    for ln, p in zip(bl, parts, strict=True):
        np.testing.assert_allclose(ln.get_xydata()[:-1], p["boundary"] * s)
        assert ln.get_color() == "#d62728"
    assert sum(pa.get_gid() == "rigid" for pa in ax.patches) == 2
    seg = next(c for c in ax.collections if isinstance(c, LineCollection) and c.get_gid() == "contacts")
    assert len(seg.get_segments()) == len([a for a in contacts.arcs if len(a) >= 2])
    assert d.notes == [] and imread(d[0]).shape[1] >= 1000


def test_field_map_without_image_and_with_lost_grains(tmp_path):
    parts = _grains()
    parts[2] = dict(parts[2], boundary=np.full((300, 2), np.nan))  # its boundary could not be placed
    parts[3] = dict(parts[3], vm=np.full(150, np.nan))  # no valid von Mises value
    d = fg.plot_field_map(parts, tmp_path / "m", formats=("png",))
    assert "particle 2: no deformed boundary, not drawn" in d.notes
    assert "soft particle 2: no valid von Mises value, left unfilled" in d.notes  # (numbered among the drawn)
    assert any("no frame image" in n for n in d.notes)
    assert [im.get_gid() for im in d.figure.axes[0].images] == ["field"]


def test_field_map_of_a_500_mpx_frame_is_legible(tmp_path):
    """A 25 500 x 19 100 px frame (2400 dpi) is drawn ~2300 px wide: a 20 mm grain spans ~170 drawn pixels,
    and the PNG has at least one dot per drawn pixel."""
    shape = (19100, 25500)
    f = fg.field_map_factor(shape)
    assert f == 11 and 20.0 * 2400 / 25.4 / f >= 150
    cols = shape[1] // f
    t = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    r = 945.0  # one row of grains across the frame (a band of it, to keep the test small)
    parts = [
        {"boundary": np.column_stack([cx + r * np.cos(t), 1000.0 + r * np.sin(t)]), "rigid": True}
        for cx in np.arange(1000.0, 25000.0, 1900.0)
    ]
    d = fg.plot_field_map(
        parts, tmp_path / "big", image=np.zeros((2000 // f, cols), np.uint8), factor=f, formats=("png",)
    )
    assert imread(d[0]).shape[1] >= 0.95 * cols  # the grains' extent: ~97 % of the frame's width


@pytest.mark.parametrize("seed", range(3))
def test_field_raster_inside_test_is_matplotlibs(seed):
    """The fill-then-band test of which coarse pixels a boundary holds gives matplotlib's pixels, for star
    polygons of 3-400 vertices, self-intersecting ones included, on grids of 1-4 px."""
    rng = np.random.default_rng(seed)
    for trial in range(60):
        n = int(rng.integers(3, 400))
        ang = rng.random(n) * 2 * np.pi if trial % 4 == 3 else np.sort(rng.random(n)) * 2 * np.pi
        r = rng.uniform(5, 60) * (1 + 0.3 * rng.random(n))
        c = rng.uniform(0, 80, 2)
        b = np.column_stack([c[0] + r * np.cos(ang), c[1] + r * np.sin(ang)])
        f = int(rng.integers(1, 5))
        half = (f - 1) / 2
        j0, i0 = np.maximum(np.floor((b.min(0) - half) / f).astype(int), 0)
        j1, i1 = np.ceil((b.max(0) - half) / f).astype(int) + 1
        jj, ii = np.meshgrid(np.arange(j0, j1), np.arange(i0, i1))
        centres = np.column_stack([f * jj.ravel() + half, f * ii.ravel() + half])
        got = fg._centres_inside(b, centres, (b - half) / f - (j0, i0), (i1 - i0, j1 - j0))
        assert np.array_equal(got, MplPath(b).contains_points(centres))
