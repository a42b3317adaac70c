"""GPU throughput of the IC-GN refinement (``Settings(backend="cuda")``) against the CPU, in one run.

    python bench/bench_gpu.py                       # 4096 x 4096 pair, 1e4 / 1e5 / 1e6 points
    python bench/bench_gpu.py --size 2048 --points 1e4,1e5 --json bench/out/gpu.json

Needs numba-cuda with the CUDA toolkit libraries (``pip install -e ".[cuda]"``) and an NVIDIA GPU; without
one it says why and measures the CPU only (on a smaller image). Under ``NUMBA_ENABLE_CUDASIM=1`` the GPU
part runs on numba-cuda's simulator: use tiny sizes (``--size 96 --points 20 --cpu-points 20``), which
checks the script, not the speed.

What it measures, on a rendered speckle pair with a known affine field (31 px subsets, affine shape,
bicubic B-spline unless said):

1. compile time of each kernel variant (the first launch), reported apart and excluded from the rates;
2. the upload of the prepared images (values, gradients, B-spline coefficients), once;
3. for each number of points (grids spread over the whole image): the kernel alone (synchronised,
   best of ``--repeat``), the transfers of the points, starts and results, and POI/s with and without
   them; the CPU kernel (all numba threads) on the same inputs; the agreement of the two (largest
   ``|du|``, ``|dv|`` over points converged on both, and the fraction of equal statuses) and the error
   against the true field;
4. threads per block and register caps on one size, and the other shapes / interpolations;
5. ``dic.correlate`` end to end (prefilter, FFT seeds, neighbour starts, retries) on both backends.

Starts are the true displacement rounded to whole pixels with zero gradient, as an FFT start gives:
5-7 iterations a point, more than ``dic.correlate``'s neighbour starts need. Published marks for
context: paDIC ~1.6e5 POI/s (Zhang et al., Opt. Lasers Eng. 2015), OpenCorr's GPU IC-GN ~1.5e5 POI/s.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import dic  # noqa: E402
from bench._common import machine, table  # noqa: E402
from dic import gpu  # noqa: E402
from dic.correlate import _scale, kernel_options  # noqa: E402
from dic.image import Prepared  # noqa: E402
from dic.kernels.icgn import Images  # noqa: E402
from dic.kernels.icgn import icgn as cpu_icgn  # noqa: E402
from synthetic import speckle as sy  # noqa: E402

SUBSET = 31
#: points of the warm-up calls (compilation): few, so that a run on the simulator stays short
WARM = 8


def _parse_counts(text: str) -> list[int]:
    return [int(float(t)) for t in text.split(",") if t.strip()]


def _gpu_name() -> str:
    from numba import cuda

    try:
        d = cuda.get_current_device()
        name = d.name.decode() if isinstance(d.name, bytes) else str(d.name)
        free, total = cuda.current_context().get_memory_info()
        return f"{name}, compute capability {d.compute_capability}, {total / 2**30:.0f} GiB"
    except Exception:  # the simulator has no name or memory
        return "numba-cuda simulator"


def _render(size: int, seed: int = 7):
    """A speckle pair with a known affine field (2 x 2 Gauss-Legendre points per pixel: 4x faster than
    the default 4 x 4, and the same speckle statistics)."""
    field = sy.Affine(A=((0.01, 0.004), (-0.003, -0.008)), t=(3.3, -2.6), center=(size / 2, size / 2))
    m = 40.0 + 0.25 * size
    speckle = sy.make_speckle((-m, size + m, -m, size + m), seed=seed)
    rng = np.random.default_rng(seed + 1)
    ref = sy.render(speckle, (size, size), None, quadrature=2, noise=1.5, seed=rng)
    de = sy.render(speckle, (size, size), field, quadrature=2, noise=1.5, seed=rng)
    return field, ref, de


def _grid(size: int, n: int) -> np.ndarray:
    """About ``n`` points on a regular grid over the whole image (row-major), 40 px from the border."""
    margin = 40
    step = max(1, int((size - 2 * margin) / np.sqrt(n)))
    pts = sy.grid_points((size, size), step=step, margin=margin)
    return pts[:n] if len(pts) >= n else pts


class Case:
    """The kernel inputs of one shape/interpolation on the prepared pair."""

    def __init__(self, ref_p: Prepared, def_p: Prepared, field, shape="affine", interpolation="bicubic"):
        self.s = dic.Settings(subset=SUBSET, shape=shape, interpolation=interpolation)
        self.ref_p, self.def_p, self.field = ref_p, def_p, field
        self.valid = ref_p.finite.astype(np.uint8)
        self.images = Images(*ref_p.gradients, self.valid, def_p.coef, def_p.bad)
        self.opts = kernel_options(self.s)
        self.scale = _scale(self.s.n_params, self.s.half)

    def starts(self, pts):
        """Centres and starts (true displacement rounded to pixels, zero gradient), normalised units."""
        c = np.rint(pts).astype(np.int64)
        true = self.field.displacement(c.astype(np.float64))
        vi = 3 if self.s.n_params == 6 else 6
        p = np.zeros((len(c), self.s.n_params))
        p[:, 0], p[:, vi] = np.rint(true[:, 0]), np.rint(true[:, 1])
        return c, np.ascontiguousarray(p * self.scale), true

    def cpu(self, c, p0):
        return cpu_icgn(self.images, c, p0, self.opts)

    def gpu(self, images, c, p0, **kw):
        return gpu.icgn(images, c, p0, self.opts, **kw)


def _best(fn, repeat):
    best, out = np.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def _best_gpu(fn, repeat):
    """Best kernel time over ``repeat`` calls of ``fn(timings)``, with that call's transfer times."""
    best = None
    for _ in range(repeat):
        tm: dict = {}
        out = fn(tm)
        if best is None or tm["kernel"] < best[0]["kernel"]:
            best = (tm, out)
    return best


def _px(case: Case, p):
    """(u, v) in pixels at the centres from normalised kernel parameters."""
    q = p / case.scale
    vi = 3 if case.s.n_params == 6 else 6
    return q[:, 0], q[:, vi]


def _compare(case: Case, true, cpu_out, gpu_out) -> dict:
    pc, sc, _, ic = cpu_out
    pg, sg, _, ig = gpu_out
    uc, vc = _px(case, pc)
    ug, vg = _px(case, pg)
    both = (sc == 0) & (sg == 0)
    return {
        "max |du| px": float(np.max(np.abs(ug - uc)[both])) if both.any() else np.nan,
        "max |dv| px": float(np.max(np.abs(vg - vc)[both])) if both.any() else np.nan,
        "same status": float(np.mean(sc == sg)),
        "same iterations": float(np.mean(ic == ig)),
    }


def _rms(case: Case, true, out) -> float:
    p, st, _, _ = out
    u, v = _px(case, p)
    ok = st == 0
    return (
        float(np.sqrt(np.mean((u[ok] - true[ok, 0]) ** 2 + (v[ok] - true[ok, 1]) ** 2)))
        if ok.any()
        else np.nan
    )


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--size", type=int, default=None, help="image side in px (default 4096 with a GPU, 1536 without)"
    )
    ap.add_argument(
        "--points",
        default=None,
        help="comma-separated point counts (default 1e4,1e5,1e6; 1e4,1e5 without a GPU)",
    )
    ap.add_argument(
        "--cpu-points",
        type=float,
        default=None,
        help="largest count the CPU kernel runs (default: all with a GPU, 1e5 without)",
    )
    ap.add_argument("--sweep-points", type=float, default=1e5, help="points of the block-size/register sweep")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", default=None, help="also write the results to this JSON file")
    args = ap.parse_args(argv)

    why = gpu.cuda_unavailable_reason()
    has_gpu = why is None
    size = args.size or (4096 if has_gpu else 1536)
    counts = _parse_counts(args.points or ("1e4,1e5,1e6" if has_gpu else "1e4,1e5"))
    cpu_max = int(args.cpu_points) if args.cpu_points is not None else (max(counts) if has_gpu else 100_000)
    results: dict = {"machine": machine(), "size": size, "subset": SUBSET}
    print(f"machine: {results['machine']}")
    if has_gpu:
        results["gpu"] = _gpu_name()
        print(f"GPU: {results['gpu']}")
    else:
        print(f"no CUDA GPU: {why}\n-> measuring the CPU only")

    t = time.perf_counter()
    field, ref, de = _render(size)
    print(f"\nrendered a {size}x{size} pair in {time.perf_counter() - t:.1f} s (CPU)")
    t = time.perf_counter()
    ref_p, def_p = Prepared(ref, 3), Prepared(de, 3)
    _ = ref_p.gradients, def_p.bad
    print(f"prefilter and gradients (CPU, once per image): {time.perf_counter() - t:.2f} s")
    case = Case(ref_p, def_p, field)

    # ---- CPU kernel: compile (or load from the numba cache), then each size
    c_small, p_small, _ = case.starts(_grid(size, 10_000)[:WARM])
    t = time.perf_counter()
    case.cpu(c_small, p_small)
    cpu_compile = time.perf_counter() - t
    print(f"CPU kernel first call (compile or cache load): {cpu_compile:.1f} s")
    inputs = {n: case.starts(_grid(size, n)) for n in counts}
    cpu_runs = {}
    for n in counts:
        if n > cpu_max:
            continue
        c, p0, _ = inputs[n]
        cpu_runs[n] = _best(lambda c=c, p0=p0: case.cpu(c, p0), 1 if n >= 500_000 else args.repeat)

    rows = []
    gpu_runs = {}
    images = None
    if has_gpu:
        up: dict = {}
        images = gpu.device_images(ref_p, def_p, case.valid, timings=up)
        mb = sum(a.nbytes for a in case.images) / 2**20
        print(f"image upload: {mb:.0f} MB in {up['upload']:.3f} s")
        results["image_upload_s"] = up["upload"]
        t = time.perf_counter()
        case.gpu(images, c_small, p_small)
        results["gpu_compile_s"] = time.perf_counter() - t
        print(f"GPU kernel first launch (compile + launch), affine bicubic: {results['gpu_compile_s']:.1f} s")
        for n in counts:
            c, p0, _ = inputs[n]
            gpu_runs[n] = _best_gpu(lambda tm, c=c, p0=p0: case.gpu(images, c, p0, timings=tm), args.repeat)

    for n in counts:
        c, p0, true = inputs[n]
        row = {"points": len(c)}
        ref_out = None
        if n in cpu_runs:
            dt, out = cpu_runs[n]
            ref_out = out
            row.update({"CPU POI/s": len(c) / dt, "CPU s": dt, "CPU RMS px": _rms(case, true, out)})
        if n in gpu_runs:
            tm, out = gpu_runs[n]
            row.update(
                {
                    "GPU kernel s": tm["kernel"],
                    "GPU POI/s": len(c) / tm["kernel"],
                    "transfers s": tm["upload"] + tm["download"],
                    "GPU POI/s with transfers": len(c) / (tm["kernel"] + tm["upload"] + tm["download"]),
                    "GPU RMS px": _rms(case, true, out),
                    "iterations": float(out[3][out[1] == 0].mean()) if (out[1] == 0).any() else np.nan,
                }
            )
            if ref_out is not None:
                row.update(_compare(case, true, ref_out, out))
                row["speed-up"] = row["GPU POI/s"] / row["CPU POI/s"]
        rows.append(row)
    results["sizes"] = rows

    cols = [("points", ",d")]
    if cpu_runs:
        cols += [("CPU POI/s", ",.0f"), ("CPU RMS px", ".4f")]
    if gpu_runs:
        cols += [
            ("GPU POI/s", ",.0f"),
            ("GPU POI/s with transfers", ",.0f"),
            ("GPU kernel s", ".4f"),
            ("transfers s", ".4f"),
            ("iterations", ".2f"),
            ("GPU RMS px", ".4f"),
        ]
        if cpu_runs:
            cols += [
                ("speed-up", ".1f"),
                ("max |du| px", ".1e"),
                ("max |dv| px", ".1e"),
                ("same status", ".4f"),
            ]
    print(f"\nIC-GN kernel, {SUBSET} px affine bicubic subsets, FFT-like starts (whole-pixel truth)")
    print(table([{k: r.get(k, np.nan) for k, _ in cols} for r in rows], cols))

    if has_gpu:
        # ---- launch configuration and other kernels on one size
        c, p0, true = case.starts(_grid(size, int(args.sweep_points)))
        sweep = []
        for regs in (None, 128, 96):
            for block in (64, 128, 256):
                t = time.perf_counter()
                case.gpu(images, c_small, p_small, block=block, max_registers=regs)  # compile if new
                first = time.perf_counter() - t
                tm, out = _best_gpu(
                    lambda tm, b=block, r=regs: case.gpu(images, c, p0, block=b, max_registers=r, timings=tm),
                    args.repeat,
                )
                sweep.append(
                    {
                        "registers cap": "none" if regs is None else str(regs),
                        "block": block,
                        "POI/s": len(c) / tm["kernel"],
                        "first launch s": first,
                    }
                )
        results["sweep"] = sweep
        print(f"\nlaunch configuration, {len(c):,} points (first launch of a new register cap compiles)")
        print(
            table(
                sweep, [("registers cap", "s"), ("block", "d"), ("POI/s", ",.0f"), ("first launch s", ".2f")]
            )
        )

        variants = []
        for shape, interp in (("affine", "quintic"), ("quadratic", "bicubic"), ("quadratic", "quintic")):
            other = Case(ref_p, def_p, field, shape, interp) if interp == "bicubic" else None
            if other is None:  # quintic needs its own prefilter
                rq, dq = Prepared(ref, 5), Prepared(de, 5)
                other = Case(rq, dq, field, shape, interp)
                imgs = gpu.device_images(rq, dq, other.valid)
            else:
                imgs = images
            cc, pp, tt = other.starts(_grid(size, int(args.sweep_points)))
            t = time.perf_counter()
            other.gpu(imgs, cc[:WARM], pp[:WARM])
            first = time.perf_counter() - t
            tm, out = _best_gpu(
                lambda tm, o=other, i=imgs, cc=cc, pp=pp: o.gpu(i, cc, pp, timings=tm), args.repeat
            )
            row = {"case": f"{shape} {interp}", "GPU POI/s": len(cc) / tm["kernel"], "compile s": first}
            if len(cc) <= cpu_max:
                other.cpu(cc[:WARM], pp[:WARM])
                dt, ref_out = _best(lambda o=other, cc=cc, pp=pp: o.cpu(cc, pp), 1)
                row["CPU POI/s"] = len(cc) / dt
                row.update(_compare(other, tt, ref_out, out))
            variants.append(row)
        results["variants"] = variants
        print(f"\nother shapes and interpolations, {len(cc):,} points")
        vcols = [("case", "s"), ("GPU POI/s", ",.0f"), ("compile s", ".1f")]
        if any("CPU POI/s" in r for r in variants):
            vcols += [("CPU POI/s", ",.0f"), ("max |du| px", ".1e"), ("same status", ".4f")]
        print(table([{k: r.get(k, np.nan) for k, _ in vcols} for r in variants], vcols))

    # ---- dic.correlate end to end
    n_end = min(max(counts), 100_000 if has_gpu else cpu_max)
    pts = _grid(size, n_end)
    ends = []
    for backend in ("cpu", "cuda") if has_gpu else ("cpu",):
        s = dic.Settings(subset=SUBSET, backend=backend)
        dic.correlate(ref, de, pts[:WARM], settings=s)  # warm-up
        dt, r = _best(lambda s=s: dic.correlate(ref, de, pts, settings=s), 1)
        tm = r.timings
        ends.append(
            {
                "backend": backend,
                "POI/s": len(pts) / dt,
                "total s": dt,
                "prefilter s": tm["prefilter"],
                "fft s": tm["fft"],
                "icgn s": tm["icgn"],
                "converged": float(r.converged.mean()),
            }
        )
    results["correlate"] = ends
    print(f"\ndic.correlate end to end, {len(pts):,} points (prefilter and FFT starts on the CPU either way)")
    print(
        table(
            ends,
            [
                ("backend", "s"),
                ("POI/s", ",.0f"),
                ("total s", ".2f"),
                ("prefilter s", ".2f"),
                ("fft s", ".2f"),
                ("icgn s", ".2f"),
                ("converged", ".4f"),
            ],
        )
    )
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(results, indent=1, default=float))
        print(f"\nwrote {args.json}")


if __name__ == "__main__":
    main()
