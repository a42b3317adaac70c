"""Is a match unique? The tests a converged point must pass, from the data (not from ZNCC alone).

A Gauss-Newton refinement converges to *a* minimum of the ZNSSD criterion; this module asks whether it is
*the* match. Four questions, each answered from the images, with the noise level measured in them:

1. **Does the subset's texture pin every warp parameter?** (reference only, before any correlation) The
   information of a subset is its gradient energy ``w = |grad f|^2`` (Pan's SSSIG), the noise's expected
   share (``gradient_noise_gain * sigma^2`` per pixel, spread evenly) taken out of every moment so that
   they stay unbiased. Where it lies matters: with weights ``w`` at the pixel positions ``xi`` (in
   half-widths), the centroid ``c`` and covariance ``S`` give the variance of each warp parameter relative
   to the same information spread evenly over the subset -- ``1 + c^T S^-1 c`` for the displacement at the
   centre (it is extrapolated from the texture's centroid) and ``m2 / lambda_min(S)`` for the gradient
   terms (``m2 = (h + 1) / 3h``, the uniform value). Their square root is the subset's *leverage*: 1 for
   even texture, 2 for a subset textured on exactly one half, the limit ``min_valid_fraction = 0.5`` sets
   for a masked subset. Above ``Settings.max_leverage`` the point is measured only if a larger subset
   about it holds its texture well spread (:func:`spread_leverage`) and confirms it (question 3); else it
   is ``ONE_SIDED``.
2. **Is the residual what noise leaves?** A correct match leaves the noise of both images plus the
   texture finer than the interpolation can follow. Both are measured per pixel by a sixth-order binomial
   high-pass filter (``[1, -6, 15, -20, 15, -6, 1]`` along x and y, normalised to unit gain on white
   noise: it passes white noise whole, and of a speckle only what lies near the Nyquist frequency, which
   is also what no interpolation reproduces). The image's noise level is the robust (median absolute)
   spread of that filter's output away from saturated and missing pixels. The match's residual, with the
   pixels that a clipped (saturated) pixel touches left out and offset and contrast refitted without
   them, over the sum of those variances (the deformed image's share scaled by the contrast ratio) is
   about 1 for a correct match; above ``Settings.max_residual`` the point is ``HIGH_RESIDUAL`` (a false
   match, decorrelation, or content that is not in the other image, such as a hole). A cheap
   :func:`screen` from the kernel's own ZNCC decides most points, the exact :func:`residual_ratio` the
   rest; a match that saturation pulled off is refined once more without the saturated pixels.
3. **Could a false match look as good?** A subset of ``K = n / l^2`` speckles (``l^2 = 2 sum (f - mean
   f)^2 / SSSIG``, the squared correlation length of a Gaussian random texture) can be matched to an
   unrelated texture by tuning its warp; the best of ``M = (2 R + 1)^2 / (2 pi l^2)`` independent places in
   the search region (``R`` the refinement's reach) reaches a ZNCC ``z_f`` that falls with
   ``x = K / (2 ALPHA ln M)``: as ``1 - x^-1/2`` for many speckles (the extreme of ``M`` Gaussian
   correlations of ``K / ALPHA`` independent samples) and as ``FEW * x^4`` for few (measured:
   ``bench/bench_uniqueness.py``). A subset is *decisive* if such a false match would fail ``min_zncc`` or
   the residual test by a factor ``MARGIN`` and it holds ``DECISIVE_MIN_PX`` valid pixels. A point whose
   subset is not decisive is converged only if a larger subset about it -- the smallest decisive one, in
   steps of 4 px up to ``VERIFY_GROWTH`` times the side -- started from its warp, passes every test itself
   and agrees with it at the point within ``AGREE`` standard deviations of their difference
   (:func:`displacement_sigma` of each; an own one that is inf counts as 0, so that it cannot widen the
   tolerance to anything) or ``AGREE_FLOOR`` px, and within ``AGREE_MAX`` px in any case; otherwise it is
   ``AMBIGUOUS``.
4. **Does the texture repeat?** A subset whose own image holds, within the search region and outside its
   main correlation peak (``LOBE`` correlation lengths), a place that would pass as its match
   (:func:`look_alike`) cannot have a unique match: ``REPEATED``.

References
----------
B. Pan, H. Xie, Z. Wang, K. Qian, Z. Wang, "Study on subset size selection in digital image correlation for
speckle patterns", Opt. Express 16 (2008) 7037, doi:10.1364/OE.16.007037 (SSSIG).
B. Pan, Z. Lu, H. Xie, "Mean intensity gradient: an effective global parameter for quality assessment of the
speckle patterns used in digital image correlation", Opt. Lasers Eng. 48 (2010) 469,
doi:10.1016/j.optlaseng.2010.03.003.
J. Immerkaer, "Fast noise variance estimation", Comput. Vis. Image Underst. 64 (1996) 300,
doi:10.1006/cviu.1996.0060 (noise from a high-pass filter; here of higher order, with a robust spread).
"""

from __future__ import annotations

import functools
import weakref

import numpy as np

from dic.kernels import texture as tk

__all__ = [
    "Texture",
    "TextureGrowth",
    "TextureLadder",
    "decisive",
    "false_match_zncc",
    "gradient_noise_gain",
    "noise_sigma",
    "reach",
    "residual_ratio",
    "residual_variance",
    "maps",
    "texture",
]

#: sixth-order binomial high-pass (along x, then along y); its 2-D energy is ``sum(HP**2)**2 = 924**2``
HP = np.array([1.0, -6.0, 15.0, -20.0, 15.0, -6.0, 1.0])
HP_GAIN = float(np.sum(HP**2))
#: median of |N(0, 1)|
_MAD = 0.6744897501960817

#: speckle-area units per independent sample of a false match (``K / ALPHA`` samples); measured 8 to 11 on
#: unrelated speckle pairs (bench/bench_uniqueness.py), taken on the safe side
ALPHA = 12.0
#: ``1 - z_f = FEW * x^4`` for subsets of few speckles (``x < 1``), the measured envelope's lower bound
FEW = 0.1
#: a decisive subset's predicted false match fails a test by at least this factor
MARGIN = 2.0
#: the fewest valid pixels of a subset decisive by itself (a full 9 px subset): below it the false match's
#: ZNCC scatters beyond the envelope by more than ``MARGIN`` (fuzz seed 200147, a 7 px subset of fine speckle
#: started 6.5 px off: 1 - z = 0.021 and a residual ratio below 6 where the envelope gave 0.038 and above
#: 12), so the point is verified by a larger subset like any subset that is not decisive
DECISIVE_MIN_PX = 81
#: the largest verification subset, in multiples of the subset side
VERIFY_GROWTH = 4
#: a verified point agrees with its larger subset within this many standard deviations of their difference
AGREE = 4.0
#: ... or within this many px: differences below the systematic error of subset DIC (interpolation bias,
#: 0.01 to 0.05 px for a cubic B-spline) are no evidence of another match
AGREE_FLOOR = 0.05
#: ... and never by more than this many px, however noisy the subset: a point half a pixel from the larger,
#: more precise subset's value at the same place is too noisy to be told from a match a pixel off (fuzz seeds
#: 302581, 310985: 7 and 9 px subsets whose own deviation was 0.26-0.29 px, 1.07 and 1.00 px off the truth
#: within 4 of them)
AGREE_MAX = 0.5
#: the smallest residual energy a correct match is granted, relative to the subset's contrast energy
#: (a noise-free float image still has interpolation error of a few 1e-3 of its contrast)
RESIDUAL_FLOOR = 1e-5


# --------------------------------------------------------------------------------------------- noise level
def _square(mask: np.ndarray, side: int, grow: bool) -> np.ndarray:
    """Binary dilation (``grow``) or erosion of ``mask`` by a ``side`` x ``side`` square (pixels beyond the
    border count as False)."""
    return tk.square_filter(np.ascontiguousarray(mask, dtype=np.uint8), side // 2, grow).view(bool)


def _support(ok: np.ndarray) -> np.ndarray:
    """Pixels whose whole high-pass support lies in ``ok``."""
    return _square(ok, len(HP), grow=False)


#: the noise level is the median of a regular sample of at most this many high-pass values: ~0.5 % precision
#: (the sample's own spread), for a cost that does not grow with the image
NOISE_SAMPLE = 65536


_NO_MAP = np.ones((1, 1), np.uint8)  # what the kernels get for the finite map when every pixel is finite


def _finite_u8(finite: np.ndarray | None, all_finite: bool) -> np.ndarray:
    """The finite map as the kernels read it (uint8), or a placeholder they do not read when all are."""
    return _NO_MAP if all_finite else np.ascontiguousarray(finite, dtype=np.uint8)


def _noise(squared: np.ndarray, finite: np.ndarray | None, all_finite: bool, exclude: np.ndarray) -> float:
    """Robust spread of the unit-gain high-pass, from its square ``squared`` (float32), over the pixels whose
    filter support is finite and holds no ``exclude``-d (saturated) pixel, on a regular sample of at most
    :data:`NOISE_SAMPLE` of them. The square's order is the magnitude's, and a float's magnitude is the
    square root of its rounded square, exactly: the median of ``|hp|`` to the last bit."""
    step = max(1, int(np.sqrt(squared.size / NOISE_SAMPLE)))
    vals, ok = tk.support_sample(squared, _finite_u8(finite, all_finite), all_finite,
                                 np.ascontiguousarray(exclude, dtype=np.uint8), step, len(HP) // 2)
    sample = vals[ok.view(bool)]
    n = sample.size
    if not n:
        return 0.0
    # the one or two middle values, exactly (a selection on the bit patterns), then their mean as np.median
    # takes it: the median of the whole sample to the last bit, for a fraction of a sort's cost
    middle = tk.kth_smallest(sample.view(np.uint32), np.array([n // 2] if n % 2 else [n // 2 - 1, n // 2]))
    return float(np.median(np.sqrt(middle.view(np.float32))) / _MAD)


def _readable(data: np.ndarray) -> np.ndarray:
    """``data`` as the map kernels read it: uint8, uint16 and float64 as they are (C-contiguous), others as
    float64."""
    data = np.asarray(data)
    keep = data.dtype in (np.dtype(np.uint8), np.dtype(np.uint16), np.dtype(np.float64))
    return np.ascontiguousarray(data if keep else data.astype(np.float64))


def _squared_highpass(data: np.ndarray, zero: np.ndarray | None) -> np.ndarray:
    """The unit-gain high-pass squared, float32, 0 where ``zero`` is nonzero."""
    return tk.highpass(_readable(data), HP / np.sqrt(HP_GAIN), square=True, zero=zero)


def _stats(data: np.ndarray, finite: np.ndarray | None) -> tuple:
    """:func:`dic.kernels.texture.value_stats` of an image and its finite-pixel map (None: every pixel)."""
    all_finite = finite is None or bool(finite.all())
    return (all_finite, *tk.value_stats(_readable(data), _finite_u8(finite, all_finite), all_finite))


def noise_sigma(data: np.ndarray, finite: np.ndarray | None) -> float:
    """Standard deviation of the image noise (grey levels, in ``data``'s units).

    The median absolute value of the sixth-order binomial high-pass (unit gain on white noise), over the
    pixels whose filter support holds no missing or saturated pixel (on a regular sample of at most
    :data:`NOISE_SAMPLE` of them), divided by 0.6745. Quantisation counts as noise (``1 / sqrt(12)`` for a
    noise-free integer image). 0 when no pixel qualifies.
    """
    all_finite, _, _, n, _, ext, _ = _stats(data, finite)
    return _noise(_squared_highpass(data, None), finite, all_finite, ext) if n else 0.0


def residual_variance(data: np.ndarray, finite: np.ndarray | None, sigma: float) -> np.ndarray:
    """Per-pixel variance a correct match leaves, float32: the squared high-pass (noise plus the texture near
    the Nyquist frequency; saturated edges included), ``sigma^2`` where the filter's support holds a missing
    pixel (``finite`` None: none is missing)."""
    v = _squared_highpass(data, None)
    if finite is not None and not finite.all():
        v[~_support(finite)] = sigma * sigma
    return v


class ImageMaps:
    """What the checks need of one prepared image, computed once (:func:`maps`); ``finite`` is the image's
    finite-pixel map, or None when every pixel is finite (an integer image).

    Attributes
    ----------
    noise : float
        :func:`noise_sigma` of the image.
    residual : ndarray of shape (rows, cols), float32
        :func:`residual_variance`.
    clipped : ndarray of shape (rows, cols) or (1, 1), uint8
        1 at pixels at the image's extreme values (saturated); (1, 1) when none is.
    contrast : float
        Standard deviation of the finite pixels.
    """

    def __init__(self, data: np.ndarray, finite: np.ndarray | None, order: int):
        all_finite, lo, hi, n, std, ext, n_ext = _stats(data, finite)
        # the squared high-pass, 0 at clipped pixels (a clipped pixel's residual is left out of every test)
        # unless every pixel is one (a constant image) or none is; sigma^2 where its support holds a missing
        # pixel; the noise level from it, before that (where no clipped or missing pixel reaches)
        clipped = 0 < n_ext < ext.size
        self.residual = _squared_highpass(data, ext if clipped else None)
        self.noise = _noise(self.residual, finite, all_finite, ext) if n else 0.0
        if not all_finite:
            unsupported = ~_support(finite)
            if clipped:
                unsupported &= ext == 0
            self.residual[unsupported] = self.noise * self.noise
        self._order = order
        self._reach = None
        self._tables = None
        self._direct = 0  # pixels summed directly so far (:meth:`box_sums`)
        self.clipped = ext if clipped else np.zeros((1, 1), np.uint8)
        self._n_clipped = int(n_ext) if clipped else 0
        self.contrast = std

    @property
    def clipped_reach(self) -> np.ndarray:
        """1 where interpolating the image touches a clipped pixel; (1, 1) zeros when none does."""
        if self._reach is None:
            if self.clipped.size > 1:
                side = 2 * (self._order // 2 + 1) + 1
                if self._n_clipped * SPARSE_DILATION < self.clipped.size:
                    # a few clipped pixels (the usual case: a scan's extreme values are rare): their squares
                    # marked one by one, the same map as the filter's
                    self._reach = tk.dilate_sparse(self.clipped, side // 2)
                else:
                    self._reach = _square(self.clipped, side, grow=True).view(np.uint8)
            else:
                self._reach = self.clipped
        return self._reach

    @property
    def tables(self) -> tuple[np.ndarray, np.ndarray | None]:
        """Summed-area tables of :attr:`residual` away from clipped pixels' reach and of :attr:`clipped_reach`
        (None when nothing is clipped), zero-padded: ``S[i, j]`` sums rows ``< i`` and columns ``< j``."""
        if self._tables is None:
            reach = self.clipped_reach
            self._tables = (tk.summed_area(self.residual, reach), tk.count_table(reach) if reach.size > 1 else None)
        return self._tables


    def box_sums(self, r0, r1, c0, c1) -> tuple[np.ndarray, np.ndarray]:
        """Sum of :attr:`residual` away from clipped pixels' reach over each box ``[r0, r1) x [c0, c1)``,
        and whether the box touches that reach: summed directly (in parallel over the boxes) until this
        image's calls have summed `DIRECT_BOX_PIXELS` times its pixels so, then from the summed-area
        :attr:`tables` (made then, once). Making the tables costs about five direct sums of the image's
        area (two passes writing float64 and int32 tables, 60 ms against 11 ms on a 2895 x 2895 px window);
        a deformed image sees one or two calls, a reference one call per frame it is correlated with, so
        this never pays more than about twice the cheaper of the two."""
        area = int(np.sum((np.asarray(r1) - r0) * (np.asarray(c1) - c0)))
        if self._tables is None and self._direct + area <= DIRECT_BOX_PIXELS * self.residual.size:
            self._direct += area
            total, near = tk.box_sums(self.residual, self.clipped_reach, *(np.ascontiguousarray(x, dtype=np.int64)
                                                                           for x in (r0, r1, c0, c1)))
            return total, near.astype(bool)
        res_table, clip_table = self.tables
        near = _box(clip_table, r0, r1, c0, c1) > 0 if clip_table is not None else np.zeros(len(r0), bool)
        return _box(res_table, r0, r1, c0, c1), near


#: :attr:`ImageMaps.clipped_reach` marks each clipped pixel's square on its own while fewer than one pixel
#: in this many is clipped, else filters the whole map (on a 2900 x 2900 px map, random pixels: 6 ms against
#: 28 at 0.3 %, 13 against 30 at 1 %, even at 3 %)
SPARSE_DILATION = 40

#: :meth:`ImageMaps.box_sums` sums boxes directly up to this many times the image's pixels, then makes tables
DIRECT_BOX_PIXELS = 5


def _box(table: np.ndarray, r0, r1, c0, c1) -> np.ndarray:
    return table[r1, c1] - table[r0, c1] - table[r1, c0] + table[r0, c0]


_MAPS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def maps(image) -> ImageMaps:
    """:class:`ImageMaps` of a :class:`dic.image.Prepared` image, made on first use and kept as long as it."""
    m = _MAPS.get(image)
    if m is None:
        m = _MAPS[image] = ImageMaps(image.values, None if image.all_finite else image.finite, image.order)
    return m


@functools.cache
def gradient_noise_gain(order: int) -> float:
    """``E |grad n|^2 / sigma^2`` for white noise ``n`` through the B-spline gradients at the pixel nodes
    (:func:`dic.bspline.gradients`): the mean over frequency of ``|D / B|^2``, both axes."""
    from dic.bspline import _DERIV, _VALUE

    w = np.linspace(-np.pi, np.pi, 4096, endpoint=False)
    k = np.arange(-2, 3)
    e = np.exp(-1j * np.outer(w, k))
    B = e @ _VALUE[order]
    D = e @ _DERIV[order]
    return float(2.0 * np.mean(np.abs(D / B) ** 2))


# ------------------------------------------------------------------------------------------ subset texture
#: subsets of at least this half-width (21 px and up) are measured on every other pixel along x and y:
#: their measures are statistics of hundreds of pixels, and the pass costs a quarter
SPARSE_HALF = 10

class Texture:
    """Texture measures of ``N`` subsets of half-width ``half`` (from :func:`texture`).

    Attributes
    ----------
    valid, ssf, sssig, resid, clipped : ndarray of shape (N,)
        Valid pixels, ``sum (f - mean f)^2``, ``sum |grad f|^2``, expected residual of the reference image,
        clipped (saturated) valid pixels.
    leverage : ndarray of shape (N,)
        Largest ratio of a warp parameter's standard deviation to that of the same information spread
        evenly over the subset: inf where the texture has no extent in some direction, NaN where there is
        no texture above the noise at all.
    speckles : ndarray of shape (N,)
        ``K = n / l^2``, the subset's number of speckle correlation areas (0 without texture).
    length : ndarray of shape (N,)
        Speckle correlation length ``l`` in px (inf without texture).
    centre : ndarray of shape (N,)
        ``1 + c^T S^-1 c``: the variance of the displacement at the subset centre relative to evenly spread
        texture (inf without texture).
    """

    def __init__(self, sums: np.ndarray, half, sigma: float, grad_gain: float):
        self.half = half  # one for all subsets, or one per subset (an array)
        self.valid = sums[:, tk.T_VALID]
        n = np.maximum(self.valid, 1.0)
        self.ssf = sums[:, tk.T_SSF]
        self.sssig = sums[:, tk.T_SSSIG]
        self.resid = sums[:, tk.T_RESID]
        self.clipped = sums[:, tk.T_CLIPPED]
        s2 = sigma * sigma
        # the texture's own share: what the noise adds to both sums taken out
        signal = np.maximum(self.ssf - (n - 1.0) * s2, 0.0)
        grad_signal = np.maximum(self.sssig - n * grad_gain * s2, 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            l2 = np.where(grad_signal > 0, 2.0 * signal / np.where(grad_signal > 0, grad_signal, 1.0), np.inf)
        self.length = np.sqrt(l2)
        self.speckles = np.where(np.isfinite(l2) & (l2 > 0), self.valid / np.where(l2 > 0, l2, 1.0), 0.0)
        self.leverage, self.centre = _leverage(sums, half, grad_gain * s2)

    #: the per-subset arrays (what :meth:`take` slices)
    _FIELDS = ("valid", "ssf", "sssig", "resid", "clipped", "length", "speckles", "leverage", "centre")

    def take(self, idx) -> Texture:
        """The measures of the subsets ``idx`` only (sliced, not derived again: the same values)."""
        t = object.__new__(Texture)
        t.half = self.half[idx] if np.ndim(self.half) else self.half
        for name in self._FIELDS:
            setattr(t, name, getattr(self, name)[idx])
        return t


def _leverage(sums: np.ndarray, half, grad_noise: float) -> tuple[np.ndarray, np.ndarray]:
    """(leverage, centre term) of each subset (see :class:`Texture`), from the moments of the gradient
    energy less the noise's expected share (``grad_noise`` per valid pixel, spread evenly: unbiased)."""
    w = sums[:, tk.T_W] - grad_noise * sums[:, tk.T_VALID]
    out = np.full(len(w), np.nan)  # no texture above the noise: NaN (the kernel says what it makes of it)
    out_centre = np.full(len(w), np.inf)
    ok = w > 0
    if not ok.any():
        return out, out_centre
    moment = {
        k: sums[ok, kw] - grad_noise * sums[ok, kp]
        for k, kw, kp in (("x", tk.T_WX, tk.T_X), ("y", tk.T_WY, tk.T_Y), ("xx", tk.T_WXX, tk.T_XX),
                          ("xy", tk.T_WXY, tk.T_XY), ("yy", tk.T_WYY, tk.T_YY))
    }
    w = w[ok]
    cx, cy = moment["x"] / w, moment["y"] / w
    sxx = moment["xx"] / w - cx * cx
    sxy = moment["xy"] / w - cx * cy
    syy = moment["yy"] / w - cy * cy
    det = sxx * syy - sxy * sxy
    tr = sxx + syy
    lam_min = 0.5 * (tr - np.sqrt(np.maximum(tr * tr - 4.0 * det, 0.0)))
    half = half[ok] if np.ndim(half) else half
    m2 = (half + 1.0) / (3.0 * half)  # E xi^2 over the full square of (2h + 1)^2 pixels
    with np.errstate(divide="ignore", invalid="ignore"):
        centre = 1.0 + (syy * cx * cx - 2.0 * sxy * cx * cy + sxx * cy * cy) / det
        spread = m2 / lam_min
        lev = np.sqrt(np.maximum(centre, spread))
    good = (det > 0) & (lam_min > 0) & np.isfinite(lev)
    out[ok] = np.where(good, lev, np.inf)
    out_centre[ok] = np.where(good, centre, np.inf)
    return out, out_centre


def displacement_sigma(t: Texture, zncc: np.ndarray, n_params: int) -> np.ndarray:
    """Standard deviation (px) of the displacement at each subset's centre, from the match's own residual
    ``sigma^2 H^-1`` with ``H`` approximated by ``SSSIG / 2`` times the positions' moment matrix (texture
    with no preferred gradient direction): ``sqrt(2 (1 - z) sum (f - mean f)^2 / (n - p) * 2 centre / SSSIG)``."""
    dof = np.maximum(t.valid - n_params - 2, 1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        var = 2.0 * np.maximum(1.0 - zncc, 0.0) * t.ssf / dof * 2.0 * t.centre / t.sssig
    return np.sqrt(np.where(np.isfinite(var), var, np.inf))


def _stride(half: int) -> int:
    return 2 if half >= SPARSE_HALF else 1


def texture(images, m: ImageMaps, centers: np.ndarray, half: int, grad_gain: float) -> Texture:
    """:class:`Texture` of the subsets at ``centers`` of the reference (``images``: the kernel's
    :class:`dic.kernels.icgn.Images`, of which the reference's ``ref_f``, ``ref_gx``, ``ref_gy`` and
    ``ref_valid`` are read; ``m``: the reference's maps)."""
    return TextureGrowth(images, m, centers, grad_gain).grow(int(half))


class TextureGrowth:
    """:class:`Texture` of subsets about fixed centres grown side by side (:meth:`grow`), each larger side
    adding only the pixels the last one did not hold (:func:`dic.kernels.texture.grow_texture_sums`), and
    :meth:`keep` dropping the centres no longer needed. The same measures as :func:`texture` at each side
    (to rounding: the sums are added in another order)."""

    def __init__(self, images, m: ImageMaps, centers: np.ndarray, grad_gain: float):
        self._images, self._m, self._gain = images, m, grad_gain
        self.centers = np.ascontiguousarray(centers, dtype=np.int64)
        self._acc = np.zeros((len(self.centers), tk.N_ACC))
        self._half = -1

    def grow(self, half: int) -> Texture:
        """The texture of the subsets of half-width ``half`` (not smaller than the last one's)."""
        return Texture(self.sums(half), half, self._m.noise, self._gain)

    def grow_all(self, halves) -> Texture:
        """The textures of the subsets at every half-width of ``halves`` (increasing) in one :class:`Texture`,
        side after side (``len(halves) * len(centers)`` subsets; its ``half`` one per subset): the measures
        of every side derived at once, the same values as :meth:`grow` side by side."""
        sums = np.concatenate([self.sums(int(h)) for h in halves]) if len(halves) else np.zeros((0, 16))
        return Texture(sums, np.repeat(np.asarray(halves, dtype=np.int64), len(self.centers)), self._m.noise,
                       self._gain)

    def sums(self, half: int) -> np.ndarray:
        """:func:`dic.kernels.texture.texture_from_sums` of the subsets grown to half-width ``half``."""
        if half < self._half:
            raise ValueError(f"half={half}: subsets only grow (the last was {self._half})")
        if half != self._half:
            im = self._images
            self._acc = _grown((im.ref_f, im.ref_gx, im.ref_gy, im.ref_valid), self._m, self.centers, self._acc,
                               self._half, half)
        self._half = half
        return tk.texture_from_sums(self._acc, half, _stride(half))

    def keep(self, which) -> None:
        """Keep only the centres ``which`` (a boolean mask or indices)."""
        self.centers = self.centers[which]
        self._acc = self._acc[which]


def _grown(ref, m: ImageMaps, centers: np.ndarray, acc: np.ndarray, inner: int, half: int) -> np.ndarray:
    """Raw texture sums of the subsets of half-width ``half`` from those of half-width ``inner`` (``acc``;
    ``inner = -1``: none), summed again from nothing where the two sides' sampling lattices differ.
    ``ref``: the reference's ``(ref_f, ref_gx, ref_gy, ref_valid)``."""
    stride = _stride(half)
    if inner >= 0 and (_stride(inner) != stride or (half - inner) % stride):
        inner, acc = -1, np.zeros_like(acc)  # another lattice
    return tk.grow_texture_sums(*ref, m.residual, m.clipped, centers, acc, inner, half, stride)


class TextureLadder:
    """:class:`Texture` of subsets about fixed ``centers`` at each half-width of ``halves`` (increasing),
    computed on demand, for any of the centres, and kept: the same sums, bit for bit, as a
    :class:`TextureGrowth` that grows those centres through ``halves`` side after side (each side from the
    last one's sums, or from nothing where the sampling lattice changes). Depends on the reference alone,
    so one ladder serves every frame correlated against it (the verification sizes of
    :func:`dic.correlate._verification_sizes`: the same non-decisive points ask for the same sides frame
    after frame)."""

    def __init__(self, images, m: ImageMaps, centers: np.ndarray, halves, grad_gain: float):
        # the reference's arrays only: the ladder lives with the reference, and ``images`` also holds the
        # deformed image's coefficients, which must not be kept alive with it
        self._ref = (images.ref_f, images.ref_gx, images.ref_gy, images.ref_valid)
        self._m, self._gain = m, grad_gain
        self.centers = np.ascontiguousarray(centers, dtype=np.int64)
        self.halves = [int(h) for h in halves]
        n = len(self.centers)
        self._pos = [np.full(n, -1, np.int64) for _ in self.halves]  # row of each centre in _acc[k], -1: none
        self._acc = [np.zeros((0, tk.N_ACC)) for _ in self.halves]

    def _ensure(self, k: int, idx: np.ndarray) -> None:
        """Sums of side ``k`` for the centres ``idx`` (unique), from side ``k - 1``'s as TextureGrowth does."""
        missing = idx[self._pos[k][idx] < 0]
        if not len(missing):
            return
        if k:
            self._ensure(k - 1, missing)
            acc = self._acc[k - 1][self._pos[k - 1][missing]]
        else:
            acc = np.zeros((len(missing), tk.N_ACC))
        grown = _grown(self._ref, self._m, self.centers[missing], acc, self.halves[k - 1] if k else -1,
                       self.halves[k])
        self._pos[k][missing] = len(self._acc[k]) + np.arange(len(missing))
        self._acc[k] = np.concatenate([self._acc[k], grown])

    def sums(self, k: int, idx) -> np.ndarray:
        """:func:`dic.kernels.texture.texture_from_sums` of the centres ``idx`` at side ``k``."""
        idx = np.asarray(idx, dtype=np.int64)
        self._ensure(k, np.unique(idx))
        half = self.halves[k]
        return tk.texture_from_sums(np.ascontiguousarray(self._acc[k][self._pos[k][idx]]), half, _stride(half))

    def texture(self, k: int, idx) -> Texture:
        """The texture of the subsets of side ``k`` about the centres ``idx``."""
        return Texture(self.sums(k, idx), self.halves[k], self._m.noise, self._gain)

    def textures(self, ks, idx) -> Texture:
        """The textures of the centres ``idx`` at every side of ``ks``, side after side, in one
        :class:`Texture` (``len(ks) * len(idx)`` subsets; its ``half`` one per subset), as
        :meth:`TextureGrowth.grow_all`."""
        ks = list(ks)
        sums = np.concatenate([self.sums(k, idx) for k in ks]) if ks else np.zeros((0, 16))
        halves = np.array([self.halves[k] for k in ks], dtype=np.int64)
        return Texture(sums, np.repeat(halves, len(idx)), self._m.noise, self._gain)


# --------------------------------------------------------------------------------------------- the tests
def false_match_zncc(speckles: np.ndarray, length: np.ndarray, reach: float) -> np.ndarray:
    """The ZNCC the best false match of a subset of ``speckles`` correlation areas may reach among the
    places within ``reach`` px (see the module docstring)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        places = np.maximum((2.0 * reach + 1.0) ** 2 / (2.0 * np.pi * length * length), 2.0)
        x = speckles / (2.0 * ALPHA * np.log(places))
        gap = np.maximum(np.minimum(FEW * x**4, FEW), 1.0 - 1.0 / np.sqrt(x))
    return np.where(np.isfinite(gap), 1.0 - np.clip(gap, 0.0, 1.0), 1.0)


def decisive(t: Texture, *, reach: float, min_zncc: float, max_residual: float, noise_ratio: float) -> np.ndarray:
    """Whether a false match of each subset would fail ``min_zncc`` or the residual test by ``MARGIN``.

    ``noise_ratio`` is the deformed image's expected residual relative to the reference's (both noise
    levels' ratio squared, plus one), so that the residual a correct match leaves is ``noise_ratio *
    t.resid``.
    """
    z_f = false_match_zncc(t.speckles, t.length, reach)
    expected = np.maximum(noise_ratio * t.resid, RESIDUAL_FLOOR * t.ssf)
    with np.errstate(divide="ignore", invalid="ignore"):
        chi_false = 2.0 * (1.0 - z_f) * t.ssf / expected
    return ((t.speckles > 0) & (t.valid >= DECISIVE_MIN_PX)
            & ((z_f < min_zncc) | (chi_false >= MARGIN * max_residual)))


#: the screen passes a match whose approximate residual ratio is below this fraction of max_residual ...
SCREEN_PASS = 0.5
#: ... and fails one above this multiple of it (when no clipped pixel is near); the rest get the exact ratio
SCREEN_FAIL = 4.0


def screen(t: Texture, zncc, centers, p_px, n_params: int, ref: ImageMaps, deformed: ImageMaps,
           max_residual: float) -> np.ndarray:
    """A cheap verdict on the residual test: 1 pass, -1 fail, 0 undecided (needs :func:`residual_ratio`).

    The residual is the kernel's own, ``2 (1 - ZNCC) sum (f - mean f)^2``, clipped pixels included; the
    expected residual leaves them out (their maps are 0 there), so the approximate ratio can only exceed the
    exact one on that account. The deformed image's share is its residual map's mean over the square about
    the subset's deformed centre (side scaled by ``sqrt(det F)``), times the valid pixels, times the squared
    ratio of the images' contrasts. A match passes below ``SCREEN_PASS`` times the threshold and fails above
    ``SCREEN_FAIL`` times it if no clipped pixel is near; the rest are undecided.
    """
    n = len(centers)
    verdict = np.zeros(n, dtype=np.int8)
    if n == 0 or deformed.contrast <= 0:
        return verdict
    vi = 3 if n_params == 6 else 6
    rows, cols = deformed.residual.shape
    det = (1.0 + p_px[:, 1]) * (1.0 + p_px[:, vi + 2]) - p_px[:, 2] * p_px[:, vi + 1]
    hd = np.rint(t.half * np.sqrt(np.clip(np.abs(det), 0.01, 100.0))).astype(np.int64)
    xd = np.rint(centers[:, 0] + p_px[:, 0]).astype(np.int64)
    yd = np.rint(centers[:, 1] + p_px[:, vi]).astype(np.int64)
    r0, r1 = np.clip(yd - hd, 0, rows), np.clip(yd + hd + 1, 0, rows)
    c0, c1 = np.clip(xd - hd, 0, cols), np.clip(xd + hd + 1, 0, cols)
    area = (r1 - r0) * (c1 - c0)
    ok = (area > 0) & np.isfinite(det)
    safe = np.where(ok, area, 1)
    box_res, box_clipped = deformed.box_sums(r0, r1, c0, c1)
    e_def = box_res / safe * t.valid
    expected = t.resid + (ref.contrast / deformed.contrast) ** 2 * e_def
    expected = np.maximum(expected, RESIDUAL_FLOOR * t.ssf)
    with np.errstate(divide="ignore", invalid="ignore"):
        chi = 2.0 * np.maximum(1.0 - zncc, 0.0) * t.ssf / expected
    clipped = (t.clipped > 0) | box_clipped
    good = ok & np.isfinite(chi)
    verdict[good & (chi <= SCREEN_PASS * max_residual)] = 1
    verdict[good & ~clipped & (chi >= SCREEN_FAIL * max_residual)] = -1
    return verdict


def spread_leverage(max_leverage: float) -> float:
    """The leverage a larger subset must keep to vouch for a subset whose texture is concentrated (leverage
    above ``max_leverage``): half-way to evenly spread texture (1.5 for 2: three fifths of it textured), so
    that a point on the edge of a textured region, whose larger subsets stay half textured, is not."""
    return 1.0 + 0.5 * (max_leverage - 1.0)


#: the main lobe of a subset's autocorrelation, in speckle correlation lengths (it falls to exp(-3) there)
LOBE = 2.5


def main_lobe(length: np.ndarray) -> np.ndarray:
    """Radius (px) about a subset's own place within which its self-correlation is its main peak."""
    return np.maximum(LOBE * np.where(np.isfinite(length), length, 0.0), 2.0)


def look_alike(t: Texture, z2: np.ndarray, *, min_zncc: float, max_residual: float, noise_ratio: float) -> np.ndarray:
    """Whether a subset's best other place in its own image (ZNCC ``z2``, noise-free) would pass as its
    match: above ``min_zncc`` and within ``MARGIN`` of the residual test."""
    expected = np.maximum(noise_ratio * t.resid, RESIDUAL_FLOOR * t.ssf)
    z2 = np.where(np.isfinite(z2), z2, -1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        chi_alt = 2.0 * (1.0 - np.minimum(z2, 1.0)) * t.ssf / expected
    return (z2 >= min_zncc) & (chi_alt < MARGIN * max_residual)


def residual_ratio(t: Texture, residual: np.ndarray) -> np.ndarray:
    """Residual of each match over the residual a correct match would leave there (``residual``: the
    output of :func:`dic.kernels.texture.match_residual` for the subsets of ``t``); inf where no pixel
    could be compared."""
    used = residual[:, tk.R_USED]
    floor = RESIDUAL_FLOOR * t.ssf * used / np.maximum(t.valid, 1.0)
    expected = np.maximum(residual[:, tk.R_EXPECTED], floor)
    with np.errstate(divide="ignore", invalid="ignore"):
        chi = residual[:, tk.R_SSR] / expected
    return np.where((used > 0) & np.isfinite(chi), chi, np.inf)


def reach(search_radius: int, half):
    """How far (px) a refinement may move from its start before the kernel calls it diverged (``half`` one
    subset's, or an array of them)."""
    return float(max(search_radius + 2, half)) if np.ndim(half) == 0 else np.maximum(float(search_radius + 2), half)

