"""Correlation settings: one frozen, validated dataclass (no mutable option bag, no integer codes)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

SHAPES = {"affine": 6, "quadratic": 12}
INTERPOLATIONS = {"bicubic": 3, "quintic": 5}
#: where the IC-GN refinement runs (see :mod:`dic.gpu`)
BACKENDS = ("cpu", "cuda", "auto")


@dataclass(frozen=True, kw_only=True)
class Settings:
    """Options of :func:`dic.correlate`.

    Parameters
    ----------
    subset : int
        Side of the square subset in pixels; odd, >= 7.
    shape : {"affine", "quadratic"}
        Subset shape function: first order (6 parameters) or second order (12 parameters).
    interpolation : {"bicubic", "quintic"}
        B-spline interpolation of the deformed image (order 3 or 5).
    max_iterations : int
        Gauss-Newton iterations before a point is flagged ``MAX_ITERATIONS``.
    tolerance : float
        Convergence threshold on the warp increment, in pixels: the largest displacement the increment
        causes anywhere on the subset border (translation plus gradient terms times the half-width). A
        point also converges when its increments contract (each at most half the last) and the next one,
        predicted as ``norm^2 / previous norm``, would fall below a tenth of the threshold: the iteration
        that would only confirm convergence is not made.
    min_zncc : float
        Points whose final zero-normalised cross-correlation is below this are flagged ``LOW_ZNCC``.
    max_residual : float
        Largest accepted ratio of a match's residual to the residual a correct match leaves (the noise of
        both images and the texture finer than the interpolation, measured in the images,
        :mod:`dic.uniqueness`); above it a converged point is flagged ``HIGH_RESIDUAL``. About 1 for a
        correct match; the default leaves room for the model error of a subset shape on a real field.
    max_leverage : float
        Largest accepted ratio of a warp parameter's standard deviation to what the subset's texture
        would give spread evenly over it; above it the point is measured only where a larger subset about
        it has its texture spread (and agrees), else it is ``ONE_SIDED``. 2 is a subset textured on
        exactly one half (the limit ``min_valid_fraction = 0.5`` sets for masked subsets).
    min_valid_fraction : float
        A subset needs at least this fraction of its pixels inside the mask and the image.
    search_radius : int
        Half-width in pixels of the FFT integer search around the starting guess.
    seed_spacing : int or None
        Spacing (px) of the coarse grid of seed points that get the FFT start; the other points start
        from their nearest converged seed. ``None``: twice the subset size. ``0``: every point gets the
        FFT start.
    max_condition : float
        Largest accepted Frobenius condition number of the (normalised) Gauss-Newton Hessian.
    threads : int or None
        numba threads for the refinement (``None``: numba's default).
    feature_start : {"auto", "always", "never"}
        Feature matching (SIFT + robust affine fit, :mod:`dic.features`) as the start of the seed points:
        ``"auto"`` falls back to it when fewer than half the measurable seeds converge from the FFT
        start (motion beyond the search radius, large rotation or stretch); ``"always"`` uses it instead
        of the FFT; ``"never"`` does not use it. Applies when no ``init`` is given.
    backend : {"cpu", "cuda", "auto"}
        Where the IC-GN refinement runs. ``"cpu"``: numba on the CPU (never imports CUDA). ``"cuda"``:
        the GPU kernel of :mod:`dic.kernels.cuda_icgn` (needs numba-cuda and an NVIDIA GPU with its
        driver; :func:`dic.correlate` raises RuntimeError without one); results equal the CPU's to
        rounding. ``"auto"``: the GPU when ``numba.cuda.is_available()``, else the CPU, saying so once
        per process in the ``"dic"`` log (INFO). The prefilter, FFT and feature starts run on the CPU
        either way. All shapes and interpolations are supported on both.
    """

    subset: int = 31
    shape: str = "affine"
    interpolation: str = "bicubic"
    max_iterations: int = 40
    tolerance: float = 1e-3
    min_zncc: float = 0.9
    max_residual: float = 6.0
    max_leverage: float = 2.0
    min_valid_fraction: float = 0.5
    search_radius: int = 16
    seed_spacing: int | None = None
    max_condition: float = 1e8
    threads: int | None = None
    feature_start: str = "auto"
    backend: str = "cpu"

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> None:
            raise ValueError(f"Settings.{name}={getattr(self, name)!r}: {why}")

        for name in ("subset", "max_iterations", "search_radius"):
            if not isinstance(getattr(self, name), int) or isinstance(getattr(self, name), bool):
                raise TypeError(f"Settings.{name} must be an int, got {type(getattr(self, name)).__name__}")
        if self.subset < 7 or self.subset % 2 == 0:
            bad("subset", "must be an odd number of pixels >= 7")
        if self.shape not in SHAPES:
            bad("shape", f"must be one of {sorted(SHAPES)}")
        if self.interpolation not in INTERPOLATIONS:
            bad("interpolation", f"must be one of {sorted(INTERPOLATIONS)}")
        if self.max_iterations < 1:
            bad("max_iterations", "must be >= 1")
        if not (0 < self.tolerance < math.inf):
            bad("tolerance", "must be a finite number > 0")
        for name in ("tolerance", "min_zncc", "max_residual", "max_leverage", "min_valid_fraction", "max_condition"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise TypeError(f"Settings.{name} must be a real number, got {type(v).__name__}")
        if not (-1.0 <= self.min_zncc <= 1.0):
            bad("min_zncc", "must lie in [-1, 1]")
        if not (1.0 < self.max_residual < math.inf):
            bad("max_residual", "must be a finite number > 1 (a correct match has about 1)")
        if not (1.0 < self.max_leverage < math.inf):
            bad("max_leverage", "must be a finite number > 1 (evenly spread texture has 1)")
        if not (0.0 < self.min_valid_fraction <= 1.0):
            bad("min_valid_fraction", "must lie in (0, 1]")
        if self.search_radius < 0:
            bad("search_radius", "must be >= 0")
        if self.seed_spacing is not None and (
            not isinstance(self.seed_spacing, int) or self.seed_spacing < 0
        ):
            bad("seed_spacing", "must be None or an int >= 0")
        if not (self.max_condition > 1):
            bad("max_condition", "must be > 1")
        if self.feature_start not in ("auto", "always", "never"):
            bad("feature_start", "must be 'auto', 'always' or 'never'")
        if self.threads is not None and (not isinstance(self.threads, int) or self.threads < 1):
            bad("threads", "must be None or an int >= 1")
        if self.backend not in BACKENDS:
            bad("backend", "must be 'cpu', 'cuda' or 'auto'")

    @property
    def n_params(self) -> int:
        return SHAPES[self.shape]

    @property
    def order(self) -> int:
        """B-spline order of the interpolation."""
        return INTERPOLATIONS[self.interpolation]

    @property
    def half(self) -> int:
        return self.subset // 2

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> Settings:
        names = {f.name for f in fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown Settings keys: {sorted(unknown)}")
        return cls(**d)
