"""Bias and scatter per frame on the DIC Challenge 1.0 translation series (samples 1, 2, 3, 5).

    python bench/bench_dic_challenge.py [--data ../shared/data]

Images: SEM/iDICs DIC Challenge 1.0; cite P. L. Reu et al., "DIC Challenge: developing images and
guidelines for evaluating accuracy and resolution of 2D analyses", Exp. Mech. 58 (2018) 1067,
doi:10.1007/s11340-017-0349-0.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import tifffile

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import dic  # noqa: E402
from bench._common import machine, table  # noqa: E402
from dic.datasets import translation_series  # noqa: E402
from synthetic import speckle as sy  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    ap.add_argument("--subset", type=int, default=31)
    args = ap.parse_args()
    print(f"machine: {machine()}")
    for sample in (
        "dic_challenge1_sample1",
        "dic_challenge1_sample2",
        "dic_challenge1_sample3",
        "dic_challenge1_sample5",
    ):
        folder = args.data / sample
        if not folder.is_dir():
            print(f"{folder}: absent, skipped")
            continue
        ref_path, frames = translation_series(folder)
        ref = tifffile.imread(ref_path)
        pts = sy.grid_points(ref.shape, step=10, margin=40)
        rows = []
        for interp in ("bicubic", "quintic"):
            s = dic.Settings(subset=args.subset, interpolation=interp)
            for fr in frames:
                de = tifffile.imread(fr.path)
                t = time.perf_counter()
                r = dic.correlate(ref, de, pts, settings=s)
                dt = time.perf_counter() - t
                ok = r.converged
                rows.append(
                    {
                        "interp": interp,
                        "frame": fr.path.name[:22],
                        "u true": fr.u,
                        "v true": fr.v,
                        "conv %": 100 * ok.mean(),
                        "bias u": float(np.mean(r.u[ok]) - fr.u),
                        "bias v": float(np.mean(r.v[ok]) - fr.v),
                        "std u": float(np.std(r.u[ok])),
                        "std v": float(np.std(r.v[ok])),
                        "ms": 1e3 * dt,
                    }
                )
        print(f"\n{sample}: {len(pts)} points, {args.subset} px subsets, affine")
        print(
            table(
                rows,
                [
                    ("interp", "s"),
                    ("frame", "s"),
                    ("u true", ".2f"),
                    ("v true", ".2f"),
                    ("conv %", ".1f"),
                    ("bias u", "+.4f"),
                    ("bias v", "+.4f"),
                    ("std u", ".4f"),
                    ("std v", ".4f"),
                    ("ms", ".0f"),
                ],
            )
        )


if __name__ == "__main__":
    main()
