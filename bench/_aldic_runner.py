"""Run al-dic's local IC-GN on a pair written by bench/bench_peers.py (run by al-dic's own interpreter).

    /work/venv-peers/bin/python bench/_aldic_runner.py FOLDER

``FOLDER`` holds ``ref.npy``, ``def.npy``, ``points.npy`` ((N, 2) node coordinates x, y) and ``params.json``
(``winsize``, ``step``, ``search``, ``tol``, ``repeat``). The steps are al-dic's own Sections 3 and 4
(``al_dic.core.pipeline.run_aldic``) on those nodes: the images normalised by their mean and standard
deviation, the reference's 7-point gradients, the FFT integer search on al-dic's grid of the same step
(linearly interpolated to the nodes, as the pipeline does when its grid and mesh differ), then the 6-DOF
local IC-GN with its precompute. Everything runs once to compile, then ``repeat`` times; the fastest run's
seconds and its displacements go to ``FOLDER/aldic.npz``. Not imported by the project (al-dic lives in its
own environment).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
from al_dic import dicpara_default
from al_dic.core.data_structures import GridxyROIRange
from al_dic.io.image_ops import compute_image_gradient, normalize_one
from al_dic.solver.integer_search import integer_search
from al_dic.solver.local_icgn import local_icgn, local_icgn_precompute
from scipy.interpolate import RegularGridInterpolator


def run(folder: Path) -> None:
    ref = np.load(folder / "ref.npy").astype(np.float64)
    de = np.load(folder / "def.npy").astype(np.float64)
    nodes = np.load(folder / "points.npy").astype(np.float64)
    prm = json.loads((folder / "params.json").read_text())
    h, w = ref.shape
    roi = GridxyROIRange(gridx=(0, w - 1), gridy=(0, h - 1))
    para = dicpara_default(
        winsize=prm["winsize"],
        winstepsize=prm["step"],
        size_of_fft_search_region=prm["search"],
        tol=prm["tol"],
        gridxy_roi_range=roi,
    )
    best = None
    for _ in range(1 + prm["repeat"]):
        t0 = time.perf_counter()
        c0 = time.process_time()
        f = normalize_one(ref, roi)
        g = normalize_one(de, roi)
        mask = np.ones_like(f)
        grads = compute_image_gradient(f, mask, img_raw=f)
        t1 = time.perf_counter()
        x0, y0, u, v, _ = integer_search(f, g, para)
        query = np.column_stack([nodes[:, 1], nodes[:, 0]])
        start = np.empty(2 * len(nodes))
        for k, grid in enumerate((u, v)):
            lin = RegularGridInterpolator((y0, x0), grid, method="linear", bounds_error=False, fill_value=None)
            start[k::2] = lin(query)
        t2 = time.perf_counter()
        ctx = local_icgn_precompute(nodes, grads, f, para)
        U, F, _, conv_iter, bad, _ = local_icgn(start, nodes, grads, f, g, para, para.tol, ctx=ctx)
        t3 = time.perf_counter()
        times = {"prepare": t1 - t0, "fft": t2 - t1, "icgn": t3 - t2, "total": t3 - t0,
                 "cpu": time.process_time() - c0}
        if best is None or times["total"] < best[0]["total"]:
            best = (times, U, conv_iter, int(bad))
    times, U, conv_iter, bad = best
    np.savez(folder / "aldic.npz", u=U[0::2], v=U[1::2], conv_iter=conv_iter, bad=bad, max_iter=para.icgn_max_iter,
             **{f"t_{k}": val for k, val in times.items()})


if __name__ == "__main__":
    run(Path(sys.argv[1]))
