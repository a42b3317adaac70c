"""Figures: every function writes readable PNG and PDF files and returns their paths."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.image import imread

from metrics import (
    compaction_pressure,
    deformed_boundary,
    find_contacts,
    fit_crossover,
    fit_linear_regime_end,
    fit_power_law,
    fit_saturation,
)
from metrics import figures as fg

KAPPAS = (0.2, 0.6, 1.0)
LETTER = dict(E0=0.45e6, nu=0.5, Gamma=2.0, mu_M=0.25, phi_0=0.80, Z_0=3.8, k=4.8, alpha=0.7)


def curves():
    rng = np.random.default_rng(0)
    out = {}
    for kappa in KAPPAS:
        dphi = np.linspace(0.0, 0.12, 20)
        phi_max = 0.86 + 0.11 * kappa
        P = compaction_pressure(0.80 + dphi, **LETTER, kappa=kappa, phi_max=phi_max)
        c = 1.0 - dphi / 5.4
        out[kappa] = dict(
            eps=np.linspace(0, 0.1, 20), f=5e3 * np.linspace(0, 0.1, 20) ** 2 / kappa,
            dphi=dphi, dz=4.8 * dphi**0.7 + rng.normal(0, 0.03, 20), P=P, a=1.0 + 5e-7 * kappa * P,
            l=0.02 + 2.8 * kappa * dphi, c_mean=c, c_std=1e-3 + 0.04 * dphi, phi_max=phi_max,
        )  # fmt: skip
    return out


def check(paths, tmp_path, stem):
    assert [p.suffix for p in paths] == [".png", ".pdf"]
    assert all(p.parent == tmp_path and p.stem == stem and p.stat().st_size > 1000 for p in paths)
    img = imread(paths[0])
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 200
    assert img[..., :3].std() > 0.05  # something was drawn
    assert paths[1].read_bytes()[:5] == b"%PDF-"


def test_letter_figures(tmp_path):
    cv = curves()
    allx = np.concatenate([c["dphi"] for c in cv.values()])
    ally = np.concatenate([c["dz"] for c in cv.values()])
    power = fit_power_law(allx, ally)
    slopes = {"kappa": np.array(KAPPAS), "value": 5e-7 * np.minimum(KAPPAS, 0.8), "label": "slope"}
    k9 = np.linspace(0.2, 1.0, 9)
    sat = fit_saturation(k9, np.minimum(k9, 0.8) * 3.5)
    c = np.concatenate([x["c_mean"] for x in cv.values()])
    dphi = np.concatenate([x["dphi"] for x in cv.values()])
    cross = fit_crossover(c, np.where(c > 0.991, dphi, dphi * 0.8 + 0.2 * 0.0486), 1e3 + 2.2e6 * (0.991 - c))
    end = fit_linear_regime_end(dphi, np.where(dphi < 0.06, 1e-3 + 0.04 * dphi, 3.4e-3 + 0.1 * (dphi - 0.06)))
    models = {k: dict(LETTER, kappa=k, phi_max=cv[k]["phi_max"]) for k in KAPPAS}
    jobs = {
        "fig1c": lambda p: fg.plot_force_strain(cv, p),
        "fig2a": lambda p: fg.plot_coordination(cv, p, fit=power),
        "fig2b": lambda p: fg.plot_compaction(cv, p, models=models),
        "fig3a": lambda p: fg.plot_asphericity(cv, p, inset=slopes),
        "fig3b": lambda p: fg.plot_contact_length(
            cv, p, inset={"kappa": k9, "value": sat.predict(k9), "fit": sat}
        ),
        "fig4a": lambda p: fg.plot_strain_pressure(cv, p, crossover=cross),
        "fig4b": lambda p: fg.plot_strain_packing(cv, p, crossover=cross),
        "fig4c": lambda p: fg.plot_strain_std(cv, p, fit=end, inset={"kappa": k9, "value": 0.02 + 0.05 * k9}),
    }
    for stem, job in jobs.items():
        check(job(tmp_path / f"{stem}.svg"), tmp_path, stem)  # the suffix given is replaced


def test_missing_curve_key_is_reported(tmp_path):
    with pytest.raises(KeyError, match="'f'"):
        fg.plot_force_strain({0.5: {"eps": [0, 1]}}, tmp_path / "x")


def test_field_map(tmp_path):
    rng = np.random.default_rng(3)
    particles, boundaries = [], []
    centres = [(1000.0, 1000.0), (2880.0, 1000.0), (1940.0, 2600.0)]
    for i, (cx, cy) in enumerate(centres):
        t = np.linspace(0, 2 * np.pi, 400, endpoint=False)
        contour = np.array([cx, cy]) + 950.0 * np.stack([np.cos(t), np.sin(t)], axis=1)
        r, th = 900.0 * np.sqrt(rng.uniform(0, 1, 600)), rng.uniform(0, 2 * np.pi, 600)
        X = np.array([cx, cy]) + np.stack([r * np.cos(th), r * np.sin(th)], axis=1)
        u = -0.01 * (X[:, 0] - 1940.0) + 0.002 * (X[:, 1] - cy)
        v = 0.004 * (X[:, 1] - 1800.0)
        b = deformed_boundary(contour, X, u, v)
        boundaries.append(b)
        vm = 0.99 + 0.01 * rng.random(600)
        vm[:20] = np.nan
        particles.append({"boundary": b, "rigid": i == 2, "points": X + np.stack([u, v], axis=1), "vm": vm})
    contacts = find_contacts(boundaries, tolerance=10.0)
    assert contacts.n_contacts >= 1
    paths = fg.plot_field_map(particles, tmp_path / "fig1b", contacts=contacts, pixel_size_mm=25.4 / 2400)
    check(paths, tmp_path, "fig1b")
