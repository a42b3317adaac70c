"""DIC Challenge 1.0 translation series (Reu et al., Exp. Mech. 58 (2018) 1067): bias and scatter per frame.

The numbers are logged (``pytest -o log_cli=true``) and printed as a table by
``python bench/bench_dic_challenge.py``; the bounds below are what this engine reaches with margin.
"""

from __future__ import annotations

import logging

import numpy as np
import pytest
import tifffile

import dic
from dic.datasets import translation_series
from synthetic import speckle as sy

log = logging.getLogger(__name__)

# sample: (max |bias| per component, max std per component) in px, bicubic, 31 px subsets
BOUNDS = {
    "dic_challenge1_sample1": (0.002, 0.003),
    "dic_challenge1_sample3": (0.006, 0.006),
    "dic_challenge1_sample5": (0.009, 0.005),
}


@pytest.mark.parametrize("sample", sorted(BOUNDS))
def test_translation_series(sample, data_dir):
    folder = data_dir / sample
    if not folder.is_dir():
        pytest.skip(f"{folder} absent")
    ref_path, frames = translation_series(folder)
    ref = tifffile.imread(ref_path)
    pts = sy.grid_points(ref.shape, step=10, margin=40)
    max_bias, max_std = BOUNDS[sample]
    for fr in frames:
        r = dic.correlate(ref, tifffile.imread(fr.path), pts, settings=dic.Settings(subset=31))
        ok = r.converged
        bias = (np.mean(r.u[ok]) - fr.u, np.mean(r.v[ok]) - fr.v)
        std = (np.std(r.u[ok]), np.std(r.v[ok]))
        log.info(
            "%s %s: converged %.3f bias %+.4f %+.4f std %.4f %.4f",
            sample,
            fr.path.name,
            ok.mean(),
            *bias,
            *std,
        )
        assert ok.mean() >= 0.99, fr.path.name
        assert max(abs(b) for b in bias) <= max_bias, (fr.path.name, bias)
        assert max(std) <= max_std, (fr.path.name, std)
