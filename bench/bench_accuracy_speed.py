"""Error against run time: subset size x shape function x interpolation.

For each setting: POI/s on this machine (after warm-up), RMS error on a noisy sub-pixel translation,
systematic error (mean error, noise-free images), random error (std, noisy images), the random error that
the image noise alone allows (sigma_u ~ sqrt(2) sigma_noise / sqrt(sum f_x^2) over the subset; B. Pan,
Z. Lu, H. Xie, "Mean intensity gradient: an effective global parameter for quality assessment of the
speckle patterns used in digital image correlation", Opt. Lasers Eng. 48 (2010) 469,
doi:10.1016/j.optlaseng.2009.08.010),
and the RMS error on a sinusoidal field (amplitude 0.35 px, period 64 px) where the shape function matters.

    python bench/bench_accuracy_speed.py [--quick]

Prints a Markdown table and writes bench/out/error_vs_time.png.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from scipy import ndimage

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import dic  # noqa: E402
from bench._common import machine, table  # noqa: E402
from dic import bspline  # noqa: E402
from synthetic import speckle as sy  # noqa: E402

NOISE = 1.5
SHAPE = (480, 640)


def _theory(ref_clean: np.ndarray, pts: np.ndarray, subset: int) -> float:
    _, fx, fy = bspline.gradients(bspline.coefficients(ref_clean, 3), 3)
    sx = ndimage.uniform_filter(fx * fx, subset, mode="constant") * subset**2
    sy_ = ndimage.uniform_filter(fy * fy, subset, mode="constant") * subset**2
    i, j = pts[:, 1].astype(int), pts[:, 0].astype(int)
    su = np.sqrt(2) * NOISE / np.sqrt(sx[i, j])
    sv = np.sqrt(2) * NOISE / np.sqrt(sy_[i, j])
    return float(np.sqrt(np.mean(su**2 + sv**2) / 2))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="three subset sizes only")
    args = ap.parse_args()
    subsets = [15, 31, 61] if args.quick else [15, 21, 31, 41, 51, 61]
    shift = (0.27, -0.41)
    speckle = sy.make_speckle((-60, SHAPE[1] + 60, -60, SHAPE[0] + 60), seed=1)
    t = time.perf_counter()
    field = sy.translation(*shift)
    ref_n = sy.render(speckle, SHAPE, None, noise=NOISE, seed=2)
    def_n = sy.render(speckle, SHAPE, field, noise=NOISE, seed=3)
    ref_0 = sy.render(speckle, SHAPE, None, noise=0.0)
    def_0 = sy.render(speckle, SHAPE, field, noise=0.0)
    ref_clean = sy.render(speckle, SHAPE, None, bits=None)
    sin = sy.Sinusoid(amplitude=0.35, period=64.0)
    def_s = sy.render(speckle, SHAPE, sin, noise=NOISE, seed=4)
    print(f"rendered the scenes in {time.perf_counter() - t:.1f} s")
    rows = []
    for subset in subsets:
        margin = subset // 2 + 6
        pts = sy.grid_points(SHAPE, step=4, margin=margin)
        theory = _theory(ref_clean, pts, subset)
        for shape in ("affine", "quadratic"):
            for interp in ("bicubic", "quintic"):
                s = dic.Settings(subset=subset, shape=shape, interpolation=interp)
                dic.correlate(ref_n, def_n, pts[:50], settings=s)  # warm-up (compile / load cache)
                t = time.perf_counter()
                r = dic.correlate(ref_n, def_n, pts, settings=s)
                dt = time.perf_counter() - t
                ok = r.converged
                e = np.column_stack([r.u - shift[0], r.v - shift[1]])[ok]
                r0 = dic.correlate(ref_0, def_0, pts[::7], settings=s)
                e0 = np.column_stack([r0.u - shift[0], r0.v - shift[1]])[r0.converged]
                rs = dic.correlate(ref_n, def_s, pts[::3], settings=s)
                es = (np.column_stack([rs.u, rs.v]) - sin.displacement(pts[::3]))[rs.converged]
                rows.append(
                    {
                        "subset": subset,
                        "shape": shape,
                        "interp": interp,
                        "POI/s": len(pts) / dt,
                        "iter": float(r.iterations[ok].mean()),
                        "conv %": 100 * ok.mean(),
                        "RMS err": float(np.sqrt(np.mean(np.sum(e**2, 1)) / 2)),
                        "systematic": float(np.max(np.abs(e0.mean(0)))),
                        "random": float(np.sqrt(np.mean(e.var(0)))),
                        "noise limit": theory,
                        "sinusoid RMS": float(np.sqrt(np.mean(np.sum(es**2, 1)) / 2)),
                    }
                )
                print(rows[-1], flush=True)
    cols = [
        ("subset", "d"),
        ("shape", "s"),
        ("interp", "s"),
        ("POI/s", ",.0f"),
        ("iter", ".2f"),
        ("conv %", ".1f"),
        ("RMS err", ".4f"),
        ("systematic", ".4f"),
        ("random", ".4f"),
        ("noise limit", ".4f"),
        ("sinusoid RMS", ".4f"),
    ]
    print()
    print(f"machine: {machine()}")
    print(f"translation {shift} px, 8-bit speckle, noise {NOISE} grey levels, images {SHAPE[1]}x{SHAPE[0]}")
    print("errors in px per component; systematic = largest |mean error| without noise")
    print(table(rows, cols))
    _plot(rows)


def _readable_log_ticks(ax) -> None:
    """Log axes labelled at 1, 2, 5 x 10^n in plain numbers (20k, 0.005), minor ticks unlabelled: matplotlib's
    default labels every minor tick of a span under a decade in 10^n notation, and they overlap."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    def plain(v, _pos):
        return f"{v / 1000:g}k" if v >= 1000 else f"{v:g}"

    for axis in (ax.xaxis, ax.yaxis):
        axis.set_major_locator(LogLocator(base=10.0, subs=(1.0, 2.0, 5.0)))
        axis.set_major_formatter(FuncFormatter(plain))
        axis.set_minor_formatter(NullFormatter())


def _plot(rows) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(__file__).resolve().parent / "out"
    out.mkdir(exist_ok=True)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for shape, marker in (("affine", "o"), ("quadratic", "s")):
        for interp, color in (("bicubic", "C0"), ("quintic", "C1")):
            rr = [r for r in rows if r["shape"] == shape and r["interp"] == interp]
            for ax, key in zip(axes, ("RMS err", "sinusoid RMS"), strict=True):
                ax.plot(
                    [r["POI/s"] for r in rr],
                    [r[key] for r in rr],
                    marker=marker,
                    color=color,
                    label=f"{shape}, {interp}",
                )
                for r in rr:
                    ax.annotate(
                        str(r["subset"]),
                        (r["POI/s"], r[key]),
                        fontsize=7,
                        xytext=(3, 3),
                        textcoords="offset points",
                    )
    rr = [r for r in rows if r["shape"] == "affine" and r["interp"] == "bicubic"]
    axes[0].plot(
        [r["POI/s"] for r in rr], [r["noise limit"] for r in rr], "k--", label="noise limit (Pan 2010)"
    )
    for ax, title in zip(axes, ("translation 0.27, -0.41 px", "sinusoid 0.35 px, period 64 px"), strict=True):
        ax.set_xscale("log")
        ax.set_yscale("log")
        _readable_log_ticks(ax)
        ax.set_xlabel("POI/s (2 cores)")
        ax.set_ylabel("RMS error (px)")
        ax.set_title(title + " (labels: subset px)")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "error_vs_time.png", dpi=120)
    print(f"wrote {out / 'error_vs_time.png'}")


if __name__ == "__main__":
    main()
