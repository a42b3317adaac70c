"""The letter's figures, drawn with matplotlib's object API on the Agg canvas (no pyplot, no global state).

Every function takes plain arrays, writes one file per format (PNG and PDF by default) next to ``path``
(whose suffix is replaced) and returns a `Drawn`: the paths written, the matplotlib ``Figure`` (so a notebook
or a test can read the drawn data back from its artists) and the notes of what was not drawn.

Curves of several runs are passed as ``curves: Mapping[float, Mapping[str, ArrayLike]]`` keyed by the
softness ratio κ, one curve per κ (`metrics.kappa.Comparison.curves` makes them from run summaries); the keys
each function reads are listed in its docstring. Every data curve is labelled ``κ = <value>`` and carries the
gid ``data:<κ>``; fitted laws carry ``fit``, ``fit:<κ>`` or ``eq1:<κ>``. Points that cannot be drawn (NaN, or
not positive on a log axis) are dropped, never silently: the legend entry says how many, the module logger
logs it and `Drawn.notes` lists it (the reports print these notes under the figure).

A κ series (an inset of the letter) is a `metrics.kappa.KappaSeries` or a mapping with keys ``"kappa"``,
``"value"``, optional ``"stderr"``, optional ``"fit"`` (a `FitResult`, e.g. from `fit_saturation`) and
optional ``"label"``.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from matplotlib import colormaps
from matplotlib.collections import LineCollection
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle
from matplotlib.path import Path as MplPath
from scipy.spatial import cKDTree

from metrics.kappa import Comparison, KappaSeries
from metrics.laws import Crossover, FitResult, compaction_pressure

logger = logging.getLogger(__name__)

__all__ = [
    "Drawn",
    "LetterFigures",
    "plot_force_strain",
    "plot_coordination",
    "plot_compaction",
    "plot_asphericity",
    "plot_contact_length",
    "plot_strain_pressure",
    "plot_strain_packing",
    "plot_strain_std",
    "plot_kappa_series",
    "plot_field_map",
    "field_raster",
    "field_map_factor",
    "draw_letter_figures",
]

Curves = Mapping[float, Mapping[str, Any]]
Series = KappaSeries | Mapping[str, Any]

_RIGID_COLOUR = "#2b6cd4"
_BOUNDARY_COLOUR = "#d62728"
#: side, in coarse pixels, of a field map drawn from a frame (`field_map_factor`): a 25 500 px wide scanner
#: frame is drawn ~2300 px wide, its 20 mm grains ~170 px across
FIELD_MAP_SIDE = 2400


class Drawn(list):
    """The paths a figure function wrote (a list of Path), with the figure and its notes.

    Attributes
    ----------
    figure : matplotlib.figure.Figure
        The figure drawn (read its artists to check what was plotted).
    notes : list of str
        What could not be drawn and why (NaN points, empty curves, missing inputs).
    """

    def __init__(self, paths: Iterable[Path], figure: Figure, notes: Sequence[str]):
        super().__init__(paths)
        self.figure = figure
        self.notes = list(notes)


def _colours(kappas: Iterable[float]) -> dict[float, Any]:
    ks = sorted(kappas)
    cmap = colormaps["viridis"]
    return {k: cmap(0.9 * i / max(len(ks) - 1, 1)) for i, k in enumerate(ks)}


def _label(kappa: float) -> str:
    return f"κ = {kappa:.3g}"


def _get(curve: Mapping[str, Any], key: str, kappa: float) -> np.ndarray:
    if key not in curve:
        raise KeyError(f"curve for kappa={kappa} has no {key!r} (keys: {sorted(curve)})")
    return np.asarray(curve[key], dtype=np.float64).ravel()


def _save(
    fig: Figure,
    path: str | Path,
    formats: Sequence[str],
    notes: Sequence[str],
    *,
    dpi: float = 150,
    tight: bool = False,
) -> Drawn:
    base = Path(path)
    base.parent.mkdir(parents=True, exist_ok=True)
    out = []
    for fmt in formats:
        p = base.with_suffix("." + fmt.lstrip("."))
        fig.savefig(p, dpi=dpi, bbox_inches="tight" if tight else None)
        out.append(p)
    logger.debug("wrote %s", ", ".join(map(str, out)))
    return Drawn(out, fig, notes)


def _new(figsize=(4.6, 3.6)) -> tuple[Figure, Any]:
    fig = Figure(figsize=figsize, layout="constrained")
    return fig, fig.add_subplot()


def _note(notes: list[str], text: str) -> None:
    logger.info("figure: %s", text)
    notes.append(text)


def _plot_curves(
    ax,
    curves: Curves,
    xkey: str,
    ykey: str,
    notes: list[str],
    *,
    xscale: float = 1.0,
    yscale: float = 1.0,
    log: bool = False,
    marker: str = "o",
    line: bool = True,
) -> None:
    """One curve per κ; the points that cannot be drawn are counted in the label and in ``notes``."""
    colours = _colours(curves)
    for kappa in sorted(curves):
        x = _get(curves[kappa], xkey, kappa) * xscale
        y = _get(curves[kappa], ykey, kappa) * yscale
        if x.shape != y.shape:
            raise ValueError(f"curve for kappa={kappa}: {xkey!r} has {x.size} values, {ykey!r} {y.size}")
        ok = np.isfinite(x) & np.isfinite(y)
        label = _label(kappa)
        n_nan = int((~ok).sum())
        n_neg = 0
        if log:
            n_neg = int((ok & ((x <= 0) | (y <= 0))).sum())
            ok &= (x > 0) & (y > 0)
        dropped = []
        if n_nan:
            dropped.append(f"{n_nan} NaN")
        if n_neg:
            dropped.append(f"{n_neg} not positive")
        if dropped:
            text = " and ".join(dropped)
            label += f" ({text} not drawn)" if ok.any() else " (no point to draw)"
            _note(notes, f"{_label(kappa)}: {text} of {x.size} points of {ykey} against {xkey} not drawn")
        elif not x.size:  # a run with nothing on these axes (e.g. one that never jams): said in its label
            label += " (no point to draw)"
        ax.plot(
            x[ok],
            y[ok],
            marker=marker,
            ms=3,
            lw=0.8 if line else 0,
            color=colours[kappa],
            label=label,
            gid=f"data:{kappa:.3g}",
        )


def _legend(ax, **kw) -> None:
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, frameon=False, **kw)


def _series_arrays(series: Series) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, FitResult | None, str]:
    if isinstance(series, KappaSeries):
        return series.kappa, series.value, series.stderr, series.saturation, series.quantity
    k = np.asarray(series["kappa"], dtype=np.float64)
    v = np.asarray(series["value"], dtype=np.float64)
    e = series.get("stderr")
    return (
        k,
        v,
        None if e is None else np.asarray(e, dtype=np.float64),
        series.get("fit"),
        series.get("label", ""),
    )


def _draw_series(ax, series: Series, notes: list[str], *, fontsize: float = 8) -> None:
    k, v, e, fit, _ = _series_arrays(series)
    ok = np.isfinite(k) & np.isfinite(v)
    if (~ok).any():
        _note(notes, f"{int((~ok).sum())} of {k.size} kappa values without a value, not drawn")
    err = None if e is None else np.where(np.isfinite(e), e, 0.0)[ok]
    ax.errorbar(k[ok], v[ok], yerr=err, fmt="o", ms=4, color="k", gid="data:series")
    if isinstance(fit, FitResult) and ok.any():
        kk = np.linspace(k[ok].min(), k[ok].max(), 200)
        ax.plot(kk, fit.predict(kk), "--", color="0.4", lw=1, gid="fit")
        if fit.model == "saturation":
            xs, dxs = fit["x_s"], fit.stderr["x_s"]
            if np.isfinite(dxs):
                ax.axvspan(xs - dxs, xs + dxs, color="0.9", zorder=0)
            ax.axvline(
                xs,
                color="0.5",
                ls=":",
                lw=1,
                gid="saturation",
                label=rf"saturation $\kappa_s$ = {xs:.2f} ± {dxs:.2f}",
            )
    ax.set_xlabel(r"$\kappa$", fontsize=fontsize)
    ax.tick_params(labelsize=fontsize - 1)


def _inset(ax, inset: Series | None, notes: list[str], *, loc=(0.6, 0.12, 0.36, 0.32)) -> None:
    if inset is None:
        return
    sub = ax.inset_axes(loc)
    _draw_series(sub, inset, notes, fontsize=7)
    sub.set_ylabel(_series_arrays(inset)[4], fontsize=7, labelpad=1)


# ------------------------------------------------------------------------------------------ Figs. 1c-4c


def plot_force_strain(curves: Curves, path: str | Path, *, formats: Sequence[str] = ("png", "pdf")) -> Drawn:
    """Letter Fig. 1c: global force ``f`` (N) against global strain ``ε``.

    Parameters
    ----------
    curves : mapping of κ to mapping with ``"eps"`` (K,) and ``"f"`` (K,) in N
    path : str or Path
        Output path; its suffix is replaced by each format.
    formats : sequence of str, default ("png", "pdf")

    Returns
    -------
    Drawn
    """
    fig, ax = _new()
    notes: list[str] = []
    _plot_curves(ax, curves, "eps", "f", notes, marker=".")
    ax.set_xlabel(r"$\varepsilon$")
    ax.set_ylabel("f (N)")
    _legend(ax)
    return _save(fig, path, formats, notes)


def plot_coordination(
    curves: Curves, path: str | Path, *, fit: FitResult | None = None, formats: Sequence[str] = ("png", "pdf")
) -> Drawn:
    """Letter Fig. 2a: ``Z - Z_J`` against ``φ - φ_J``, log-log, with the fitted power law.

    Parameters
    ----------
    curves : mapping of κ to mapping with ``"dphi"`` and ``"dz"`` (K,)
        Non-positive values cannot be drawn on log axes: they are dropped and noted.
    path : str or Path
    fit : FitResult, optional
        A `fit_power_law` result (the joint one over all runs), drawn dashed and quoted in the legend.
    formats : sequence of str

    Returns
    -------
    Drawn
    """
    fig, ax = _new()
    notes: list[str] = []
    _plot_curves(ax, curves, "dphi", "dz", notes, log=True, line=False)
    ax.set_xscale("log")
    ax.set_yscale("log")
    if not any(len(ln.get_xdata()) for ln in ax.lines):  # log axes need a range: the letter's
        ax.set_xlim(1e-3, 0.3)
        ax.set_ylim(1e-2, 3.0)
        ax.text(
            0.5, 0.5, "no point with φ > φ_J and Z > Z_J", transform=ax.transAxes, ha="center", color="0.4"
        )
    if fit is not None:
        xs = (
            np.concatenate([ln.get_xdata() for ln in ax.lines]) if ax.lines else np.zeros(0)
        )  # the points drawn
        if xs.size:
            xx = np.geomspace(xs.min(), xs.max(), 100)
            a, da, kk, dk = fit["alpha"], fit.stderr["alpha"], fit["k"], fit.stderr["k"]
            ax.plot(
                xx,
                fit.predict(xx),
                "k--",
                lw=1,
                gid="fit",
                label=rf"$k(\phi-\phi_J)^\alpha$: $\alpha$ = {a:.2f} ± {da:.2f}, k = {kk:.2f} ± {dk:.2f}",
            )
    ax.set_xlabel(r"$\phi-\phi_J$")
    ax.set_ylabel(r"$Z-Z_J$")
    _legend(ax)
    return _save(fig, path, formats, notes)


def plot_compaction(
    curves: Curves,
    path: str | Path,
    *,
    models: Mapping[float, Mapping[str, float]] | None = None,
    formats: Sequence[str] = ("png", "pdf"),
) -> Drawn:
    """Letter Fig. 2b: stress ``P`` (kPa) against ``φ - φ_J``, with equation (1) per κ.

    Parameters
    ----------
    curves : mapping of κ to mapping with ``"dphi"`` (K,) and ``"P"`` (K,) in Pa
    path : str or Path
    models : mapping of κ to parameters of `compaction_pressure`, optional
        Drawn as a solid line in the curve's colour (gid ``eq1:<κ>``) from jamming to the last point; the
        parameters must include ``phi_J`` (or ``phi_0``).
    formats : sequence of str

    Returns
    -------
    Drawn
    """
    fig, ax = _new()
    notes: list[str] = []
    _plot_curves(ax, curves, "dphi", "P", notes, yscale=1e-3, line=False)
    colours = _colours(curves)
    for kappa, params in (models or {}).items():
        if kappa not in curves:
            continue
        p = dict(params)
        phi_j = p.get("phi_J", p.get("phi_0"))
        x = _get(curves[kappa], "dphi", kappa)
        xmax = np.nanmax(x) if np.isfinite(x).any() else 0.0
        xx = np.linspace(0.0, xmax, 200)
        ax.plot(
            xx,
            compaction_pressure(phi_j + xx, **p) / 1e3,
            "-",
            color=colours[kappa],
            lw=1,
            gid=f"eq1:{kappa:.3g}",
            label=f"_eq. (1), {_label(kappa)}",
        )
    if models:
        ax.plot([], [], "-", color="0.3", lw=1, label="eq. (1)")
    ax.set_xlabel(r"$\phi-\phi_J$")
    ax.set_ylabel("P (kPa)")
    _legend(ax)
    return _save(fig, path, formats, notes)


def _linear_fits(
    ax, curves: Curves, fits: Mapping[float, FitResult] | None, xkey: str, *, xscale=1.0
) -> None:
    """Each κ's fitted straight line, dashed in the curve's colour, over that curve's x range."""
    colours = _colours(curves)
    for kappa, fit in (fits or {}).items():
        if kappa not in curves or fit is None:
            continue
        x = _get(curves[kappa], xkey, kappa)
        x = x[np.isfinite(x)]
        if x.size:
            xx = np.linspace(x.min(), x.max(), 50)
            ax.plot(
                xx * xscale,
                fit.predict(xx),
                "--",
                color=colours[kappa],
                lw=0.8,
                gid=f"fit:{kappa:.3g}",
                label=f"_fit, {_label(kappa)}",
            )


def _linear_laws(curves, path, xkey, ykey, xlabel, ylabel, fits, inset, formats, *, xscale=1.0) -> Drawn:
    """Figs. 3a-b: one curve per κ, each κ's linear law dashed, an optional inset."""
    fig, ax = _new()
    notes: list[str] = []
    _plot_curves(ax, curves, xkey, ykey, notes, xscale=xscale)
    _linear_fits(ax, curves, fits, xkey, xscale=xscale)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    _legend(ax, loc="upper left")
    _inset(ax, inset, notes, loc=(0.58, 0.12, 0.38, 0.3))
    return _save(fig, path, formats, notes)


def plot_asphericity(
    curves: Curves,
    path: str | Path,
    *,
    fits: Mapping[float, FitResult] | None = None,
    inset: Series | None = None,
    formats: Sequence[str] = ("png", "pdf"),
) -> Drawn:
    """Letter Fig. 3a: mean asphericity of the soft particles ``<a>`` against ``P`` (kPa).

    Parameters
    ----------
    curves : mapping of κ to mapping with ``"P"`` (Pa) and ``"a"`` (K,)
    path : str or Path
    fits : mapping of κ to FitResult, optional
        Each κ's linear law ``<a>(P)`` (P in Pa), drawn dashed.
    inset : κ series, optional
        The slope of ``<a>`` against ``P`` per κ (module docstring), drawn inside the figure.
    formats : sequence of str

    Returns
    -------
    Drawn
    """
    return _linear_laws(
        curves, path, "P", "a", "P (kPa)", r"$\langle a\rangle$", fits, inset, formats, xscale=1e-3
    )


def plot_contact_length(
    curves: Curves,
    path: str | Path,
    *,
    fits: Mapping[float, FitResult] | None = None,
    inset: Series | None = None,
    formats: Sequence[str] = ("png", "pdf"),
) -> Drawn:
    """Letter Fig. 3b: mean relative contact length ``<l>`` against ``φ - φ_J``.

    Parameters
    ----------
    curves : mapping of κ to mapping with ``"dphi"`` and ``"l"`` (K,)
    path : str or Path
    fits : mapping of κ to FitResult, optional
        Each κ's linear law ``<l>(φ - φ_J)``, drawn dashed.
    inset : κ series, optional
        The slope of ``<l>`` against ``φ - φ_J`` per κ.
    formats : sequence of str

    Returns
    -------
    Drawn
    """
    return _linear_laws(
        curves, path, "dphi", "l", r"$\phi-\phi_J$", r"$\langle l\rangle$ (relative)", fits, inset, formats
    )


def _crossover_band(ax, crossover: Crossover | None) -> None:
    if crossover is None:
        return
    c, e = crossover.C_c, crossover.C_c_stderr
    if np.isfinite(e):
        ax.axvspan(c - e, c + e, color="0.85", zorder=0, gid="C_c band")
    ax.axvline(c, color="0.5", lw=1, zorder=0, gid="C_c", label=rf"$\mathcal{{C}}_c$ = {c:.4f} ± {e:.1e}")


def _all(curves: Curves, key: str) -> np.ndarray:
    x = np.concatenate([_get(c, key, k) for k, c in curves.items()]) if curves else np.zeros(0)
    return x[np.isfinite(x)]


def plot_strain_pressure(
    curves: Curves,
    path: str | Path,
    *,
    crossover: Crossover | None = None,
    formats: Sequence[str] = ("png", "pdf"),
) -> Drawn:
    """Letter Fig. 4a: stress ``P`` (kPa) against the mean von Mises measure ``<C>`` of the soft particles.

    Parameters
    ----------
    curves : mapping of κ to mapping with ``"c_mean"`` and ``"P"`` (Pa) (K,)
    path : str or Path
    crossover : Crossover, optional
        Draws ``C_c`` with its error band and the large-strain law ``P(<C>)`` dashed.
    formats : sequence of str

    Returns
    -------
    Drawn
    """
    fig, ax = _new()
    notes: list[str] = []
    _crossover_band(ax, crossover)
    _plot_curves(ax, curves, "c_mean", "P", notes, yscale=1e-3)
    if crossover is not None:
        cs = _all(curves, "c_mean")
        cs = cs[cs < crossover.C_c]
        if cs.size:
            xx = np.linspace(cs.min(), crossover.C_c, 50)
            ax.plot(
                xx, crossover.large_strain.predict(xx) / 1e3, "k--", lw=1, gid="fit", label="large-strain law"
            )
    ax.set_xlabel(r"$\langle\mathcal{C}\rangle$")
    ax.set_ylabel("P (kPa)")
    _legend(ax)
    return _save(fig, path, formats, notes)


def plot_strain_packing(
    curves: Curves,
    path: str | Path,
    *,
    crossover: Crossover | None = None,
    formats: Sequence[str] = ("png", "pdf"),
) -> Drawn:
    """Letter Fig. 4b: ``φ - φ_J`` against ``<C>``.

    Parameters
    ----------
    curves : mapping of κ to mapping with ``"c_mean"`` and ``"dphi"`` (K,)
    path : str or Path
    crossover : Crossover, optional
        Draws ``C_c`` with its error band and the small-strain law ``φ - φ_J(<C>)`` dashed.
    formats : sequence of str

    Returns
    -------
    Drawn
    """
    fig, ax = _new()
    notes: list[str] = []
    _crossover_band(ax, crossover)
    _plot_curves(ax, curves, "c_mean", "dphi", notes)
    if crossover is not None:
        cs = _all(curves, "c_mean")
        cs = cs[cs >= crossover.C_c]
        if cs.size:
            xx = np.linspace(crossover.C_c, cs.max(), 50)
            ax.plot(xx, crossover.small_strain.predict(xx), "k--", lw=1, gid="fit", label="small-strain law")
    ax.set_xlabel(r"$\langle\mathcal{C}\rangle$")
    ax.set_ylabel(r"$\phi-\phi_J$")
    _legend(ax)
    return _save(fig, path, formats, notes)


def plot_strain_std(
    curves: Curves,
    path: str | Path,
    *,
    fit: FitResult | None = None,
    x_end: float | None = None,
    inset: Series | None = None,
    formats: Sequence[str] = ("png", "pdf"),
) -> Drawn:
    """Letter Fig. 4c: standard deviation ``σ_C`` of the von Mises measure against ``φ - φ_J``.

    Parameters
    ----------
    curves : mapping of κ to mapping with ``"dphi"`` and ``"c_std"`` (K,)
    path : str or Path
    fit : FitResult, optional
        The linear law of the collapsed curves (`fit_linear`, or `fit_linear_regime_end` whose ``x_end``
        then ends the line), drawn dashed.
    x_end : float, optional
        Where the dashed line ends for a `fit_linear` law (default: the last point).
    inset : κ series, optional
        The end of the linear regime per κ.
    formats : sequence of str

    Returns
    -------
    Drawn
    """
    fig, ax = _new()
    notes: list[str] = []
    _plot_curves(ax, curves, "dphi", "c_std", notes)
    if fit is not None:
        xs = _all(curves, "dphi")
        if xs.size:
            end = fit["x_end"] if fit.model == "linear_regime_end" else (xs.max() if x_end is None else x_end)
            xx = np.linspace(max(xs.min(), 0.0), min(end, xs.max()), 50)
            yy = fit["intercept"] + fit["slope"] * xx
            ax.plot(xx, yy, "k--", lw=1, gid="fit", label=f"linear regime: slope {fit['slope']:.3g}")
    ax.set_xlabel(r"$\phi-\phi_J$")
    ax.set_ylabel(r"$\sigma_\mathcal{C}$")
    _legend(ax, loc="upper left")
    _inset(ax, inset, notes, loc=(0.58, 0.12, 0.38, 0.3))
    return _save(fig, path, formats, notes)


def plot_kappa_series(
    series: Series, path: str | Path, *, ylabel: str, formats: Sequence[str] = ("png", "pdf")
) -> Drawn:
    """An inset of the letter as a figure of its own: a quantity of each run against κ, with its fit.

    Parameters
    ----------
    series : KappaSeries or mapping
        See the module docstring; a saturation fit is drawn dashed with its saturation point ``κ_s`` (dotted,
        its standard error shaded).
    path : str or Path
    ylabel : str
    formats : sequence of str

    Returns
    -------
    Drawn
    """
    fig, ax = _new((4.0, 3.0))
    notes: list[str] = []
    _draw_series(ax, series, notes, fontsize=10)
    ax.set_ylabel(ylabel)
    _legend(ax)
    return _save(fig, path, formats, notes)


# ------------------------------------------------------------------------------------------ Fig. 1b


def field_map_factor(shape: tuple[int, int], *, max_side: int = FIELD_MAP_SIDE) -> int:
    """Down-sampling factor that draws a frame of ``shape`` (rows, cols) at most ``max_side`` px wide/high."""
    return max(1, int(np.ceil(max(int(shape[0]), int(shape[1])) / float(max_side))))


def _grain_values(points: np.ndarray, vm: np.ndarray, at: np.ndarray, k: int = 4) -> np.ndarray:
    """``vm`` at ``at``: inverse-distance weighting (power 2) of the ``k`` nearest points.

    Continuous, exact for a uniform field, within 2 % of the field's range of a linear interpolation on the
    grain's DIC grid, and it reaches the band along the boundary that the points do not cover. (A Delaunay
    interpolation costs ~0.5 s a grain on a regular DIC grid, whose triangles are degenerate.)
    """
    k = min(k, len(points))
    d, i = cKDTree(points).query(at, k=k)
    d, i = d.reshape(len(at), k), i.reshape(len(at), k)
    w = 1.0 / np.maximum(d, 1e-9) ** 2
    return np.sum(w * vm[i], axis=1) / np.sum(w, axis=1)


def _centres_inside(b: np.ndarray, centres: np.ndarray, grid_b: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """``MplPath(b).contains_points(centres)`` for the centres of a pixel grid of ``shape`` (raster order),
    ``grid_b`` being ``b`` in that grid's pixel coordinates. The polygon is filled by OpenCV (scan lines) and
    only the pixels within 2 px of its outline are tested by matplotlib: the whole test cost ~0.8 s a
    2400-dpi grain (a 9 000-vertex boundary against 200 000 pixels), and away from the outline the fill and
    the test agree."""
    shift = 8
    pts = [np.rint(grid_b * (1 << shift)).astype(np.int32).reshape(-1, 1, 2)]
    filled = np.zeros(shape, np.uint8)
    cv2.fillPoly(filled, pts, 1, lineType=cv2.LINE_8, shift=shift)
    band = np.zeros(shape, np.uint8)
    cv2.polylines(band, pts, True, 1, thickness=5, lineType=cv2.LINE_8, shift=shift)
    inside = filled.ravel().astype(bool)
    near = np.flatnonzero(band.ravel())
    inside[near] = MplPath(b).contains_points(centres[near])
    return inside


def _thinned(b: np.ndarray, spacing: float) -> np.ndarray:
    """The vertices of the closed path ``b`` (M, 2), each kept one at least ``spacing`` from the last kept."""
    if len(b) < 4 or spacing <= 0:
        return b
    step = np.hypot(*np.diff(b, axis=0).T)
    arc = np.concatenate([[0.0], np.cumsum(step)])
    keep = np.unique(np.searchsorted(arc, np.arange(0.0, arc[-1], spacing)))
    return b[keep] if len(keep) >= 3 else b


def field_raster(
    particles: Sequence[Mapping[str, Any]],
    shape: tuple[int, int],
    *,
    factor: int = 1,
    notes: list[str] | None = None,
) -> np.ndarray:
    """The von Mises measure on a coarse pixel grid, filling every soft grain up to its deformed boundary.

    Coarse pixel ``[i, j]`` stands for the ``factor`` x ``factor`` frame pixels whose centre is at
    ``x = factor j + (factor - 1) / 2``, ``y = factor i + (factor - 1) / 2`` (as `tracking.FrameReader.downsample`).
    A coarse pixel inside a soft grain's boundary takes the value interpolated from the grain's 4 nearest valid
    DIC points (inverse-distance weights), inside their hull and in the band along the boundary that a
    subset cannot reach alike.

    Parameters
    ----------
    particles : sequence of mapping
        As `plot_field_map`.
    shape : (int, int)
        Coarse grid ``(rows, cols)``.
    factor : int
    notes : list of str, optional
        Receives a line per soft grain that could not be filled.

    Returns
    -------
    ndarray of shape ``shape``, float64
        NaN outside the soft grains.
    """
    f = int(factor)
    out = np.full(tuple(int(s) for s in shape), np.nan)
    half = (f - 1) / 2.0
    for n, p in enumerate(particles):
        if p.get("rigid", False):
            continue
        b = np.asarray(p["boundary"], dtype=np.float64)
        pts = np.asarray(p.get("points", np.zeros((0, 2))), dtype=np.float64).reshape(-1, 2)
        vm = np.asarray(p.get("vm", np.zeros(0)), dtype=np.float64).ravel()
        ok = (
            np.all(np.isfinite(pts), axis=1) & np.isfinite(vm)
            if len(vm) == len(pts)
            else np.zeros(len(pts), bool)
        )
        if len(b) < 3 or not np.all(np.isfinite(b)) or not ok.any():
            if notes is not None:
                why = (
                    "no boundary" if len(b) < 3 or not np.all(np.isfinite(b)) else "no valid von Mises value"
                )
                _note(notes, f"soft particle {n}: {why}, left unfilled")
            continue
        j0, i0 = np.floor((b.min(axis=0) - half) / f).astype(int)
        j1, i1 = np.ceil((b.max(axis=0) - half) / f).astype(int) + 1
        j0, i0, j1, i1 = max(j0, 0), max(i0, 0), min(j1, out.shape[1]), min(i1, out.shape[0])
        if j1 <= j0 or i1 <= i0:
            continue
        jj, ii = np.meshgrid(np.arange(j0, j1), np.arange(i0, i1))
        centres = np.column_stack([f * jj.ravel() + half, f * ii.ravel() + half])
        inside = _centres_inside(b, centres, (b - half) / f - (j0, i0), (i1 - i0, j1 - j0))
        if not inside.any():
            continue
        vals = _grain_values(pts[ok], vm[ok], centres[inside])
        sub = out[i0:i1, j0:j1].reshape(-1)
        sub[inside] = vals
        out[i0:i1, j0:j1] = sub.reshape(i1 - i0, j1 - j0)
    return out


def plot_field_map(
    particles: Sequence[Mapping[str, Any]],
    path: str | Path,
    *,
    image: np.ndarray | None = None,
    factor: int = 1,
    frame_shape: tuple[int, int] | None = None,
    split: float = 0.5,
    contacts: Any | None = None,
    vmin: float | None = None,
    vmax: float | None = None,
    pixel_size_mm: float | None = None,
    formats: Sequence[str] = ("png", "pdf"),
) -> Drawn:
    """Letter Fig. 1b: the raw grey image on the left, the von Mises field ``𝒞`` on the right.

    The frame is cut at ``split`` of the grains' extent. Left: the grey image (downsampled by ``factor``, its
    grey levels stretched between their 0.5th and 99.5th percentiles);
    right: on black, each soft grain filled with ``𝒞`` up to its deformed boundary (`field_raster`, dark red
    low, yellow high) and each rigid grain in blue. Deformed boundaries are red and contacts white across the
    whole frame; the rigid grains are tinted blue on the left too. Without ``image`` the field fills the whole
    frame (and a note says so).

    Parameters
    ----------
    particles : sequence of mapping
        Per particle: ``"boundary"`` ndarray (M, 2) (deformed, frame px); ``"rigid"`` bool; for soft
        particles ``"points"`` ndarray (N, 2) (deformed positions of the DIC points, frame px) and ``"vm"``
        ndarray (N,) (NaN points are left out). Particles whose boundary is missing or NaN are not drawn
        (noted).
    path : str or Path
    image : ndarray of shape (h, w), optional
        The frame, downsampled by ``factor`` (e.g. `tracking.FrameReader.downsample`): grey levels, any dtype.
    factor : int, default 1
        Frame pixels per image pixel along each axis; also the grid of the field.
    frame_shape : (int, int), optional
        ``(rows, cols)`` of the frame when no ``image`` is given (default: the grains' extent).
    split : float, default 0.5
        Where the raw half ends, as a fraction of the grains' extent along x.
    contacts : Contacts, optional
        From `find_contacts` on the same boundaries; its touching arcs are drawn in white.
    vmin, vmax : float, optional
        Colour limits of ``𝒞``; default the 1st and 99th percentiles over the soft grains.
    pixel_size_mm : float, optional
        Label the axes in mm (frame px times ``pixel_size_mm``) instead of px.
    formats : sequence of str

    Returns
    -------
    Drawn
        ``figure.axes[0].images`` holds the grey image's left part (gid ``raw``, when given) and the field's
        right part (gid ``field``), both on the coarse grid and cropped to the grains' extent; their
        ``get_extent()`` says which coarse pixels they hold.
    """
    notes: list[str] = []
    f = int(factor)
    if f < 1:
        raise ValueError(f"factor={factor!r}: must be >= 1")
    drawn = []
    for n, p in enumerate(particles):
        b = np.asarray(p["boundary"], dtype=np.float64).reshape(-1, 2)
        if len(b) < 3 or not np.all(np.isfinite(b)):
            _note(notes, f"particle {n}: no deformed boundary, not drawn")
        else:
            drawn.append(p)
    if not drawn:
        raise ValueError("plot_field_map: no particle has a deformed boundary to draw")
    bounds = np.concatenate([np.asarray(p["boundary"], dtype=np.float64) for p in drawn])
    lo, hi = bounds.min(axis=0), bounds.max(axis=0)
    if image is not None:
        image = np.asarray(image)
        if image.ndim != 2:
            raise ValueError(f"image must be 2-D grey, got shape {image.shape}")
        grid = image.shape
    else:
        rows, cols = (
            frame_shape if frame_shape is not None else (int(np.ceil(hi[1])) + 1, int(np.ceil(hi[0])) + 1)
        )
        grid = (int(np.ceil(rows / f)), int(np.ceil(cols / f)))
        _note(notes, "no frame image: the field fills the whole map")
    raster = field_raster(drawn, grid, factor=f, notes=notes)
    vals = raster[np.isfinite(raster)]
    vmin = float(np.percentile(vals, 1)) if vmin is None and vals.size else (0.99 if vmin is None else vmin)
    vmax = float(np.percentile(vals, 99)) if vmax is None and vals.size else (1.0 if vmax is None else vmax)
    if not vmax > vmin:
        vmax = vmin + 1e-6

    s = 1.0 if pixel_size_mm is None else float(pixel_size_mm)
    unit = "px" if pixel_size_mm is None else "mm"
    pad = 0.02 * (hi - lo)
    # the coarse pixels in view (the grains' extent and a margin); raw image left of column js, field right
    (j0, i0), (j1, i1) = np.floor((lo - pad + 0.5) / f).astype(int), np.ceil((hi + pad + 0.5) / f).astype(int)
    j0, i0, j1, i1 = max(j0, 0), max(i0, 0), min(j1, grid[1]), min(i1, grid[0])
    js = (
        int(np.clip(np.rint((lo[0] + split * (hi[0] - lo[0]) + 0.5) / f), j0, j1))
        if image is not None
        else j0
    )
    x_split = (f * js - 0.5) * s

    def extent(ja, jb):
        return ((f * ja - 0.5) * s, (f * jb - 0.5) * s, (f * i1 - 0.5) * s, (f * i0 - 0.5) * s)

    view = np.array([[(f * j0 - 0.5) * s, (f * i0 - 0.5) * s], [(f * j1 - 0.5) * s, (f * i1 - 0.5) * s]])
    width = 10.0
    height = max(2.5, width * (view[1, 1] - view[0, 1]) / max(view[1, 0] - view[0, 0], 1e-9)) + 0.4
    fig = Figure(figsize=(width, height), layout="constrained")
    ax = fig.add_subplot()
    ax.set_facecolor("black")
    right = Rectangle(
        (x_split, view[0, 1]), view[1, 0] - x_split, view[1, 1] - view[0, 1], transform=ax.transData
    )
    left = Rectangle(
        (view[0, 0], view[0, 1]), x_split - view[0, 0], view[1, 1] - view[0, 1], transform=ax.transData
    )
    if image is not None and js > j0:
        raw = image[i0:i1, j0:js]
        lo_g, hi_g = np.percentile(raw, (0.5, 99.5))  # grey levels stretched between these
        im = ax.imshow(
            raw,
            cmap="gray",
            vmin=lo_g,
            vmax=max(hi_g, lo_g + 1),
            extent=extent(j0, js),
            interpolation="nearest",
            zorder=1,
        )
        im.set_gid("raw")
    cmap = colormaps["YlOrRd_r"].with_extremes(bad=(0, 0, 0, 0))
    field = ax.imshow(
        np.ma.masked_invalid(raster[i0:i1, js:j1]),
        cmap=cmap,
        norm=Normalize(vmin, vmax),
        extent=extent(js, j1),
        interpolation="nearest",
        zorder=2,
    )
    field.set_gid("field")
    for p in drawn:
        b = np.asarray(p["boundary"], dtype=np.float64) * s
        if p.get("rigid", False):
            # a fill's vertices closer than half a drawn pixel do not show (matplotlib walks every vertex of a
            # patch in Python to find its limits: 0.2 s for a 9 000-vertex 2400-dpi boundary)
            tb = _thinned(b, 0.5 * f * s)
            for clip, alpha in ((right, 1.0), (left, 0.4)):
                (patch,) = ax.fill(tb[:, 0], tb[:, 1], color=_RIGID_COLOUR, alpha=alpha, zorder=2, gid="rigid")
                patch.set_clip_path(clip)
        bc = np.vstack([b, b[:1]])
        ax.plot(bc[:, 0], bc[:, 1], color=_BOUNDARY_COLOUR, lw=0.6, zorder=3, gid="boundary")
    if contacts is not None and len(contacts.arcs):
        segs = [np.asarray(a) * s for a in contacts.arcs if len(a) >= 2]
        ax.add_collection(LineCollection(segs, colors="white", linewidths=1.5, zorder=4, gid="contacts"))
    if image is not None:
        ax.axvline(x_split, color="white", lw=0.5, ls=":", zorder=5)
    ax.set_xlim(view[0, 0], view[1, 0])
    ax.set_ylim(view[1, 1], view[0, 1])  # image convention: y grows downwards
    ax.set_aspect("equal")
    ax.set_xlabel(f"x ({unit})")
    ax.set_ylabel(f"y ({unit})")
    fig.colorbar(field, ax=ax, label=r"$\mathcal{C}$ (von Mises measure of C)", shrink=0.8)
    # enough dots for the coarse grid across the axes (~80 % of the width), never fewer than 150 dpi
    cols_shown = (view[1, 0] - view[0, 0]) / (s * f)
    return _save(
        fig, path, formats, notes, dpi=float(np.clip(cols_shown / (0.8 * width), 150, 400)), tight=True
    )


# ------------------------------------------------------------------------------------------ all at once


@dataclass(frozen=True)
class LetterFigures:
    """What `draw_letter_figures` drew.

    Attributes
    ----------
    drawn : dict of str to Drawn
        Figure name -> its files, figure and notes.
    captions : dict of str to str
        Figure name -> a caption (the letter's axes, the fits drawn).
    skipped : dict of str to str
        Figures not drawn -> why.
    """

    drawn: dict[str, Drawn] = field(default_factory=dict)
    captions: dict[str, str] = field(default_factory=dict)
    skipped: dict[str, str] = field(default_factory=dict)


def _models(comparison: Comparison) -> dict[float, dict[str, float]]:
    return {
        k: dict(rf.compaction.fixed, **rf.compaction.params)
        for k, rf in comparison.runs.items()
        if rf.compaction is not None
    }


def draw_letter_figures(
    comparison: Comparison,
    out_dir: str | Path,
    *,
    formats: Sequence[str] = ("png", "pdf"),
    insets: bool = True,
) -> LetterFigures:
    """Figs. 1c, 2a, 2b, 3a, 3b, 4a, 4b, 4c of the letter, one curve per κ, and the insets as figures.

    Parameters
    ----------
    comparison : Comparison
        From `metrics.kappa.fit_runs` (one run or several).
    out_dir : str or Path
        Folder of the files (``fig2a_coordination.png``, ...).
    formats : sequence of str
    insets : bool, default True
        Also draw the κ series (``fig3a_inset_asphericity_slope``, ``fig3b_inset_contact_length_slope``,
        ``fig4c_inset_vm_std_cutoff``); they need two runs or more.

    Returns
    -------
    LetterFigures
    """
    out = Path(out_dir)
    res = LetterFigures()
    cv = comparison.curves()
    runs = comparison.runs
    after = "frames after each run's jamming point"
    jobs = {
        "fig1c_force_strain": (
            lambda p: plot_force_strain(cv, p, formats=formats),
            "global force f against global strain ε (every frame)",
        ),
        "fig2a_coordination": (
            lambda p: plot_coordination(cv, p, fit=comparison.power_law, formats=formats),
            f"Z - Z_J against φ - φ_J, log-log, {after}; dashed: the joint power law over all runs",
        ),
        "fig2b_compaction": (
            lambda p: plot_compaction(cv, p, models=_models(comparison), formats=formats),
            f"P against φ - φ_J, {after}; lines: eq. (1) with each run's fitted φ_max",
        ),
        "fig3a_asphericity": (
            lambda p: plot_asphericity(
                cv, p, fits={k: r.asphericity for k, r in runs.items()}, formats=formats
            ),
            f"<a> of the soft grains against P, {after}; dashed: each run's linear law",
        ),
        "fig3b_contact_length": (
            lambda p: plot_contact_length(
                cv, p, fits={k: r.contact_length for k, r in runs.items()}, formats=formats
            ),
            f"<l> against φ - φ_J, {after}; dashed: each run's linear law",
        ),
        "fig4a_strain_pressure": (
            lambda p: plot_strain_pressure(cv, p, crossover=comparison.crossover, formats=formats),
            f"P against <C> of the soft grains, {after}; grey: the joint cross-over C_c and its standard error",
        ),
        "fig4b_strain_packing": (
            lambda p: plot_strain_packing(cv, p, crossover=comparison.crossover, formats=formats),
            f"φ - φ_J against <C>, {after}; grey: C_c; dashed: the small-strain law",
        ),
        "fig4c_strain_std": (
            lambda p: plot_strain_std(
                cv, p, fit=comparison.vm_std_linear, x_end=_max_cutoff(comparison), formats=formats
            ),
            f"σ_C against φ - φ_J, {after}; dashed: the joint linear law up to the largest cut-off",
        ),
    }
    labels = {
        "asphericity_slope": ("fig3a_inset_asphericity_slope", r"slope of $\langle a\rangle(P)$ (1/Pa)"),
        "contact_length_slope": (
            "fig3b_inset_contact_length_slope",
            r"slope of $\langle l\rangle(\phi-\phi_J)$",
        ),
        "vm_std_cutoff": ("fig4c_inset_vm_std_cutoff", r"cut-off of $\sigma_\mathcal{C}$ ($\phi-\phi_J$)"),
    }
    if insets:
        for q, (name, ylabel) in labels.items():
            ser = comparison.series[q]
            if len(runs) < 2:
                res.skipped[name] = f"needs two runs or more (has {len(runs)})"
                continue
            sat = (
                "dashed: saturation fit, dotted: its saturation point"
                if ser.saturation is not None
                else (f"no saturation fit ({ser.reason})")
            )
            jobs[name] = (
                lambda p, ser=ser, ylabel=ylabel: plot_kappa_series(ser, p, ylabel=ylabel, formats=formats),
                f"{ylabel.replace('$', '')} against κ; {sat}",
            )
    no_jam = [k for k, r in runs.items() if r.jamming is None]
    for name, (job, caption) in jobs.items():
        if no_jam and name != "fig1c_force_strain":
            if len(no_jam) == len(runs):
                res.skipped[name] = f"no run has a jamming point ({runs[no_jam[0]].reasons['jamming']})"
                continue
            caption += "; no curve for " + ", ".join(_label(k) for k in no_jam) + " (no jamming point)"
        try:
            res.drawn[name] = job(out / name)
            res.captions[name] = caption
        except (ValueError, KeyError) as e:
            res.skipped[name] = str(e)
            logger.info("figure %s not drawn: %s", name, e)
    return res


def _max_cutoff(comparison: Comparison) -> float | None:
    ends = [r.vm_std["x_end"] for r in comparison.runs.values() if r.vm_std is not None]
    return max(ends) if ends else None
