"""The letter's figures, drawn with matplotlib's object API on the Agg canvas (no pyplot, no global state).

Every function takes plain arrays, writes one file per format (PNG and PDF by default) next to ``path``
(whose suffix is replaced) and returns the paths written. Curves of several runs are passed as
``curves: Mapping[float, Mapping[str, ArrayLike]]`` keyed by the softness ratio κ, one curve per κ; the keys
each function reads are listed in its docstring. An inset summarising a quantity against κ is a mapping with
keys ``"kappa"``, ``"value"``, optional ``"stderr"``, optional ``"fit"`` (a `FitResult`, e.g. from
`fit_saturation`) and optional ``"label"``.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import colormaps
from matplotlib.collections import LineCollection
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.path import Path as MplPath
from matplotlib.tri import Triangulation

from metrics.laws import Crossover, FitResult, compaction_pressure

logger = logging.getLogger(__name__)

__all__ = [
    "plot_force_strain",
    "plot_coordination",
    "plot_compaction",
    "plot_asphericity",
    "plot_contact_length",
    "plot_strain_pressure",
    "plot_strain_packing",
    "plot_strain_std",
    "plot_field_map",
]

Curves = Mapping[float, Mapping[str, Any]]
Inset = Mapping[str, Any]

_RIGID_COLOUR = "#2b6cd4"
_BOUNDARY_COLOUR = "#d62728"


def _colours(kappas: Iterable[float]) -> dict[float, Any]:
    ks = sorted(kappas)
    cmap = colormaps["viridis"]
    return {k: cmap(0.9 * i / max(len(ks) - 1, 1)) for i, k in enumerate(ks)}


def _get(curve: Mapping[str, Any], key: str, kappa: float) -> np.ndarray:
    if key not in curve:
        raise KeyError(f"curve for kappa={kappa} has no {key!r} (keys: {sorted(curve)})")
    return np.asarray(curve[key], dtype=np.float64).ravel()


def _save(fig: Figure, path: str | Path, formats: Sequence[str]) -> list[Path]:
    base = Path(path)
    base.parent.mkdir(parents=True, exist_ok=True)
    out = []
    for fmt in formats:
        p = base.with_suffix("." + fmt.lstrip("."))
        fig.savefig(p, dpi=150, bbox_inches="tight")
        out.append(p)
    logger.debug("wrote %s", ", ".join(map(str, out)))
    return out


def _new(figsize=(4.6, 3.6)) -> tuple[Figure, Any]:
    fig = Figure(figsize=figsize, layout="constrained")
    return fig, fig.add_subplot()


def _plot_curves(ax, curves: Curves, xkey: str, ykey: str, *, marker="o", positive=False, line=True) -> None:
    colours = _colours(curves)
    for kappa in sorted(curves):
        x, y = _get(curves[kappa], xkey, kappa), _get(curves[kappa], ykey, kappa)
        ok = np.isfinite(x) & np.isfinite(y)
        if positive:
            ok &= (x > 0) & (y > 0)
        ax.plot(
            x[ok], y[ok], marker=marker, ms=3, lw=0.8 if line else 0, color=colours[kappa], label=f"{kappa:g}"
        )


def _legend(ax, title=r"$\kappa$") -> None:
    if ax.get_legend_handles_labels()[0]:
        ax.legend(title=title, fontsize=7, title_fontsize=8, frameon=False)


def _inset(ax, inset: Inset | None, *, loc=(0.6, 0.12, 0.36, 0.32)) -> None:
    if inset is None:
        return
    sub = ax.inset_axes(loc)
    k = np.asarray(inset["kappa"], dtype=np.float64)
    v = np.asarray(inset["value"], dtype=np.float64)
    err = inset.get("stderr")
    sub.errorbar(
        k, v, yerr=None if err is None else np.asarray(err, dtype=np.float64), fmt="o", ms=3, color="k"
    )
    fit = inset.get("fit")
    if isinstance(fit, FitResult):
        kk = np.linspace(np.nanmin(k), np.nanmax(k), 200)
        sub.plot(kk, fit.predict(kk), "--", color="0.4", lw=0.8)
    sub.set_xlabel(r"$\kappa$", fontsize=7, labelpad=1)
    sub.set_ylabel(inset.get("label", ""), fontsize=7, labelpad=1)
    sub.tick_params(labelsize=6)


def plot_force_strain(
    curves: Curves, path: str | Path, *, formats: Sequence[str] = ("png", "pdf")
) -> list[Path]:
    """Letter Fig. 1c: global force ``f`` (N) against global strain ``ε``.

    Parameters
    ----------
    curves : mapping of κ to mapping with ``"eps"`` (K,) and ``"f"`` (K,) in N
    path : str or Path
        Output path; its suffix is replaced by each format.
    formats : sequence of str, default ("png", "pdf")

    Returns
    -------
    list of Path
    """
    fig, ax = _new()
    _plot_curves(ax, curves, "eps", "f", marker=".")
    ax.set_xlabel(r"$\varepsilon$")
    ax.set_ylabel("f (N)")
    _legend(ax)
    return _save(fig, path, formats)


def plot_coordination(
    curves: Curves, path: str | Path, *, fit: FitResult | None = None, formats: Sequence[str] = ("png", "pdf")
) -> list[Path]:
    """Letter Fig. 2a: ``Z - Z_J`` against ``φ - φ_J``, log-log, with the fitted power law.

    Parameters
    ----------
    curves : mapping of κ to mapping with ``"dphi"`` and ``"dz"`` (K,)
        Non-positive values cannot be drawn on log axes and are skipped.
    path : str or Path
    fit : FitResult, optional
        A `fit_power_law` result, drawn dashed and quoted in the legend.
    formats : sequence of str

    Returns
    -------
    list of Path
    """
    fig, ax = _new()
    _plot_curves(ax, curves, "dphi", "dz", positive=True, line=False)
    ax.set_xscale("log")
    ax.set_yscale("log")
    if fit is not None:
        xs = np.concatenate([_get(c, "dphi", k) for k, c in curves.items()])
        xs = xs[np.isfinite(xs) & (xs > 0)]
        if xs.size:
            xx = np.geomspace(xs.min(), xs.max(), 100)
            a, da, kk = fit["alpha"], fit.stderr["alpha"], fit["k"]
            ax.plot(xx, fit.predict(xx), "k--", lw=1, label=f"{kk:.2g} x^({a:.2f}±{da:.2f})")
    ax.set_xlabel(r"$\phi-\phi_J$")
    ax.set_ylabel(r"$Z-Z_J$")
    _legend(ax)
    return _save(fig, path, formats)


def plot_compaction(
    curves: Curves,
    path: str | Path,
    *,
    models: Mapping[float, Mapping[str, float]] | None = None,
    formats: Sequence[str] = ("png", "pdf"),
) -> list[Path]:
    """Letter Fig. 2b: stress ``P`` (kPa) against ``φ - φ_J``, with equation (1) per κ.

    Parameters
    ----------
    curves : mapping of κ to mapping with ``"dphi"`` (K,) and ``"P"`` (K,) in Pa
    path : str or Path
    models : mapping of κ to parameters of `compaction_pressure`, optional
        Drawn as a solid line in the curve's colour; the parameters must include ``phi_J`` (or ``phi_0``).
    formats : sequence of str

    Returns
    -------
    list of Path
    """
    fig, ax = _new()
    colours = _colours(curves)
    for kappa in sorted(curves):
        x, y = _get(curves[kappa], "dphi", kappa), _get(curves[kappa], "P", kappa)
        ok = np.isfinite(x) & np.isfinite(y)
        ax.plot(x[ok], y[ok] / 1e3, "o", ms=3, color=colours[kappa], label=f"{kappa:g}")
        if models is not None and kappa in models:
            params = dict(models[kappa])
            phi_j = params.get("phi_J", params.get("phi_0"))
            xx = np.linspace(0.0, np.nanmax(x[ok]) if ok.any() else 0.1, 200)
            ax.plot(xx, compaction_pressure(phi_j + xx, **params) / 1e3, "-", color=colours[kappa], lw=1)
    ax.set_xlabel(r"$\phi-\phi_J$")
    ax.set_ylabel("P (kPa)")
    _legend(ax)
    return _save(fig, path, formats)


def plot_asphericity(
    curves: Curves, path: str | Path, *, inset: Inset | None = None, formats: Sequence[str] = ("png", "pdf")
) -> list[Path]:
    """Letter Fig. 3a: mean asphericity of the soft particles ``<a>`` against ``P`` (kPa).

    Parameters
    ----------
    curves : mapping of κ to mapping with ``"P"`` (Pa) and ``"a"`` (K,)
    path : str or Path
    inset : mapping, optional
        The slope of ``<a>`` against ``P`` per κ (module docstring).
    formats : sequence of str

    Returns
    -------
    list of Path
    """
    fig, ax = _new()
    scaled = {k: {"P": _get(c, "P", k) / 1e3, "a": _get(c, "a", k)} for k, c in curves.items()}
    _plot_curves(ax, scaled, "P", "a")
    ax.set_xlabel("P (kPa)")
    ax.set_ylabel(r"$\langle a\rangle$")
    _legend(ax)
    _inset(ax, inset, loc=(0.58, 0.12, 0.38, 0.3))
    return _save(fig, path, formats)


def plot_contact_length(
    curves: Curves, path: str | Path, *, inset: Inset | None = None, formats: Sequence[str] = ("png", "pdf")
) -> list[Path]:
    """Letter Fig. 3b: mean relative contact length ``<l>`` against ``φ - φ_J``.

    Parameters
    ----------
    curves : mapping of κ to mapping with ``"dphi"`` and ``"l"`` (K,)
    path : str or Path
    inset : mapping, optional
        The slope of ``<l>`` against ``φ - φ_J`` per κ.
    formats : sequence of str

    Returns
    -------
    list of Path
    """
    fig, ax = _new()
    _plot_curves(ax, curves, "dphi", "l")
    ax.set_xlabel(r"$\phi-\phi_J$")
    ax.set_ylabel(r"$\langle l\rangle$ (relative)")
    _legend(ax)
    _inset(ax, inset, loc=(0.58, 0.12, 0.38, 0.3))
    return _save(fig, path, formats)


def _crossover_band(ax, crossover: Crossover | None) -> None:
    if crossover is None:
        return
    c, e = crossover.C_c, crossover.C_c_stderr
    if np.isfinite(e):
        ax.axvspan(c - e, c + e, color="0.85", zorder=0)
    ax.axvline(c, color="0.5", lw=1, zorder=0)


def plot_strain_pressure(
    curves: Curves,
    path: str | Path,
    *,
    crossover: Crossover | None = None,
    formats: Sequence[str] = ("png", "pdf"),
) -> list[Path]:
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
    list of Path
    """
    fig, ax = _new()
    _crossover_band(ax, crossover)
    scaled = {k: {"c": _get(c, "c_mean", k), "P": _get(c, "P", k) / 1e3} for k, c in curves.items()}
    _plot_curves(ax, scaled, "c", "P")
    if crossover is not None:
        cs = np.concatenate([v["c"] for v in scaled.values()])
        cs = cs[np.isfinite(cs) & (cs < crossover.C_c)]
        if cs.size:
            xx = np.linspace(cs.min(), crossover.C_c, 50)
            ax.plot(xx, crossover.large_strain.predict(xx) / 1e3, "k--", lw=1)
    ax.set_xlabel(r"$\langle\mathcal{C}\rangle$")
    ax.set_ylabel("P (kPa)")
    _legend(ax)
    return _save(fig, path, formats)


def plot_strain_packing(
    curves: Curves,
    path: str | Path,
    *,
    crossover: Crossover | None = None,
    formats: Sequence[str] = ("png", "pdf"),
) -> list[Path]:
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
    list of Path
    """
    fig, ax = _new()
    _crossover_band(ax, crossover)
    _plot_curves(ax, curves, "c_mean", "dphi")
    if crossover is not None:
        cs = np.concatenate([_get(c, "c_mean", k) for k, c in curves.items()])
        cs = cs[np.isfinite(cs) & (cs >= crossover.C_c)]
        if cs.size:
            xx = np.linspace(crossover.C_c, cs.max(), 50)
            ax.plot(xx, crossover.small_strain.predict(xx), "k--", lw=1)
    ax.set_xlabel(r"$\langle\mathcal{C}\rangle$")
    ax.set_ylabel(r"$\phi-\phi_J$")
    _legend(ax)
    return _save(fig, path, formats)


def plot_strain_std(
    curves: Curves,
    path: str | Path,
    *,
    fit: FitResult | None = None,
    inset: Inset | None = None,
    formats: Sequence[str] = ("png", "pdf"),
) -> list[Path]:
    """Letter Fig. 4c: standard deviation ``σ_C`` of the von Mises measure against ``φ - φ_J``.

    Parameters
    ----------
    curves : mapping of κ to mapping with ``"dphi"`` and ``"c_std"`` (K,)
    path : str or Path
    fit : FitResult, optional
        The linear law of the collapsed curves (`fit_linear` or `fit_linear_regime_end`), drawn dashed.
    inset : mapping, optional
        The end of the linear regime per κ.
    formats : sequence of str

    Returns
    -------
    list of Path
    """
    fig, ax = _new()
    _plot_curves(ax, curves, "dphi", "c_std")
    if fit is not None:
        xs = np.concatenate([_get(c, "dphi", k) for k, c in curves.items()])
        xs = xs[np.isfinite(xs)]
        if xs.size:
            xx = np.linspace(max(xs.min(), 0.0), xs.max(), 50)
            if fit.model == "linear_regime_end":
                xx = xx[xx <= fit["x_end"]]
                yy = fit["intercept"] + fit["slope"] * xx
            else:
                yy = fit.predict(xx)
            ax.plot(xx, yy, "k--", lw=1)
    ax.set_xlabel(r"$\phi-\phi_J$")
    ax.set_ylabel(r"$\sigma_\mathcal{C}$")
    _legend(ax)
    _inset(ax, inset, loc=(0.1, 0.6, 0.36, 0.3))
    return _save(fig, path, formats)


def _inside_triangles(tri: Triangulation, boundary: np.ndarray) -> np.ndarray:
    t = tri.triangles
    centroids = np.stack([tri.x[t].mean(axis=1), tri.y[t].mean(axis=1)], axis=1)
    return MplPath(boundary).contains_points(centroids)


def plot_field_map(
    particles: Sequence[Mapping[str, Any]],
    path: str | Path,
    *,
    contacts: Any | None = None,
    vmin: float | None = None,
    vmax: float | None = None,
    pixel_size_mm: float | None = None,
    formats: Sequence[str] = ("png", "pdf"),
) -> list[Path]:
    """A field map like the letter's Fig. 1b: von Mises measure inside each soft particle.

    Soft particles show ``𝒞`` interpolated on a triangulation of their DIC points (dark red low, yellow
    high), rigid particles are filled in blue, deformed boundaries are drawn in red and contacts in white.

    Parameters
    ----------
    particles : sequence of mapping
        Per particle: ``"boundary"`` ndarray (M, 2) (deformed, px); ``"rigid"`` bool; for soft particles
        ``"points"`` ndarray (N, 2) (deformed positions of the DIC points, px) and ``"vm"`` ndarray (N,)
        (NaN points are skipped).
    path : str or Path
    contacts : Contacts, optional
        From `find_contacts` on the same boundaries; its touching arcs are drawn in white.
    vmin, vmax : float, optional
        Colour limits of ``𝒞``; default the 1st and 99th percentiles over all particles.
    pixel_size_mm : float, optional
        Label the axes in mm (coordinates times ``pixel_size_mm``) instead of px.
    formats : sequence of str

    Returns
    -------
    list of Path
    """
    scale = 1.0 if pixel_size_mm is None else float(pixel_size_mm)
    unit = "px" if pixel_size_mm is None else "mm"
    allvm = [
        np.asarray(p["vm"], dtype=np.float64) for p in particles if not p.get("rigid", False) and "vm" in p
    ]
    allvm = np.concatenate(allvm) if allvm else np.zeros(0)
    allvm = allvm[np.isfinite(allvm)]
    if vmin is None:
        vmin = float(np.percentile(allvm, 1)) if allvm.size else 0.99
    if vmax is None:
        vmax = float(np.percentile(allvm, 99)) if allvm.size else 1.0
    if not vmax > vmin:
        vmax = vmin + 1e-6
    norm = Normalize(vmin=vmin, vmax=vmax)
    cmap = colormaps["YlOrRd_r"]

    bounds = np.concatenate([np.asarray(p["boundary"], dtype=np.float64) for p in particles]) * scale
    span = np.ptp(bounds, axis=0)
    width = 7.0
    fig = Figure(figsize=(width, max(2.0, width * span[1] / max(span[0], 1e-9)) + 0.3), layout="constrained")
    ax = fig.add_subplot()
    ax.set_facecolor("0.15")
    mappable = None
    for p in particles:
        b = np.asarray(p["boundary"], dtype=np.float64) * scale
        if p.get("rigid", False):
            ax.fill(b[:, 0], b[:, 1], color=_RIGID_COLOUR, zorder=1)
        elif "points" in p and "vm" in p:
            pts = np.asarray(p["points"], dtype=np.float64) * scale
            vm = np.asarray(p["vm"], dtype=np.float64)
            ok = np.all(np.isfinite(pts), axis=1) & np.isfinite(vm)
            if ok.sum() >= 3:
                tri = Triangulation(pts[ok, 0], pts[ok, 1])
                tri.set_mask(~_inside_triangles(tri, b))
                mappable = ax.tripcolor(tri, vm[ok], cmap=cmap, norm=norm, shading="gouraud", zorder=1)
        bc = np.vstack([b, b[:1]])
        ax.plot(bc[:, 0], bc[:, 1], color=_BOUNDARY_COLOUR, lw=0.8, zorder=2)
    if contacts is not None and len(contacts.arcs):
        segs = [np.asarray(a) * scale for a in contacts.arcs if len(a) >= 2]
        ax.add_collection(LineCollection(segs, colors="white", linewidths=2.0, zorder=3))
        locs = [contacts.locations, contacts.wall_locations]
        locs = np.concatenate([np.asarray(x).reshape(-1, 2) for x in locs]) * scale
        ax.plot(locs[:, 0], locs[:, 1], "o", ms=2, color="white", zorder=3)
    ax.set_aspect("equal")
    ax.invert_yaxis()  # image convention: y grows downwards
    ax.set_xlabel(f"x ({unit})")
    ax.set_ylabel(f"y ({unit})")
    if mappable is not None:
        fig.colorbar(mappable, ax=ax, label=r"$\mathcal{C}$ (von Mises measure of C)", shrink=0.8)
    return _save(fig, path, formats)
