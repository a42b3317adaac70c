"""Correlate one image pair at a set of points: validation, start-up strategy, IC-GN refinement, and the
tests that make a converged point a unique match.

The story of :func:`correlate`:

1. validate the inputs (points and starts must be finite real numbers) and convert the images (only the
   given arrays; ROIs of huge frames are cut by the caller) to float64 scaled by a power of two into
   [128, 256), B-spline coefficients computed once per image; the noise level of each image and a map of
   the residual a correct match leaves are measured once per image (:mod:`dic.uniqueness`);
2. measure every reference subset's texture (one pass over its pixels): its information and where it
   lies. A subset whose texture sits on one side cannot pin the displacement at its centre: unless a
   larger subset about it holds its texture spread, it is ``ONE_SIDED`` and never correlated. A subset
   with too few speckles for the search region is *not decisive*: a false match could look as good;
3. find a start for every point: the caller's ``init``, or the FFT integer search on a coarse set of seed
   points whose converged warps then seed their neighbours (an FFT costs about as much as the IC-GN
   itself, so it runs only where no better start exists);
4. refine every point with the IC-GN kernel, in parallel on the CPU or one GPU thread per point
   (``Settings.backend``, :mod:`dic.gpu`); then every point the kernel calls converged passes the
   uniqueness tests (:func:`_check`): its residual must be what noise and interpolation leave
   (``HIGH_RESIDUAL`` otherwise), a subset that is not decisive must be confirmed by the smallest
   decisive larger subset about it, started from its warp (``AMBIGUOUS`` otherwise), and a texture that
   repeats within the search region -- tested on a coarse grid of probes and around those that repeat --
   makes any match ``REPEATED``. The tests run on every path: FFT starts, starts from neighbours, the
   caller's ``init``, feature starts, retries, and so in sequences;
5. retry points whose correlation failed (not those that cannot be measured: too few pixels, no texture,
   one-sided texture), first from their nearest converged neighbour, then from their own FFT search;
6. return a :class:`Result` with NaN wherever the status is not ``CONVERGED``.

Why each threshold is what it is (details and references in :mod:`dic.uniqueness`):

* the residual test compares the match's residual with the one measured in the images themselves (noise
  of both images plus the texture finer than the interpolation follows, from a sixth-order high-pass),
  so a correct match has a ratio near 1 whatever the noise, the contrast or the speckle size;
  ``Settings.max_residual`` (6) leaves room for a shape function's misfit on a real field (the 99.9th
  percentile of correct matches was below 4 on every test field);
* ``Settings.max_leverage`` (2) is a subset textured on exactly one half, the same limit
  ``min_valid_fraction = 0.5`` sets for a masked subset;
* decisiveness follows from the subset's number of speckles ``K`` and the number of independent places in
  the search region: a false match's best ZNCC is the extreme of those places' correlations, and a
  decisive subset's best false match fails ``min_zncc`` or the residual test by a factor 2;
* a verification agrees within 4 standard deviations of the difference of the two estimates (from each
  match's own residual and texture), or 0.05 px (the systematic error of subset DIC);
* a repeat is a place outside the subset's main correlation peak (2.5 correlation lengths) whose ZNCC
  with the subset would pass ``min_zncc`` and the residual test.
"""

from __future__ import annotations

import hashlib
import logging
import time
import weakref
from dataclasses import dataclass, field, replace

import numba
import numpy as np
from scipy.spatial import cKDTree

from dic import gpu
from dic import uniqueness as uq
from dic.features import affine_starts, match_features
from dic.fftinit import integer_search
from dic.image import Prepared, check_image
from dic.kernels.icgn import IcgnOptions, Images, icgn, icgn_prepared, icgn_setup
from dic.kernels.texture import match_residual, without_clipped
from dic.settings import Settings
from dic.status import RETRYABLE, Status

log = logging.getLogger(__name__)

__all__ = ["Result", "correlate", "correlate_prepared"]


@dataclass(frozen=True)
class Result:
    """Outcome of :func:`correlate` at ``N`` points (NaN values wherever ``status != CONVERGED``).

    Attributes
    ----------
    points : ndarray of shape (N, 2)
        Reference points ``(x, y)`` in pixels.
    u, v : ndarray of shape (N,)
        Displacement along x and y in pixels (Lagrangian).
    grad : ndarray of shape (N, 2, 2)
        ``[[du/dx, du/dy], [dv/dx, dv/dy]]`` at the points, from the subset shape function.
    zncc : ndarray of shape (N,)
        Zero-normalised cross-correlation of the final match.
    status : ndarray of shape (N,), int8
        :class:`dic.Status` codes.
    iterations : ndarray of shape (N,), int32
        Gauss-Newton iterations of the final refinement.
    params : ndarray of shape (N, 6 or 12)
        The warp in pixel units: ``[u, ux, uy, v, vx, vy]`` (affine) or
        ``[u, ux, uy, uxx, uxy, uyy, v, vx, vy, vxx, vxy, vyy]`` (quadratic), about the subset centre.
    centers : ndarray of shape (N, 2), int64
        Subset centres (the points rounded to pixels); ``params`` refer to them.
    timings : dict
        Seconds spent per stage.
    """

    points: np.ndarray
    u: np.ndarray
    v: np.ndarray
    grad: np.ndarray
    zncc: np.ndarray
    status: np.ndarray
    iterations: np.ndarray
    params: np.ndarray
    centers: np.ndarray
    settings: Settings
    timings: dict = field(default_factory=dict)

    @property
    def converged(self) -> np.ndarray:
        """Boolean mask of the points that carry values."""
        return self.status == Status.CONVERGED

    @property
    def displacement(self) -> np.ndarray:
        """``(N, 2)`` array of ``(u, v)``."""
        return np.column_stack([self.u, self.v])

    def __len__(self) -> int:
        return len(self.points)


# --------------------------------------------------------------------------------------------- validation
def _real_array(a, name: str) -> np.ndarray:
    """``a`` as a float64 array, if it holds real numbers only (no complex, bool, str or other objects)."""
    if not isinstance(a, np.ndarray):
        obj = np.asarray(a, dtype=object)
        for v in obj.ravel():
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise TypeError(f"{name} must hold real numbers, got an element of type {type(v).__name__}")
        a = np.asarray(obj.tolist() if obj.ndim else obj.item(), dtype=np.float64)
    elif a.dtype.kind not in "iuf":
        if a.dtype.kind == "O":
            return _real_array(a.tolist(), name)
        raise TypeError(f"{name} must hold real numbers, got dtype {a.dtype}")
    return np.asarray(a, dtype=np.float64)


def check_points(points, name: str = "points") -> np.ndarray:
    """``(N, 2)`` float64 array of finite real ``(x, y)``; TypeError or ValueError naming ``name``."""
    try:
        pts = _real_array(points, name)
    except (TypeError, ValueError) as e:
        if isinstance(e, TypeError) and name in str(e):
            raise
        raise TypeError(f"{name} must be a numeric (N, 2) array of (x, y), got {type(points).__name__}") from e
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"{name} must have shape (N, 2) holding (x, y), got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError(f"{name} contain NaN or inf")
    return pts


def _check_points(points, shape) -> np.ndarray:
    pts = check_points(points)
    rows, cols = shape
    outside = (pts[:, 0] < 0) | (pts[:, 0] > cols - 1) | (pts[:, 1] < 0) | (pts[:, 1] > rows - 1)
    if np.any(outside):
        k = int(np.flatnonzero(outside)[0])
        raise ValueError(
            f"points: {int(outside.sum())} point(s) outside the image of shape {shape}, "
            f"e.g. points[{k}] = {tuple(pts[k])}"
        )
    return pts


def _init_params(init, n: int, nparam: int) -> np.ndarray:
    """Starting warps in pixel units from ``init``: (N, 2) (u, v), (N, 6) or a previous Result."""
    p = np.zeros((n, nparam))
    vi = 3 if nparam == 6 else 6
    if isinstance(init, Result):
        if len(init) != n:
            raise ValueError(f"init: Result has {len(init)} points, expected {n}")
        disp, grad = init.displacement, init.grad
    else:
        try:
            a = _real_array(init, "init")
        except ValueError as e:
            raise ValueError(f"init must be a numeric array of shape ({n}, 2) or ({n}, 6)") from e
        if a.ndim != 2 or a.shape[0] != n or a.shape[1] not in (2, 6):
            raise ValueError(
                f"init must have shape ({n}, 2) (u, v) or ({n}, 6) (u, v, du/dx, du/dy, dv/dx, dv/dy), "
                f"got {a.shape}"
            )
        disp = a[:, :2]
        grad = np.zeros((n, 2, 2)) if a.shape[1] == 2 else a[:, 2:].reshape(n, 2, 2)
    if not (np.all(np.isfinite(disp)) and np.all(np.isfinite(grad))):
        raise ValueError("init holds NaN or inf: give a finite start for every point (or omit init)")
    p[:, 0], p[:, vi] = disp[:, 0], disp[:, 1]
    p[:, 1], p[:, 2] = grad[:, 0, 0], grad[:, 0, 1]
    p[:, vi + 1], p[:, vi + 2] = grad[:, 1, 0], grad[:, 1, 1]
    return p


# ------------------------------------------------------------------------------------------ unit conversion
def _scale(nparam: int, half: int) -> np.ndarray:
    """Factors taking pixel-unit parameters to the kernel's normalised units (multiply)."""
    one = np.array([1.0 / half, 1.0, 1.0]) if nparam == 6 else np.array([1.0 / half, 1, 1, half, half, half])
    return np.concatenate([one, one])


def _move_params(p: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Re-centre pixel-unit warps ``p`` by offsets ``d`` ``(N, 2)``: the same field, about ``centre + d``."""
    nparam = p.shape[1]
    q = p.copy()
    vi = 3 if nparam == 6 else 6
    dx, dy = d[:, 0], d[:, 1]
    for o in (0, vi):
        q[:, o] = p[:, o] + p[:, o + 1] * dx + p[:, o + 2] * dy
        if nparam == 12:
            q[:, o] += 0.5 * p[:, o + 3] * dx * dx + p[:, o + 4] * dx * dy + 0.5 * p[:, o + 5] * dy * dy
            q[:, o + 1] = p[:, o + 1] + p[:, o + 3] * dx + p[:, o + 4] * dy
            q[:, o + 2] = p[:, o + 2] + p[:, o + 4] * dx + p[:, o + 5] * dy
    return q


# ---------------------------------------------------------------------------------------------- strategy
def _seed_indices(points: np.ndarray, spacing: int) -> np.ndarray:
    """One point per ``spacing``-sized grid cell: the one nearest the cell centre."""
    if spacing <= 0 or len(points) == 0:
        return np.arange(len(points))
    cell = np.floor(points / spacing).astype(np.int64)
    centre = (cell + 0.5) * spacing
    dist = np.sum((points - centre) ** 2, axis=1)
    key = cell[:, 0] * 1_000_003 + cell[:, 1]
    order = np.lexsort((dist, key))
    first = np.ones(len(order), dtype=bool)
    first[1:] = key[order][1:] != key[order][:-1]
    return np.sort(order[first])


def min_valid_pixels(s: Settings, side):
    """Fewest valid pixels a subset of ``side`` px (one, or an array of sides) needs: ``min_valid_fraction``
    of its square, and never fewer than the warp's parameters."""
    return np.maximum(s.n_params, np.ceil(s.min_valid_fraction * np.square(side)))


def kernel_options(s: Settings) -> IcgnOptions:
    """The scalar options of the IC-GN kernels (CPU and CUDA), from the settings: half-width, order,
    iterations, tolerance and divergence limit in units of the half-width, fewest valid pixels, largest
    condition number, lowest ZNCC."""
    return IcgnOptions.make(
        half=s.half,
        order=s.order,
        max_iterations=s.max_iterations,
        tolerance=s.tolerance / s.half,
        min_valid=int(min_valid_pixels(s, s.subset)),
        max_condition=s.max_condition,
        max_shift=max(1.0, (s.search_radius + 2.0) / s.half),
        min_zncc=s.min_zncc,
    )


#: what depends on the reference image alone (its subsets' texture, their self-similarity), kept with the
#: :class:`Prepared` reference as long as it lives: a sequence correlates one reference with many frames, and
#: these cost as much as a frame's own work (the self-similarity is an FFT search per probe). Each entry is
#: keyed by the call's mask (by identity: a mask must not be changed in place while its reference is reused)
#: and a digest of its arguments; at most ``_MEMO_ENTRIES`` per reference (the least recently used dropped).
_REFERENCE_MEMO: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_MEMO_ENTRIES = 32


def _digest(*parts) -> bytes:
    h = hashlib.blake2b(digest_size=16)
    for x in parts:
        if isinstance(x, np.ndarray):
            h.update(repr((x.dtype.str, x.shape)).encode())
            h.update(np.ascontiguousarray(x).tobytes())
        else:
            h.update(repr(x).encode())
    return h.digest()


def _valid_maps(ref: Prepared, mask) -> tuple[np.ndarray, np.ndarray]:
    """The reference pixels that may enter a subset, as bool and as uint8."""
    if mask is None:
        valid = ref.finite
    else:
        valid = mask.astype(bool) if ref.all_finite else ref.finite & mask
    return valid, valid.astype(np.uint8)


class _Problem:
    """What the kernel needs for one image pair, prepared once."""

    def __init__(self, ref: Prepared, deformed: Prepared, mask, s: Settings, backend: str = "cpu"):
        self.s = s
        self.backend = backend
        self._prepared = (ref, deformed)
        self._mask = mask
        self._device = None  # gpu.device_images, uploaded on the first GPU refinement
        # the reference's valid pixels (bool, and uint8 for the kernels): one reference and mask serve many
        # frames, and the two full-window passes cost 11 ms on a 2400-dpi grain's window
        # (left writeable: numba compiles the IC-GN kernel again for a read-only array, and the tracker's
        # registrations and refine_unclipped hand it writeable maps; 18 s more on every fresh cache)
        self.ref_valid_bool, valid_u8 = self._memo("valid", lambda: _valid_maps(ref, mask), freeze=False)
        f, gx, gy = ref.gradients
        self.images = Images(f, gx, gy, valid_u8, deformed.coef, deformed.bad)
        self._matches = None
        # what the uniqueness checks need (dic.uniqueness): noise gain; noise levels and maps on first use
        self.grad_gain = uq.gradient_noise_gain(s.order)
        self._maps = None

    @property
    def ref(self) -> np.ndarray:
        """The reference image's values (:attr:`dic.image.Prepared.values`: the integers of an 8-bit scan)."""
        return self._prepared[0].values

    @property
    def deformed(self) -> np.ndarray:
        """The deformed image's values (:attr:`dic.image.Prepared.values`)."""
        return self._prepared[1].values

    @property
    def maps(self) -> tuple[uq.ImageMaps, uq.ImageMaps]:
        """Noise level and residual maps of the reference and the deformed image (:func:`dic.uniqueness.maps`)."""
        if self._maps is None:
            self._maps = (uq.maps(self._prepared[0]), uq.maps(self._prepared[1]))
        return self._maps

    @property
    def noise_ratio(self) -> float:
        """``1 + (nu_def / nu_ref)^2``, ``nu`` an image's noise over its contrast: the expected residual of a
        correct match relative to the reference's share (2 when the reference has no measurable noise)."""
        nu_ref, nu_def = (m.noise / m.contrast if m.contrast > 0 else 0.0 for m in self.maps)
        return 1.0 + (nu_def / nu_ref) ** 2 if nu_ref > 0 else 2.0

    def _memo(self, name: str, compute, *key, freeze: bool = True):
        """``compute()``, or its value from an earlier call with the same reference, mask and ``key``
        (:data:`_REFERENCE_MEMO`); its arrays made read-only unless ``freeze`` is False (then no caller may
        write them, except to add to a value that is a cache itself: :meth:`self_similarity`'s dict). A hit
        becomes the newest entry: what every frame asks for is not dropped for one-off entries."""
        memo = _REFERENCE_MEMO.setdefault(self._prepared[0], {})
        k = (name, _digest(*key))
        hit = memo.get(k)
        if hit is not None and hit[0] is self._mask:
            memo[k] = memo.pop(k)
            return hit[1]
        value = compute()
        parts = value if isinstance(value, tuple) else (value, *getattr(value, "__dict__", {}).values())
        for a in parts if freeze else ():  # shared from now on: read-only
            if isinstance(a, np.ndarray):
                a.flags.writeable = False
        if len(memo) >= _MEMO_ENTRIES:
            del memo[next(iter(memo))]
        memo[k] = (self._mask, value)
        return value

    def texture(self, centers: np.ndarray, half: int) -> uq.Texture:
        """Texture measures of the reference subsets of half-width ``half`` at ``centers`` (memoised with the
        reference: they depend on it alone)."""
        return self._memo("texture", lambda: uq.texture(self.images, self.maps[0], centers, half, self.grad_gain),
                          np.asarray(centers, dtype=np.int64), int(half))

    def texture_growth(self, centers: np.ndarray) -> uq.TextureGrowth:
        """Texture measures of the reference subsets at ``centers`` grown side by side."""
        return uq.TextureGrowth(self.images, self.maps[0], centers, self.grad_gain)

    def texture_ladder(self, centers: np.ndarray, halves: np.ndarray) -> uq.TextureLadder:
        """Texture measures of the reference subsets at ``centers`` at each half-width of ``halves``, on demand
        (memoised with the reference: a steady frame asks for the same points' sides as the last one)."""
        return self._memo("ladder", lambda: uq.TextureLadder(self.images, self.maps[0], centers, halves,
                                                             self.grad_gain),
                          np.asarray(centers, dtype=np.int64), np.asarray(halves, dtype=np.int64), freeze=False)

    def decisive(self, t: uq.Texture, half) -> np.ndarray:
        """Whether the subsets of :class:`Texture` ``t`` (half sides ``half``: one for all, or one per subset)
        tell a correct match from a false one by themselves."""
        s = self.s
        return uq.decisive(
            t,
            reach=uq.reach(s.search_radius, half),
            min_zncc=s.min_zncc,
            max_residual=s.max_residual,
            noise_ratio=self.noise_ratio,
        )

    def residual_ok(self, t: uq.Texture, centers, p_px, zncc, half: int) -> np.ndarray:
        """Whether each match's residual is what a correct match leaves (within ``max_residual``): the
        screen of :func:`dic.uniqueness.screen`, then the exact ratio where it cannot tell."""
        mr, md = self.maps
        verdict = uq.screen(t, zncc, centers, p_px, p_px.shape[1], mr, md, self.s.max_residual)
        ok = verdict > 0
        exact = np.flatnonzero(verdict == 0)
        if len(exact):
            chi = self.residual_ratio(t.take(exact), centers[exact], p_px[exact], half)
            ok[exact] = chi <= self.s.max_residual
        return ok

    def residual_ratio(self, t: uq.Texture, centers, p_px, half: int) -> np.ndarray:
        """Each match's residual over what a correct match leaves (:func:`dic.uniqueness.residual_ratio`)."""
        mr, md = self.maps
        res = match_residual(
            self.images.ref_f,
            self.images.ref_valid,
            mr.residual,
            mr.clipped,
            self.images.def_coef,
            md.residual,
            md.clipped_reach,
            np.ascontiguousarray(centers, dtype=np.int64),
            np.ascontiguousarray(p_px * _scale(p_px.shape[1], half)),
            int(half),
            self.s.order,
        )
        return uq.residual_ratio(t, res)

    def self_similarity(self, centers: np.ndarray, half: int, exclude: np.ndarray) -> np.ndarray:
        """ZNCC of each reference subset at the best other place of the reference within the search radius
        (at least 4 px), outside ``exclude`` px of its own place (NaN where there is none); memoised with the
        reference point by point: the repeat test asks, frame after frame, for sets of points that differ
        (which probes flag a repeat depends on the deformed image's noise), and only the points it has not
        seen are searched (the search of a point does not depend on the others in its batch)."""
        s = self.s
        radius = max(s.search_radius, 4)
        known = self._memo("self_similarity", dict, int(half), radius, freeze=False)  # (x, y, exclude) -> ZNCC
        c = np.asarray(centers, dtype=np.int64)
        ex = np.asarray(exclude, dtype=np.float64)
        keys = list(zip(c[:, 0].tolist(), c[:, 1].tolist(), ex.tolist(), strict=True))
        missing = [i for i, key in enumerate(keys) if key not in known]
        if missing:
            m = np.asarray(missing, dtype=np.int64)
            z = integer_search(self.ref, self.ref, c[m], np.zeros((len(m), 2)), half=half, radius=radius,
                               ref_valid=self.ref_valid_bool, threads=s.threads, exclude=ex[m])[1]
            known.update(zip((keys[i] for i in missing), z.tolist(), strict=True))
        return np.array([known[key] for key in keys], dtype=np.float64)

    def refine_unclipped(self, centers: np.ndarray, p_px: np.ndarray):
        """IC-GN from converged warps ``p_px`` with the reference pixels that these warps carry onto clipped
        (saturated) deformed pixels left out, on the CPU (a few points whose match saturation pulled off)."""
        reach = self.maps[1].clipped_reach
        if reach.size == 1:
            return None
        s = self.s
        c = np.ascontiguousarray(centers, dtype=np.int64)
        valid = without_clipped(self.images.ref_valid, reach, c, np.ascontiguousarray(p_px * _scale(s.n_params, s.half)),
                                s.half)
        return self.refine(c, p_px, ref_valid=valid)

    def setup(self, centers: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """The reference side of the IC-GN at ``centers`` with the problem's settings
        (:func:`dic.kernels.icgn.icgn_setup`), memoised with the reference: a sequence's every frame
        refines the same subsets of one reference, and their set-up (subset mean, Hessian and its inverse)
        is 10-20 % of the kernel's work (3 us a point on bench_speed's grid, 8 us at 2400 dpi, where it is
        the first pass to read each subset's reference arrays from memory). None on the GPU (its kernel
        sets each point up itself)."""
        if self.backend == "cuda":
            return None
        o = kernel_options(self.s)
        c = np.ascontiguousarray(centers, dtype=np.int64)
        # left writeable (no caller writes them): the kernel is compiled again for read-only arrays, and the
        # retries pass writeable copies of some rows
        return self._memo("setup", lambda: icgn_setup(self.images, c, o, self.s.n_params),
                          c, o.half, o.min_valid, o.max_condition, self.s.n_params, freeze=False)

    def refine(self, centers: np.ndarray, p_px: np.ndarray, s: Settings | None = None, *, ref_valid=None,
               setup: tuple[np.ndarray, np.ndarray] | None = None):
        """IC-GN from ``p_px`` (pixel units) at ``centers``; ``s`` overrides the settings (another subset),
        ``ref_valid`` the reference's valid pixels (then on the CPU); ``setup``: the points' rows of
        :meth:`setup` (the problem's settings, CPU), which the kernel then does not compute again."""
        s = self.s if s is None else s
        scale = _scale(s.n_params, s.half)
        p0 = np.ascontiguousarray(p_px * scale)
        centers = np.ascontiguousarray(centers, dtype=np.int64)
        if ref_valid is not None:
            p, status, zncc, iters = icgn(self.images._replace(ref_valid=ref_valid), centers, p0, kernel_options(s))
        elif setup is not None:
            if s is not self.s or len(setup[0]) != len(centers) or len(setup[1]) != len(centers):
                # the kernel reads row i for point i, unchecked: a mismatch is a bug, stopped here
                raise ValueError(f"a set-up of {len(setup[0])} points made with the problem's settings was passed "
                                 f"for {len(centers)} points{'' if s is self.s else ' with other settings'}")
            p, status, zncc, iters = icgn_prepared(self.images, centers, p0, kernel_options(s), *setup)
        elif self.backend == "cuda":
            if self._device is None:
                self._device = gpu.device_images(*self._prepared, self.images.ref_valid)
            p, status, zncc, iters = gpu.icgn(self._device, centers, p0, kernel_options(s))
        else:
            p, status, zncc, iters = icgn(self.images, centers, p0, kernel_options(s))
        return p / scale, status, zncc, iters

    def feature_start(self, centers: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self._matches is None:
            # .values: the integers of an 8-bit scan as they are (match_features converts what it reads;
            # .data would make and keep each image's float64 copy)
            self._matches = match_features(self._prepared[0].values, self._prepared[1].values,
                                           mask=self.ref_valid_bool)
        src, dst = self._matches
        init, ok = affine_starts(centers.astype(np.float64), src, dst, radius=max(4.0 * self.s.subset, 100.0))
        return _init_params(init, len(centers), self.s.n_params), ok

    def fft_start(self, centers: np.ndarray, p_px: np.ndarray) -> np.ndarray:
        vi = 3 if self.s.n_params == 6 else 6
        starts = np.column_stack([p_px[:, 0], p_px[:, vi]])
        disp, _ = integer_search(
            self.ref,
            self.deformed,
            centers,
            starts,
            half=self.s.half,
            radius=self.s.search_radius,
            ref_valid=self.ref_valid_bool,
            threads=self.s.threads,
        )
        q = p_px.copy()  # where the search finds no peak, the refinement starts from the guess itself
        ok = np.isfinite(disp).all(1)
        q[ok, 0], q[ok, vi] = disp[ok, 0], disp[ok, 1]
        return q, ok


#: statuses that no other start can change
_UNMEASURABLE = [
    int(Status.TOO_FEW_VALID),
    int(Status.ILL_CONDITIONED),
    int(Status.NAN_INPUT),
    int(Status.ONE_SIDED),
]

#: when every attempt at a point fails, the status of the most telling failure is kept
_FAILURE_RANK = np.zeros(16, dtype=np.int8)
for _rank, _st in enumerate(
    [
        Status.NOT_COMPUTED,
        Status.DIVERGED,
        Status.MAX_ITERATIONS,
        Status.LOW_ZNCC,
        Status.HIGH_RESIDUAL,
        Status.AMBIGUOUS,
        Status.OUT_OF_BOUNDS,
        Status.NAN_INPUT,
        Status.TOO_FEW_VALID,
        Status.ILL_CONDITIONED,
        Status.ONE_SIDED,
        Status.REPEATED,
    ]
):
    _FAILURE_RANK[int(_st)] = _rank


def _better(new_status, new_zncc, old_status, old_zncc) -> np.ndarray:
    """Where a retry's outcome should replace the previous one: a convergence beats a failure, a
    better-correlated convergence beats a convergence, a more telling failure beats a failure."""
    conv_new = new_status == Status.CONVERGED
    conv_old = old_status == Status.CONVERGED
    fail_rank = _FAILURE_RANK[new_status] > _FAILURE_RANK[old_status]
    return (
        (conv_new & ~conv_old)
        | (conv_new & conv_old & (new_zncc > old_zncc))
        | (~conv_new & ~conv_old & fail_rank)
    )


def correlate(
    reference: np.ndarray,
    deformed: np.ndarray,
    points,
    *,
    settings: Settings | None = None,
    mask: np.ndarray | None = None,
    init=None,
) -> Result:
    """Measure displacement and displacement gradient at ``points`` between two images.

    Parameters
    ----------
    reference, deformed : ndarray of shape (rows, cols)
        Grey images (uint8, uint16 or float); non-finite pixels are treated as missing.
    points : array_like of shape (N, 2)
        Reference points ``(x, y)`` in pixels, inside the image. Subsets are centred on the nearest pixel
        and the warp is evaluated at the exact point.
    settings : Settings, optional
        Correlation options (default ``Settings()``).
    mask : ndarray of shape (rows, cols), bool, optional
        True where reference pixels belong to the material; others drop out of every subset.
    init : array_like or Result, optional
        Starting warp per point: ``(N, 2)`` displacements ``(u, v)``, ``(N, 6)`` rows
        ``(u, v, du/dx, du/dy, dv/dx, dv/dy)``, or a previous :class:`Result`. Points whose refinement
        from ``init`` fails are retried from a neighbour and from an FFT search around ``init``.

    Returns
    -------
    Result

    Notes
    -----
    The first call compiles the kernels (cached on disk by numba); later calls in any process start fast.

    References
    ----------
    B. Pan, K. Li, W. Tong, Exp. Mech. 53 (2013) 1277, doi:10.1007/s11340-013-9717-6 (IC-GN, ZNSSD).
    """
    s = settings if settings is not None else Settings()
    if not isinstance(s, Settings):
        raise TypeError(f"settings must be a dic.Settings, got {type(s).__name__}")
    gpu.resolve_backend(s.backend)  # a GPU asked for and missing: say so before any work
    reference = check_image("reference", reference)
    deformed = check_image("deformed", deformed)
    if deformed.shape != reference.shape:
        raise ValueError(
            f"deformed has shape {deformed.shape}, reference has {reference.shape}: they must match"
        )
    t0 = time.perf_counter()
    ref_p, def_p = Prepared(reference, s.order), Prepared(deformed, s.order)
    t_prep = time.perf_counter() - t0
    result = correlate_prepared(ref_p, def_p, points, settings=s, mask=mask, init=init)
    result.timings["prefilter"] = t_prep
    result.timings["total"] += t_prep
    return result


def correlate_prepared(
    reference: Prepared,
    deformed: Prepared,
    points,
    *,
    settings: Settings,
    mask: np.ndarray | None = None,
    init=None,
    offset=(0.0, 0.0),
) -> Result:
    """:func:`correlate` on images already prepared (:class:`dic.image.Prepared`), as sequences do.

    The two images may be windows of different sizes cut from larger frames: ``offset = (dx, dy)`` is the
    deformed window's origin minus the reference window's (frame coordinates of pixel ``[0, 0]``).
    ``points`` are in reference-window pixels; ``init`` and the returned displacements are in frame
    terms (``x_deformed - X`` in frame coordinates).
    """
    s = settings
    if reference.order != s.order or deformed.order != s.order:
        raise ValueError("prepared images were made for another interpolation order than settings'")
    pts = _check_points(points, reference.shape)
    off = np.asarray(offset, dtype=np.float64)
    if mask is not None:
        mask = np.asarray(mask)
        if mask.dtype != bool:
            raise TypeError(f"mask must be a boolean array, got dtype {mask.dtype}")
        if mask.shape != reference.shape:
            raise ValueError(f"mask has shape {mask.shape}, reference has {reference.shape}: they must match")
    p_start = None if init is None else _init_params(init, len(pts), s.n_params)
    vi = 3 if s.n_params == 6 else 6
    if p_start is not None and off.any():
        p_start[:, 0] -= off[0]
        p_start[:, vi] -= off[1]
    backend = gpu.resolve_backend(s.backend)
    previous_threads = numba.get_num_threads()
    if s.threads is not None:
        numba.set_num_threads(min(s.threads, numba.config.NUMBA_NUM_THREADS))
    try:
        r = _run(_Problem(reference, deformed, mask, s, backend), pts, s, p_start, keep_setup=True)
    finally:
        numba.set_num_threads(previous_threads)
    if off.any():
        params = r.params.copy()
        params[:, 0] += off[0]
        params[:, vi] += off[1]
        r = replace(r, u=r.u + off[0], v=r.v + off[1], params=params)
    return r


def _run(prob: _Problem, pts, s: Settings, p_start, shift: bool = True, report_at=None,
         keep_setup: bool = False) -> Result:
    """Correlate the subsets about ``pts`` (the strategy in :func:`correlate`); ``report_at`` (default
    ``pts``): where each point's displacement will be reported, where the verification compares warps
    (:func:`_shifted` measures a point with a subset shifted off it); a subset more than half a pixel from
    its point is never decisive. ``keep_setup``: the points' IC-GN set-up is kept with the reference
    (:meth:`_Problem.setup`; for the points a sequence asks for frame after frame, not one-off ones)."""
    at = (pts if report_at is None else report_at)  # minus the centres below: the checks' offsets
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    n, nparam = len(pts), s.n_params
    centers = np.rint(pts).astype(np.int64)
    offsets = at - centers
    p = np.zeros((n, nparam))
    status = np.full(n, int(Status.NOT_COMPUTED), dtype=np.int8)
    zncc = np.full(n, np.nan)
    iters = np.zeros(n, dtype=np.int32)
    timings["fft"] = 0.0
    timings["icgn"] = 0.0
    timings["residual"] = 0.0
    timings["verify"] = 0.0
    t = time.perf_counter()
    prob.maps  # noqa: B018 - the noise and residual maps of both images, made here to be timed
    timings["maps"] = time.perf_counter() - t
    t = time.perf_counter()
    tex = prob.texture(centers, s.half)
    min_valid = kernel_options(s).min_valid
    # a subset vouches for its own centre; a point reported farther from it than the half pixel of rounding
    # (a subset shifted off its point, :func:`_shifted`) gets the warp carried there, whose gradient (and
    # quadratic terms) multiply their errors by the distance: a larger subset must confirm it at the point
    # (fuzz seed 100765: a decisive quadratic subset 8 px off carried its warp back 1.93 px off)
    decisive = prob.decisive(tex, s.half) & np.all(np.abs(offsets) <= 0.5, axis=1)
    # texture concentrated on one side: the point is measured only where a larger subset about it has its
    # texture spread (it is then verified there, like a subset too small to be decisive), else ONE_SIDED,
    # decided from the reference before any correlation; subsets with too few valid pixels or no texture
    # are left to the kernel, which says which
    one_sided = (tex.valid >= min_valid) & (tex.leverage > s.max_leverage)
    verify_leverage = np.full(n, s.max_leverage)
    sizes = _Sizes(prob, s, centers)
    if one_sided.any():
        k = np.flatnonzero(one_sided)
        verify_leverage[k] = uq.spread_leverage(s.max_leverage)
        one_sided[k] = sizes(k, verify_leverage[k]) == 0
        decisive[k] = False
    timings["texture"] = time.perf_counter() - t
    t = time.perf_counter()
    measurable = (tex.valid >= min_valid) & ~one_sided
    repeated = np.zeros(n, dtype=bool)
    if measurable.any():
        idx = np.flatnonzero(measurable)
        repeated[idx] = _repeated(prob, s, pts[idx], centers[idx], tex.take(idx), decisive[idx],
                                  lambda j: sizes(idx[j], s.max_leverage))
    timings["repeats"] = time.perf_counter() - t

    t = time.perf_counter()
    setup = prob.setup(centers) if keep_setup and s is prob.s else None
    timings["icgn"] += time.perf_counter() - t

    def refine(idx, p_try):
        t = time.perf_counter()
        m = len(idx)
        pn = np.full((m, nparam), np.nan)
        sn = np.full(m, int(Status.ONE_SIDED), dtype=np.int8)
        zn = np.full(m, np.nan)
        itn = np.zeros(m, dtype=np.int32)
        go = ~one_sided[idx]
        if go.any():
            ii = idx[go]
            su = setup
            if su is not None and not (len(ii) == n and np.array_equal(ii, np.arange(n))):
                su = (su[0][ii], su[1][ii])
            pn[go], sn[go], zn[go], itn[go] = prob.refine(centers[ii], p_try[go], setup=su)
        timings["icgn"] += time.perf_counter() - t
        # a texture that repeats: said once the kernel has had its say (a 1-D texture is ill-conditioned)
        sn[(sn == Status.CONVERGED) & repeated[idx]] = int(Status.REPEATED)
        # a subset the texture measures found too few valid pixels in went untested (one-sided texture,
        # repeats): the kernel's exact count may pass where the sampled one did not (a mask's edge at the
        # threshold), and such a match is not vouched for (fuzz seed 205400: 4.45 px off, leverage inf)
        sn[(sn == Status.CONVERGED) & ~measurable[idx]] = int(Status.TOO_FEW_VALID)
        _check(prob, s, idx, centers, pn, sn, zn, tex, decisive, verify_leverage, timings, sizes, offsets)
        return pn, sn, zn, itn

    def fft(idx, p_around):
        t = time.perf_counter()
        r = prob.fft_start(centers[idx], p_around)
        timings["fft"] += time.perf_counter() - t
        return r

    def features(idx):
        t = time.perf_counter()
        r = prob.feature_start(centers[idx])
        timings["features"] = timings.get("features", 0.0) + time.perf_counter() - t
        return r

    def accept(idx, res, only_better=True):
        pn, sn, zn, itn = res
        take = _better(sn, zn, status[idx], zncc[idx]) if only_better else np.ones(len(idx), bool)
        k = idx[take]
        p[k], status[k], zncc[k], iters[k] = pn[take], sn[take], zn[take], itn[take]

    # --- 1. starts
    if p_start is not None:
        first = np.arange(n)
        accept(first, refine(first, p_start), only_better=False)
    else:
        spacing = 2 * s.subset if s.seed_spacing is None else s.seed_spacing
        seeds = _seed_indices(pts, spacing)
        if s.feature_start == "always":
            q, _ = features(seeds)
        else:
            q, _ = fft(seeds, np.zeros((len(seeds), nparam)))
        # seeds without a start are refined too, so that the kernel says why they cannot be measured
        accept(seeds, refine(seeds, q), only_better=False)
        if s.feature_start == "auto":
            tried = ~np.isin(status[seeds], [*_UNMEASURABLE, int(Status.REPEATED)])
            conv = status[seeds] == Status.CONVERGED
            if tried.any() and conv[tried].mean() < 0.5:
                log.info(
                    "FFT start failed on most seeds (%d of %d converged): trying feature matching",
                    int(conv.sum()),
                    int(tried.sum()),
                )
                q, ok = features(seeds)
                if ok.any():
                    accept(seeds[ok], refine(seeds[ok], q[ok]))
        rest = np.setdiff1d(np.arange(n), seeds, assume_unique=True)
        _from_neighbours(rest, pts, centers, p, status, refine, accept)
    # --- 2. retries of points whose correlation failed
    retry = np.flatnonzero(np.isin(status, [int(x) for x in RETRYABLE]))
    if len(retry):
        _from_neighbours(retry, pts, centers, p, status, refine, accept)
        retry = np.flatnonzero(np.isin(status, [int(x) for x in RETRYABLE]))
    if len(retry):
        around = p_start[retry] if p_start is not None else np.zeros((len(retry), nparam))
        q, ok = fft(retry, around)
        # also refine points never computed, so that the kernel says why they fail
        again = ok | (status[retry] == Status.NOT_COMPUTED)
        if again.any():
            accept(retry[again], refine(retry[again], q[again]))
    # --- 3. points whose warped subset leaves the deformed image: the same subset shifted inward
    if shift:
        _shifted(prob, s, pts, centers, p, status, zncc, iters, timings)
    timings["total"] = time.perf_counter() - t0
    return _assemble(pts, centers, p, status, zncc, iters, s, timings)


def _check(prob: _Problem, s: Settings, idx, centers, pn, sn, zn, tex, decisive, verify_leverage, timings,
           sizes: _Sizes, offsets) -> None:
    """Demote converged points (in place) that fail the residual test or, where their subset is not
    decisive, the verification by a larger subset whose leverage is within ``verify_leverage`` (per
    point) (:mod:`dic.uniqueness`); ``sizes``: the call's :class:`_Sizes`; ``offsets``: each point's
    position minus its subset's centre (all the call's points), where the verification compares the two
    warps."""
    t = time.perf_counter()
    conv = np.flatnonzero(sn == Status.CONVERGED)
    if len(conv):
        k = idx[conv]
        high = ~prob.residual_ok(tex.take(k), centers[k], pn[conv], zn[conv], s.half)
        if high.any():
            # a match that saturated pixels pulled off: refined again without them, from where it is
            bad = conv[high]
            again = prob.refine_unclipped(centers[idx[bad]], pn[bad])
            if again is not None:
                pa, sa, za, ia = again
                ok = sa == Status.CONVERGED
                if ok.any():
                    kk = idx[bad[ok]]
                    ok[ok] = prob.residual_ok(tex.take(kk), centers[kk], pa[ok], za[ok], s.half)
                pn[bad[ok]], zn[bad[ok]] = pa[ok], za[ok]
                high[np.flatnonzero(high)[ok]] = False
        sn[conv[high]] = int(Status.HIGH_RESIDUAL)
        conv = conv[~high]
    timings["residual"] += time.perf_counter() - t
    todo = conv[~decisive[idx[conv]]]
    if len(todo):
        t = time.perf_counter()
        k = idx[todo]
        ok, _, _ = _verify(prob, s, centers[k], pn[todo], zn[todo], tex.take(k), verify_leverage[k],
                           sizes(k, verify_leverage[k]), offsets[k])
        sn[todo[~ok]] = int(Status.AMBIGUOUS)
        timings["verify"] += time.perf_counter() - t


def _fits(prob: _Problem, s: Settings, t: uq.Texture, max_leverage) -> np.ndarray:
    """Whether subsets of texture ``t`` (sides ``2 t.half + 1``, one for all or one per subset) can verify a
    point: the valid pixels the kernel needs, a leverage within ``max_leverage`` and decisive by themselves."""
    half = np.asarray(t.half)
    min_valid = min_valid_pixels(s, 2 * half + 1)
    return (t.valid >= min_valid) & (t.leverage <= max_leverage) & prob.decisive(t, half)


#: verification sides tried for all pending points one by one (most points are decided by the first); the
#: points still pending get every larger side at once (one derivation of all their measures, not one per side)
EAGER_SIDES = 2


def _verification_sides(s: Settings) -> np.ndarray:
    """The verification subset sides tried, smallest first: steps of 4 px above ``s.subset``, up to
    ``VERIFY_GROWTH`` times it."""
    return np.arange(s.subset + 4, uq.VERIFY_GROWTH * s.subset + 1, 4)


def _verification_sizes(prob: _Problem, s: Settings, ladder: uq.TextureLadder, idx, max_leverage=None) -> np.ndarray:
    """The smallest decisive subset side about each centre ``idx`` of ``ladder`` (its textures at the
    :func:`_verification_sides`) that is larger than ``s.subset`` and has the valid pixels it needs and a
    leverage within ``max_leverage`` (per point or one for all; ``s.max_leverage`` by default); 0 where there
    is none."""
    idx = np.asarray(idx, dtype=np.int64)
    limit = np.broadcast_to(np.asarray(s.max_leverage if max_leverage is None else max_leverage, float), len(idx))
    size = np.zeros(len(idx), dtype=np.int64)
    pending = np.arange(len(idx))
    sides = _verification_sides(s)
    for k, side in enumerate(sides[:EAGER_SIDES]):
        if not len(pending):
            return size
        fit = _fits(prob, s, ladder.texture(k, idx[pending]), limit[pending])
        size[pending[fit]] = side
        pending = pending[~fit]
    rest = sides[EAGER_SIDES:]
    if len(pending) and len(rest):
        t = ladder.textures(range(EAGER_SIDES, len(sides)), idx[pending])
        fit = _fits(prob, s, t, np.tile(limit[pending], len(rest)))
        fit = fit.reshape(len(rest), len(pending))
        found = fit.any(axis=0)
        size[pending[found]] = rest[np.argmax(fit[:, found], axis=0)]
    return size


class _Sizes:
    """:func:`_verification_sizes` of one call's points (``centers``), each computed once per leverage
    limit: the ONE_SIDED decision, the repeat test and the verification ask for the same points."""

    def __init__(self, prob: _Problem, s: Settings, centers: np.ndarray):
        self._args = (prob, s, centers)
        self._known: dict[float, np.ndarray] = {}  # limit -> size per point, -1 where not yet computed
        self._ladder = None

    @property
    def ladder(self) -> uq.TextureLadder:
        """The reference's textures about these centres at the verification sides, kept with the reference
        (a steady frame asks for the same points' sides as the last one: their sums are not made again)."""
        if self._ladder is None:
            prob, s, centers = self._args
            self._ladder = prob.texture_ladder(centers, _verification_sides(s) // 2)
        return self._ladder

    def __call__(self, idx: np.ndarray, limit) -> np.ndarray:
        """Sizes of the points ``idx`` for the leverage ``limit`` (one for all, or per point)."""
        prob, s, centers = self._args
        idx = np.asarray(idx, dtype=np.int64)
        limit = np.broadcast_to(np.asarray(limit, dtype=np.float64), idx.shape)
        out = np.empty(len(idx), dtype=np.int64)
        for lim in np.unique(limit):
            sel = np.flatnonzero(limit == lim)
            known = self._known.setdefault(float(lim), np.full(len(centers), -1, dtype=np.int64))
            todo = np.unique(idx[sel][known[idx[sel]] < 0])
            if len(todo):
                known[todo] = _verification_sizes(prob, s, self.ladder, todo, float(lim))
            out[sel] = known[idx[sel]]
        return out


#: spacing of the probes of the repeated-texture test, in subset sides
REPEAT_PROBES = 5


def _repeated(prob: _Problem, s: Settings, pts, centers, tex: uq.Texture, decisive, sizes) -> np.ndarray:
    """Points whose texture repeats within the search region (:func:`_repeats`): tested on a coarse grid
    of probe points (``REPEAT_PROBES`` subsets apart: a repeating texture covers a region, and each probe
    costs an FFT), then point by point around the probes where it does. ``sizes(j)``: the verification
    sizes of points ``j`` (:class:`_Sizes`)."""
    spacing = REPEAT_PROBES * s.subset
    probes = _seed_indices(pts, spacing)
    flagged = _repeats(prob, s, centers[probes], tex.take(probes), decisive[probes],
                       lambda j: sizes(probes[j]))
    out = np.zeros(len(pts), dtype=bool)
    if not flagged.any():
        return out
    dist, _ = cKDTree(pts[probes[flagged]]).query(pts, distance_upper_bound=1.5 * spacing)
    near = np.flatnonzero(np.isfinite(dist))
    out[near] = _repeats(prob, s, centers[near], tex.take(near), decisive[near],
                         lambda j: sizes(near[j]))
    return out


def _repeats(prob: _Problem, s: Settings, centers, tex: uq.Texture, decisive, sizes) -> np.ndarray:
    """Whether each subset -- at its decisive scale: its own side, or its verification side -- matches
    its own reference image elsewhere within the search region (outside the main correlation peak) well
    enough that such a place would pass as a match (:func:`dic.uniqueness.look_alike`)."""
    size = np.where(decisive, s.subset, 0)
    if not decisive.all():
        j = np.flatnonzero(~decisive)
        size[j] = sizes(j)
    out = np.zeros(len(centers), dtype=bool)
    for side in np.unique(size[size > 0]):
        sel = np.flatnonzero(size == side)
        half = int(side) // 2
        t = tex.take(sel) if side == s.subset else prob.texture(centers[sel], half)
        z2 = prob.self_similarity(centers[sel], half, uq.main_lobe(t.length))
        out[sel] = uq.look_alike(t, z2, min_zncc=s.min_zncc, max_residual=s.max_residual,
                                 noise_ratio=prob.noise_ratio)
    return out


def _verify(prob: _Problem, s: Settings, centers, p_px, zncc, tex: uq.Texture, max_leverage, size, at):
    """Whether a larger, decisive subset about each point, started from its converged warp ``p_px``,
    converges, passes the texture and residual tests itself, and agrees with ``p_px`` at the point
    within ``AGREE`` standard deviations of their difference (clipped to ``AGREE_FLOOR``..``AGREE_MAX``
    px); also the gap (px) and that deviation. ``size``: the points' :func:`_verification_sizes`; ``at``:
    ``(N, 2)`` offsets of the points from their ``centers``, where the two warps are
    compared: a point is reported there, and a match whose gradient is wrong can agree at the centre and
    be a pixel off at the point (an inward-shifted verification, far from the point, does not tie the
    gradient down).

    The larger subset is centred on the point; where its warped image leaves the deformed image (a point
    near the deformed image's edge under a large stretch, whose own subset still fits), it is shifted
    inward (:func:`_inward`), still holding the point, and its warp is carried back to the point."""
    n = len(centers)
    at = np.asarray(at, dtype=np.float64)
    ok = np.zeros(n, dtype=bool)
    gap = np.full(n, np.nan)
    sigma = np.full(n, np.nan)
    sigma_own = uq.displacement_sigma(tex, zncc, s.n_params)
    left = np.zeros(n, dtype=bool)
    for side in np.unique(size[size > 0]):
        sel = np.flatnonzero(size == side)
        ok[sel], gap[sel], sigma[sel], st = _agree(prob, s, int(side), centers[sel], p_px[sel], sigma_own[sel],
                                                   np.zeros((len(sel), 2), np.int64), at[sel])
        left[sel] = st == Status.OUT_OF_BOUNDS
    k = np.flatnonzero(left)
    if len(k):
        d, fits = _inward(prob, s, centers[k], p_px[k], size[k], max_leverage[k])
        k, d = k[fits], d[fits]
        for side in np.unique(size[k]):
            sel = k[size[k] == side]
            dd = d[size[k] == side]
            ok[sel], gap[sel], sigma[sel], _ = _agree(prob, s, int(side), centers[sel], p_px[sel], sigma_own[sel], dd,
                                                      at[sel])
    return ok, gap, sigma


def _agree(prob: _Problem, s: Settings, side: int, centers, p_px, sigma_own, d, at):
    """Refine the ``side`` px subsets centred at ``centers + d`` from the warps ``p_px`` (about
    ``centers``) and compare them with ``p_px`` at ``centers + at`` (the points):
    (agrees, gap px, deviation px, the larger subsets' statuses)."""
    vi = 3 if s.n_params == 6 else 6
    sv = replace(s, subset=side)
    c = centers + d
    pv, st, zv, _ = prob.refine(c, _move_params(p_px, d.astype(np.float64)), sv)
    t = prob.texture(c, sv.half)
    conv = np.flatnonzero(st == Status.CONVERGED)
    fits = np.zeros(len(c), dtype=bool)
    fits[conv] = prob.residual_ok(t.take(conv), c[conv], pv[conv], zv[conv], sv.half)
    back = _move_params(pv, at - d.astype(np.float64))  # the larger subset's warp at the point
    own = _move_params(p_px, at)
    gap = np.hypot(back[:, 0] - own[:, 0], back[:, vi] - own[:, vi])
    # the larger subset's deviation at its own centre: at the point (off-centre) it is larger, so this errs
    # on the strict side. An own deviation that cannot be estimated (inf: a one-sided texture's leverage, or a
    # residual of exactly 0 on a saturated two-level texture) would make any gap agree (fuzz seeds 201070,
    # 205953: 1.02 and 1.20 px off); it counts as 0, so that the point's value must agree with the larger
    # subset's within the larger subset's own deviation, and one whose larger subset has none is not confirmed
    sigma_large = uq.displacement_sigma(t, zv, s.n_params)
    sigma = np.hypot(np.where(np.isfinite(sigma_own), sigma_own, 0.0), sigma_large)
    ok = fits & np.isfinite(sigma) & (gap <= np.clip(uq.AGREE * sigma, uq.AGREE_FLOOR, uq.AGREE_MAX))
    return ok, gap, sigma, st


#: the shift directions tried for subsets whose warped image leaves the deformed image
_DIRECTIONS = ((1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1))


def _clearance(prob: _Problem, s: Settings, centers, p_px, half, d) -> np.ndarray:
    """Least distance (px) between the deformed image's border and the warped image of the subsets of
    half-width ``half`` (one, or per point) centred at ``centers + d``, under the warps ``p_px`` (about
    ``centers``), the interpolation's reach kept clear: negative where that image leaves the deformed one."""
    vi = 3 if s.n_params == 6 else 6
    rows, cols = prob._prepared[1].shape
    reach = s.order // 2 + 1  # interpolation support beyond a sample
    ux, uy, vx, vy = p_px[:, 1], p_px[:, 2], p_px[:, vi + 1], p_px[:, vi + 2]
    hx = half * (np.abs(1.0 + ux) + np.abs(uy)) + reach
    hy = half * (np.abs(vx) + np.abs(1.0 + vy)) + reach
    xd = centers[:, 0] + d[:, 0] + p_px[:, 0] + ux * d[:, 0] + uy * d[:, 1]
    yd = centers[:, 1] + d[:, 1] + p_px[:, vi] + vx * d[:, 0] + vy * d[:, 1]
    return np.minimum.reduce([xd - hx, cols - 1 - xd - hx, yd - hy, rows - 1 - yd - hy])


def _inward(prob: _Problem, s: Settings, centers, p_px, size, max_leverage):
    """For verification subsets of sides ``size`` about ``centers`` whose warped image leaves the deformed
    image: the offset (px, integer) of a subset of the same side shifted along x, y or both whose warped
    image lies farthest inside the deformed image, and whether it fits there (inside, with the valid
    pixels, the leverage and the decisiveness the centred one had to have). The shift is ``(side -
    subset) / 2``, so that the larger subset still holds the point's own subset, or where that is not
    enough twice that (the point then lies ``subset / 2 - (side - subset) / 2`` px or more inside it)."""
    n = len(centers)
    m = (size - s.subset) // 2
    best = np.full(n, -np.inf)
    offset = np.zeros((n, 2), dtype=np.int64)
    for k in (1, 2):
        todo = best < 0  # the smaller shift where it fits
        for sx, sy in _DIRECTIONS:
            d = np.column_stack([sx * k * m, sy * k * m])
            clear = _clearance(prob, s, centers, p_px, size // 2, d)
            take = todo & (clear > best)
            best[take] = clear[take]
            offset[take] = d[take]
    fits = best >= 0
    for side in np.unique(size[fits]):
        sel = np.flatnonzero(fits & (size == side))
        sv = replace(s, subset=int(side))
        fits[sel] = _fits(prob, sv, prob.texture(centers[sel] + offset[sel], sv.half), max_leverage[sel])
    return offset, fits


def _shifted(prob: _Problem, s: Settings, pts, centers, p, status, zncc, iters, timings) -> None:
    """Measure (in place) the points whose warped subset left the deformed image (``OUT_OF_BOUNDS``: near
    its edge, under a stretch or a motion towards it) with a subset of the same side shifted inward along
    x, y or both, by the fewest pixels that bring its warped image inside, less than the half-width (the
    point stays inside the subset), started from the nearest converged point's warp.
    Each shifted subset goes through every test a subset does (:func:`_run`, texture, repeats, residual,
    verification, which it always needs: it is compared with a larger subset's warp at the point, not at its
    centre); its warp is carried back to the point, whose status becomes ``CONVERGED`` only if the
    shifted subset's is. The displacement at the point is then the shifted subset's affine (or quadratic)
    warp evaluated off its centre, with a variance up to ``1 + 3 r^2`` times the centre's at a shift of ``r``
    half-widths along an axis (uniform texture: 1.75 at half the half-width, under 4 at the edge). The
    values of these points are as exact as the others' where the warp is affine over the subset: the
    verification of :func:`_agree` carries warps the same way."""
    out = np.flatnonzero(status == Status.OUT_OF_BOUNDS)
    donors = np.flatnonzero(status == Status.CONVERGED)
    if not len(out) or not len(donors):
        return
    t = time.perf_counter()
    _, j = cKDTree(centers[donors]).query(centers[out])
    near = donors[j]
    est = _move_params(p[near], (centers[out] - centers[near]).astype(np.float64))
    d, fits = _shift_inward(prob, s, centers[out], est)
    k, d = out[fits], d[fits]
    if len(k):
        r = _run(prob, pts[k] + d, s, _move_params(est[fits], d.astype(np.float64)), shift=False, report_at=pts[k])
        ok = np.flatnonzero(r.status == Status.CONVERGED)
        kk = k[ok]
        p[kk] = _move_params(r.params[ok], (centers[kk] - r.centers[ok]).astype(np.float64))
        status[kk], zncc[kk], iters[kk] = int(Status.CONVERGED), r.zncc[ok], r.iterations[ok]
    timings["shifted"] = time.perf_counter() - t


def _shift_inward(prob: _Problem, s: Settings, centers, p_px):
    """For subsets about ``centers`` whose image under the warps ``p_px`` leaves the deformed image: the
    smallest integer shift (px) along x, y or both, under ``s.half``, that brings the warped image of
    the shifted subset inside with the interpolation's reach to spare, the shifted subset staying in the
    reference image (of the directions at that shift, the one leaving most room), and whether there is
    one."""
    n = len(centers)
    rrows, rcols = prob._prepared[0].shape
    h = s.half
    best = np.full(n, -np.inf)
    offset = np.zeros((n, 2), dtype=np.int64)
    for k in range(1, h):
        todo = best < 0
        if not todo.any():
            break
        for sx, sy in _DIRECTIONS:
            dx, dy = sx * k, sy * k
            cx, cy = centers[:, 0] + dx, centers[:, 1] + dy
            clear = _clearance(prob, s, centers, p_px, h, np.broadcast_to(np.array([dx, dy]), (n, 2)))
            in_ref = (cx >= h) & (cx <= rcols - 1 - h) & (cy >= h) & (cy <= rrows - 1 - h)
            take = todo & in_ref & (clear > best)
            best[take] = clear[take]
            offset[take] = (dx, dy)
    fits = np.isfinite(best) & (best >= 0)
    return offset, fits


def _from_neighbours(idx, pts, centers, p, status, refine, accept) -> None:
    """Refine points ``idx`` starting from the warp of their nearest converged point (re-centred)."""
    if len(idx) == 0:
        return
    donors = np.flatnonzero(status == Status.CONVERGED)
    donors = np.setdiff1d(donors, idx, assume_unique=True)
    if len(donors) == 0:
        return
    _, j = cKDTree(centers[donors]).query(centers[idx])
    d = donors[j]
    p_try = _move_params(p[d], (centers[idx] - centers[d]).astype(np.float64))
    accept(idx, refine(idx, p_try))


def _assemble(pts, centers, p, status, zncc, iters, s: Settings, timings) -> Result:
    n, nparam = p.shape
    ok = status == Status.CONVERGED
    p = np.where(ok[:, None], p, np.nan)
    zncc = np.where(ok, zncc, np.nan)
    # evaluate the warp at the exact points
    q = _move_params(p, pts - centers)
    vi = 3 if nparam == 6 else 6
    grad = np.empty((n, 2, 2))
    grad[:, 0, 0], grad[:, 0, 1] = q[:, 1], q[:, 2]
    grad[:, 1, 0], grad[:, 1, 1] = q[:, vi + 1], q[:, vi + 2]
    log.debug("correlate: %d points, %d converged, timings %s", n, int(ok.sum()), timings)
    return Result(
        points=pts,
        u=q[:, 0].copy(),
        v=q[:, vi].copy(),
        grad=grad,
        zncc=zncc,
        status=status,
        iterations=iters,
        params=p,
        centers=centers,
        settings=s,
        timings=timings,
    )
