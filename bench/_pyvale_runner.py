"""Run pyvale's 2-D subset DIC on a pair written by bench/bench_peers.py (run by pyvale's own interpreter).

    /work/venv-peers/bin/python bench/_pyvale_runner.py FOLDER

``FOLDER`` holds ``ref.npy``, ``def.npy`` (uint8), ``points.npy`` ((N, 2) points x, y: a full regular grid)
and ``params.json`` (``subset``, ``step``, ``threads``, ``repeat`` and ``kwargs``, passed on to
``pyvale.dic.calculate_2d``). pyvale chooses its own points: its subsets' top-left corners lie at multiples of
the step from the image origin, centre at corner + (subset - 1) / 2, and only subsets wholly inside its ROI
mask are correlated. So the images go in cropped by ``o = (x0 - (subset - 1) / 2) mod step`` px (per axis, x0
the first point), which puts its grid on ours, and the ROI mask is the bounding box of our subsets, which
gives it exactly our points (cropping both images shifts coordinates, not the displacement field). Its
coordinate convention (pixel [i, j] has its centre at x = j, y = i) is ours; bench_peers checks the result
against the known field.

pyvale's engine writes its results to files only: they go, binary, to a temporary folder and are read back
with ``pyvale.dic.import_2d``. The timed ``calculate_2d`` call includes its input checks, its Gaussian image
prefilter, the B-spline coefficients of both images, the correlation and the result write (a few MB; the
write and read-back are not separable from the call); its own stage timers (print_level 3, captured) give the
breakdown (``s_grid``: its subset grids; ``s_bspline``: the B-spline coefficients of both images; ``s_fft``: its
FFT windows; ``s_rg``: the reliability-guided Levenberg-Marquardt; ``s_write``: the result file), the rest of the
call being its Python checks and the Gaussian prefilter. Before the timed runs, one warm-up run on a ~330 px
crop of the pair (timed apart, like the import); then ``repeat`` runs, the fastest to ``FOLDER/pyvale.npz``.
Not imported by the project (pyvale lives in its own environment).
"""

from __future__ import annotations

import contextlib
import io
import json
import re
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

t_import = time.perf_counter()
from pyvale import dic as pdic  # noqa: E402

t_import = time.perf_counter() - t_import


def _layout(pts: np.ndarray, subset: int, step: int) -> tuple[int, int, tuple[int, int, int, int]]:
    """Crop offsets (ox, oy) and the ROI box (x0, x1, y0, y1, inclusive, in the cropped image)."""
    half = (subset - 1) // 2
    xs, ys = np.unique(pts[:, 0]), np.unique(pts[:, 1])
    if len(xs) * len(ys) != len(pts) or np.any(np.diff(xs) != step) or np.any(np.diff(ys) != step):
        raise ValueError("pyvale correlates a regular grid: the points must be a full grid of the step")
    ox, oy = int(xs[0] - half) % step, int(ys[0] - half) % step
    box = (int(xs[0]) - half - ox, int(xs[-1]) + half - ox, int(ys[0]) - half - oy, int(ys[-1]) + half - oy)
    return ox, oy, box


def _seconds(mmss: str) -> float:
    m, sec = mmss.split(":")
    return 60 * int(m) + float(sec)


def _stages(log: str) -> dict:
    """Stage seconds from pyvale's print_level 3 log (its timers and progress bars; same speed as level 0)."""
    log = re.sub(r"\x1b\[[0-9;]*m", "", log)
    st = {"grid": 0.0, "bspline": 0.0, "fft": 0.0, "rg": 0.0, "write": 0.0}
    for name, key in (("init multiwindow levels", "grid"), ("create subset grid", "grid"), ("interp", "bspline"),
                      ("write DIC results", "write")):
        for m in re.finditer(rf"Time to [^\n]*{name}:\s+(\d+:\d+\.\d+)", log):
            st[key] += _seconds(m.group(1))
    for m in re.finditer(r"\] (FFT \d+x\d+|Temporal) .*?:\n(.*?)(?=\n\[20|\Z)", log, re.S):
        times = re.findall(r"Time:\s+(\d+:\d+\.\d+)", m.group(2))
        if times:
            st["fft" if m.group(1).startswith("FFT") else "rg"] += _seconds(times[-1])
    return st


def correlate(ref, de, pts, prm: dict, out: Path) -> tuple[float, dict]:
    subset, step = prm["subset"], prm["step"]
    ox, oy, (x0, x1, y0, y1) = _layout(pts, subset, step)
    r = np.ascontiguousarray(ref[oy:, ox:])
    d = np.ascontiguousarray(de[oy:, ox:])
    roi = np.zeros(r.shape, dtype=bool)
    roi[y0:y1 + 1, x0:x1 + 1] = True
    centre = pts[np.argmin(np.hypot(*(pts - pts.mean(axis=0)).T))]
    seed = [(int(centre[0]) - ox, int(centre[1]) - oy)]
    kwargs = dict(prm["kwargs"])
    out.mkdir(parents=True, exist_ok=True)
    log = io.StringIO()
    t, tc = time.perf_counter(), time.process_time()
    with contextlib.redirect_stdout(log):
        pdic.calculate_2d(reference=r, deformed=d, roi_mask=roi, seed=seed, subset_size=subset, subset_step=step,
                          num_threads=prm["threads"], output_basepath=out, output_binary=True,
                          output_below_threshold=True, output_prefix="res_", print_level=3, **kwargs)
    dt, cpu = time.perf_counter() - t, time.process_time() - tc
    files = sorted(out.glob("res_*"))
    res = pdic.import_2d(data=files, delimiter=",", binary=True, layout="column", print_level=0)
    # back to our points: pyvale's centre (cropped image) + the crop offset
    index = {(int(x) + ox, int(y) + oy): k for k, (x, y) in enumerate(zip(res.ss_x, res.ss_y, strict=True))}
    n = len(pts)
    u, v = np.full(n, np.nan), np.full(n, np.nan)
    conv = np.zeros(n, dtype=bool)
    cost = np.full(n, np.nan)
    niter = np.full(n, -1)
    found = 0
    for i, (x, y) in enumerate(pts.astype(int)):
        k = index.get((int(x), int(y)))
        if k is None:
            continue
        found += 1
        u[i], v[i] = res.u_px[0][k], res.v_px[0][k]
        conv[i], cost[i], niter[i] = res.converged[0][k], res.cost[0][k], res.niter[0][k]
    for f in files:
        f.unlink()
    return dt, {"stages": _stages(log.getvalue()), "u": u, "v": v, "converged": conv, "cost": cost, "niter": niter,
                "found": found, "extra": len(res.ss_x) - found, "t_cpu": cpu}


def run(folder: Path) -> None:
    ref = np.load(folder / "ref.npy")
    de = np.load(folder / "def.npy")
    pts = np.load(folder / "points.npy").astype(np.float64)
    prm = json.loads((folder / "params.json").read_text())
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        # warm-up on a small crop (first-call costs: OpenMP threads, allocator, FFT plans)
        sub = pts[(pts[:, 0] < pts[0, 0] + 200) & (pts[:, 1] < pts[0, 1] + 200)]
        edge = int(sub.max()) + prm["subset"] + 64
        warm, _ = correlate(ref[:edge, :edge], de[:edge, :edge], sub, prm, tmp / "warm")
        best = None
        for _ in range(prm["repeat"]):
            dt, r = correlate(ref, de, pts, prm, tmp / "run")
            if best is None or dt < best[0]:
                best = (dt, r)
    dt, r = best
    stages = r.pop("stages")
    np.savez(folder / "pyvale.npz", t_total=dt, t_warmup=warm, t_import=t_import, n_warmup=len(sub),
             **{f"s_{k}": val for k, val in stages.items()}, **r)


if __name__ == "__main__":
    run(Path(sys.argv[1]))
