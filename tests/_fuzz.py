"""Seeded random inputs to dic.correlate and dic.correlate_sequence, and the invariants every outcome keeps.

Used by tests/test_fuzz_dic.py (a few hundred cases) and bench/fuzz_dic.py (as many as asked). A case is
built from its seed alone, so a failure is replayed with ``run_case(seed)``.

Every outcome must be one of: a ValueError or TypeError (with a message) for the invalid inputs, or a result
whose non-converged points are NaN everywhere and whose converged points are finite -- and none converged
where the truth says nothing can be measured (unrelated images, constant or pure-noise images, subsets inside
a hole).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

import dic
from dic.status import Status
from synthetic import speckle as sy

KINDS = ("related", "unrelated", "constant", "noise", "hole", "half", "sequence", "invalid")
DTYPES = (np.uint8, np.uint16, np.int32, np.float32, np.float64)
#: a converged point further than this from the truth is a false match (px)
GROSS = 1.0
#: seconds a case may take before it counts as a hang
BUDGET = 30.0


@dataclass
class Outcome:
    seed: int
    kind: str
    result: str  # "ok", "ValueError", "TypeError"
    converged: int = 0
    points: int = 0
    seconds: float = 0.0
    notes: list = field(default_factory=list)


def _speckle(rng, rows, cols):
    ext = (-40.0, cols + 40.0, -40.0, rows + 40.0)
    radius = rng.choice([(0.7, 1.1), (1.2, 2.0), (2.0, 3.0)])
    return sy.make_speckle(ext, seed=rng, radius=tuple(radius), density=float(rng.uniform(0.02, 0.06)))


def _render(rng, speckle, shape, field_, noise):
    return sy.render(speckle, shape, field_, noise=noise, bits=None, seed=rng, quadrature=2)


def _cast(rng, img: np.ndarray, dtype) -> np.ndarray:
    if np.issubdtype(dtype, np.integer):
        top = np.iinfo(dtype).max if dtype != np.int32 else 4095
        scale = top / 255.0 if dtype != np.uint8 else 1.0
        return np.clip(np.rint(np.nan_to_num(img) * scale), 0, top).astype(dtype)
    out = img.astype(dtype)
    if rng.random() < 0.25:  # tiny or huge values
        out = out * dtype(10.0 ** float(rng.choice([-30, -12, 12, 30])))
    return out


def _settings(rng) -> dic.Settings:
    kw = {
        "subset": int(rng.choice([7, 9, 11, 15, 21, 31])),
        "shape": str(rng.choice(["affine", "affine", "quadratic"])),
        "interpolation": str(rng.choice(["bicubic", "bicubic", "quintic"])),
        "search_radius": int(rng.choice([0, 4, 16, 16, 40])),
        "min_zncc": float(rng.choice([0.5, 0.9, 0.9, 0.99])),
        "max_iterations": int(rng.choice([3, 40, 40])),
        "seed_spacing": rng.choice([None, None, 0, 13]),
        "feature_start": str(rng.choice(["auto", "auto", "never", "always"])),
        "min_valid_fraction": float(rng.choice([0.3, 0.5, 1.0])),
    }
    if kw["seed_spacing"] is not None:
        kw["seed_spacing"] = int(kw["seed_spacing"])
    return dic.Settings(**kw)


def _points(rng, rows, cols, n):
    pts = np.column_stack([rng.uniform(0, cols - 1, n), rng.uniform(0, rows - 1, n)])
    if n and rng.random() < 0.3:  # the border and duplicates
        pts[0] = (0.0, 0.0)
        pts[-1] = (cols - 1.0, rows - 1.0)
        if n > 2:
            pts[1] = pts[2]
    if rng.random() < 0.5:
        pts = np.rint(pts)
    return pts


def _check_result(r, n: int, s: dic.Settings) -> None:
    assert len(r) == n and r.u.shape == (n,) and r.grad.shape == (n, 2, 2) and r.status.dtype == np.int8
    valid = {int(x) for x in Status}
    assert set(np.unique(r.status).tolist()) <= valid
    ok = r.converged
    for a in (r.u, r.v, r.zncc):
        assert np.all(np.isnan(a[~ok])), "a non-converged point carries a value"
        assert np.all(np.isfinite(a[ok])), "a converged point carries NaN or inf"
    assert np.all(np.isnan(r.grad[~ok])) and np.all(np.isfinite(r.grad[ok]))
    assert np.all(r.zncc[ok] >= s.min_zncc - 1e-12)


def _mask(rng, shape):
    choice = rng.integers(5)
    if choice == 0:
        return None
    if choice == 1:
        return rng.random(shape) > 0.3
    if choice == 2:
        return np.zeros(shape, bool)
    yy, xx = np.mgrid[: shape[0], : shape[1]]
    return np.hypot(xx - shape[1] / 2, yy - shape[0] / 2) < 0.4 * min(shape)


def _correlate_case(rng, kind: str, out: Outcome) -> None:
    rows, cols = int(rng.integers(8, 140)), int(rng.integers(8, 160))
    shape = (rows, cols)
    noise = float(rng.choice([0.0, 0.5, 1.5, 5.0]))
    dtype = DTYPES[rng.integers(len(DTYPES))]
    truth = None  # a Field where the images are related, or None where nothing can be measured
    field_ = sy.Affine(A=tuple(map(tuple, rng.uniform(-0.03, 0.03, (2, 2)))), t=tuple(rng.uniform(-3, 3, 2)),
                       center=(cols / 2, rows / 2))
    if kind in ("related", "hole", "half"):
        sp = _speckle(rng, rows, cols)
        if kind == "half":
            sp = sp.select(sp.centers[:, 0] < cols * rng.uniform(0.3, 0.7))
        ref = _render(rng, sp, shape, None, noise)
        de = _render(rng, sp, shape, field_, noise)
        truth = field_
    elif kind == "unrelated":
        ref = _render(rng, _speckle(rng, rows, cols), shape, None, noise)
        de = _render(rng, _speckle(rng, rows, cols), shape, None, noise)
    elif kind == "constant":
        ref = np.full(shape, float(rng.uniform(0, 255)))
        de = np.full(shape, float(rng.uniform(0, 255)))
    else:  # noise
        ref = rng.normal(100, 20, shape)
        de = rng.normal(100, 20, shape)
    ref, de = _cast(rng, ref, dtype), _cast(rng, de, dtype)
    hole = None
    if kind == "hole" and np.issubdtype(de.dtype, np.floating):
        y0, x0 = int(rng.integers(0, rows // 2 + 1)), int(rng.integers(0, cols // 2 + 1))
        hole = (x0, min(cols, x0 + int(rng.integers(8, 80))), y0, min(rows, y0 + int(rng.integers(8, 80))))
        de = de.copy()
        de[hole[2] : hole[3], hole[0] : hole[1]] = rng.choice([np.nan, np.inf])
    s = _settings(rng)
    n = int(rng.choice([1, 3, 20, 60]))
    pts = _points(rng, rows, cols, n)
    mask = _mask(rng, shape) if rng.random() < 0.3 else None
    init = None
    r_init = rng.random()
    if r_init < 0.2:
        init = np.zeros((n, 2))
    elif r_init < 0.35:
        init = np.column_stack([rng.uniform(-8, 8, (n, 2)), rng.uniform(-0.2, 0.2, (n, 4))])
    elif r_init < 0.4 and truth is not None:
        init = truth.displacement(pts)
    out.points = n
    r = dic.correlate(ref, de, pts, settings=s, mask=mask, init=init)
    _check_result(r, n, s)
    out.converged = int(r.converged.sum())
    if truth is None:
        assert not r.converged.any(), f"{kind}: {out.converged} point(s) converged on images with nothing to find"
    else:
        true = truth.displacement(pts)
        e = np.hypot(r.u - true[:, 0], r.v - true[:, 1])[r.converged]
        assert np.all(e <= GROSS), f"{kind}: converged {np.max(e):.2f} px off the truth"
        if hole is not None:
            h = s.subset // 2
            X = pts + true
            x0, x1, y0, y1 = hole
            deep = (X[:, 0] - h - 3 > x0) & (X[:, 0] + h + 3 < x1) & (X[:, 1] - h - 3 > y0) & (X[:, 1] + h + 3 < y1)
            assert not r.converged[deep].any(), "a point inside the hole converged"
    if rng.random() < 0.15:  # determinism: again, and on one thread
        again = dic.correlate(ref, de, pts, settings=dic.Settings(**{**s.to_dict(), "threads": 1}), mask=mask,
                              init=init)
        np.testing.assert_array_equal(again.status, r.status)
        np.testing.assert_array_equal(again.u, r.u)
        np.testing.assert_array_equal(again.grad, r.grad)


def _sequence_case(rng, out: Outcome) -> None:
    rows, cols = int(rng.integers(24, 120)), int(rng.integers(24, 140))
    shape = (rows, cols)
    related = rng.random() < 0.6
    sp = _speckle(rng, rows, cols)
    n_frames = int(rng.integers(2, 5))
    step = rng.uniform(-1.5, 1.5, 2)
    frames = []
    for k in range(n_frames):
        if related or k == 0:
            f = None if k == 0 else sy.translation(*(step * k))
            frames.append(_render(rng, sp, shape, f, 1.0))
        else:
            frames.append(_render(rng, _speckle(rng, rows, cols), shape, None, 1.0))
    s = _settings(rng)
    n = int(rng.choice([1, 10, 40]))
    pts = _points(rng, rows, cols, n)
    mode = str(rng.choice(["fixed", "incremental", "auto"]))
    out.points = n
    for fr in dic.correlate_sequence(frames, pts, settings=s, reference=mode):
        ok = fr.converged
        for a in (fr.u, fr.v, fr.zncc):
            assert np.all(np.isnan(a[~ok])) and np.all(np.isfinite(a[ok]))
        assert np.all(np.isnan(fr.grad[~ok])) and np.all(np.isfinite(fr.grad[ok]))
        if fr.frame > 0:
            out.converged += int(ok.sum())
            if related:
                e = np.hypot(fr.u - step[0] * fr.frame, fr.v - step[1] * fr.frame)[ok]
                assert np.all(e <= GROSS), f"sequence frame {fr.frame}: converged {np.max(e):.2f} px off"
            else:
                assert not ok.any(), f"sequence frame {fr.frame} of unrelated images: {int(ok.sum())} converged"


def _invalid_case(rng, out: Outcome) -> None:
    """Inputs the library must refuse with ValueError or TypeError (the caller checks the type)."""
    img = (rng.random((40, 50)) * 255).astype(np.uint8)
    choice = int(rng.integers(12))
    pts = [[20.0, 20.0]]
    kw = {}
    if choice == 0:
        pts = np.array([[20 + 1j, 20]])
    elif choice == 1:
        pts = [["a", "b"]]
    elif choice == 2:
        pts = [[True, 3.0]]
    elif choice == 3:
        pts = [[np.nan, 3.0]]
    elif choice == 4:
        pts = [[60.0, 3.0]]
    elif choice == 5:
        kw["init"] = np.array([[0.0, 0.0, np.inf, 0.0, 0.0, 0.0]])
    elif choice == 6:
        kw["init"] = np.zeros((2, 2))
    elif choice == 7:
        kw["mask"] = np.ones((40, 50))
    elif choice == 8:
        img = img.astype(complex)
    elif choice == 9:
        kw["settings"] = dic.Settings(subset=int(rng.choice([5, 8, 30, -1])))
    elif choice == 10:
        kw["settings"] = dic.Settings(max_residual=float(rng.choice([0.0, np.nan, np.inf])))
    else:
        pts = np.zeros((3, 3))
    dic.correlate(img, img, pts, **kw)
    raise AssertionError(f"invalid input {choice} was accepted")


def run_case(seed: int) -> Outcome:
    """Build case ``seed``, run it, check its invariants (AssertionError on a violation)."""
    rng = np.random.default_rng(seed)
    kind = KINDS[int(rng.integers(len(KINDS)))]
    out = Outcome(seed, kind, "ok")
    t = time.perf_counter()
    try:
        if kind == "sequence":
            _sequence_case(rng, out)
        elif kind == "invalid":
            _invalid_case(rng, out)
        else:
            _correlate_case(rng, kind, out)
    except (ValueError, TypeError) as e:
        assert str(e), f"{type(e).__name__} without a message"
        # only the invalid inputs may be refused: every other case is a valid call (an internal step that
        # raises, such as a start computed as NaN and then refused as the caller's, is a bug)
        assert kind == "invalid", f"{kind}: a valid call raised {type(e).__name__}: {e}"
        out.result = type(e).__name__
        out.notes.append(str(e)[:120])
    out.seconds = time.perf_counter() - t
    assert out.seconds <= BUDGET, f"case took {out.seconds:.1f} s"
    return out
