"""Synthetic speckle images with a known displacement field, rendered analytically.

The speckle is a sum of Gaussian blobs defined in material (reference) coordinates. A deformed image is
rendered by mapping every quadrature point ``x`` of every pixel back to its material point
``X = phi^-1(x)`` and evaluating the blobs there; the pixel value is the Gauss-Legendre average over the
pixel (an integrating sensor). The reference image is never interpolated, so an error measured on these
images is the error of the correlation, not of the test. (The pipeline follows muDIC's ``vlab``:
speckle -> deformation -> pixel integration -> noise -> quantisation.)

Displacements are Lagrangian, ``u(X) = phi(X) - X``, in pixels; points are ``(x, y)`` with ``x`` along
columns and ``y`` down the rows (DESIGN.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dic.points import grid_points  # re-exported: tests and benchmarks place their points with it
from dic.rotation import rotation_matrix
from dic.strain import deformation_gradient, inverse_2x2
from synthetic._blobs import gaussian_blobs

__all__ = [
    "Speckle",
    "make_speckle",
    "Field",
    "Affine",
    "translation",
    "rotation",
    "Quadratic",
    "Sinusoid",
    "render",
    "image_pair",
    "grid_points",
    "disk",
]


# --------------------------------------------------------------------------------------------------- speckle
@dataclass(frozen=True)
class Speckle:
    """Gaussian blobs in material coordinates: centres ``(K, 2)``, ``sigma`` and ``amplitude`` ``(K,)``."""

    centers: np.ndarray
    sigma: np.ndarray
    amplitude: np.ndarray
    background: float = 40.0
    cutoff: float = 4.0

    def select(self, keep: np.ndarray) -> Speckle:
        """The speckle restricted to the blobs where ``keep`` (bool ``(K,)``) is True."""
        keep = np.asarray(keep, dtype=bool)
        return Speckle(
            self.centers[keep], self.sigma[keep], self.amplitude[keep], self.background, self.cutoff
        )

    def intensity(self, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """Noise-free intensity at material points (any shape; float64, same shape)."""
        X = np.asarray(X, dtype=np.float64)
        Y = np.asarray(Y, dtype=np.float64)
        shape = X.shape
        out = self._binned()(X.ravel(), Y.ravel())
        return (out + self.background).reshape(shape)

    def cells(self) -> tuple:
        """The blobs binned for `synthetic._blobs.blob_sums`: ``(cx, cy, sigma, amplitude, cell_start,
        cell_count, cell, x0, y0, ncx, ncy)``, blobs sorted by cell (no cell for an empty speckle)."""
        c = self.centers
        if len(c) == 0:
            e = np.empty(0, dtype=np.float64)
            z = np.zeros(0, dtype=np.int64)
            return e, e, e, e, z, z, 1.0, 0.0, 0.0, 0, 0
        cell = float(max(self.cutoff * float(self.sigma.max()), 1.0))
        x0, y0 = c[:, 0].min() - cell, c[:, 1].min() - cell
        ncx = int((c[:, 0].max() - x0) // cell) + 2
        ncy = int((c[:, 1].max() - y0) // cell) + 2
        ids = ((c[:, 1] - y0) // cell).astype(np.int64) * ncx + ((c[:, 0] - x0) // cell).astype(np.int64)
        order = np.argsort(ids, kind="stable")
        ids = ids[order]
        counts = np.bincount(ids, minlength=ncx * ncy).astype(np.int64)
        start = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
        cx = np.ascontiguousarray(c[order, 0], dtype=np.float64)
        cy = np.ascontiguousarray(c[order, 1], dtype=np.float64)
        sg = np.ascontiguousarray(self.sigma[order], dtype=np.float64)
        am = np.ascontiguousarray(self.amplitude[order], dtype=np.float64)
        return cx, cy, sg, am, start, counts, cell, float(x0), float(y0), ncx, ncy

    def _binned(self):
        if len(self.centers) == 0:
            return lambda X, Y: np.zeros_like(X)
        cells = self.cells()

        def evaluate(X, Y):
            return gaussian_blobs(X, Y, *cells, self.cutoff)

        return evaluate


def make_speckle(
    extent: tuple[float, float, float, float],
    *,
    density: float = 0.04,
    radius: tuple[float, float] = (1.2, 2.0),
    amplitude: tuple[float, float] = (60.0, 110.0),
    background: float = 40.0,
    seed: int | np.random.Generator = 0,
) -> Speckle:
    """Random speckle covering ``extent = (xmin, xmax, ymin, ymax)`` in material coordinates.

    Parameters
    ----------
    density : float
        Blobs per square pixel.
    radius : (float, float)
        Range of the blobs' Gaussian sigma in pixels (uniform). A blob's visible diameter is ~2.5 sigma.
    amplitude : (float, float)
        Range of the blobs' peak grey value above ``background``.
    """
    rng = np.random.default_rng(seed)
    xmin, xmax, ymin, ymax = (float(e) for e in extent)
    if not (xmax > xmin and ymax > ymin):
        raise ValueError(f"extent={extent!r}: need xmin < xmax and ymin < ymax")
    if density <= 0:
        raise ValueError(f"density={density!r}: must be > 0")
    n = rng.poisson(density * (xmax - xmin) * (ymax - ymin))
    centers = np.column_stack([rng.uniform(xmin, xmax, n), rng.uniform(ymin, ymax, n)])
    sigma = rng.uniform(radius[0], radius[1], n)
    amp = rng.uniform(amplitude[0], amplitude[1], n)
    return Speckle(centers, sigma, amp, float(background))


# ---------------------------------------------------------------------------------------------------- fields
class Field:
    """A displacement field ``u(X)`` with its gradient; subclasses define :meth:`displacement`."""

    def displacement(self, X: np.ndarray) -> np.ndarray:  # (N, 2) -> (N, 2)
        raise NotImplementedError

    def gradient(self, X: np.ndarray, h: float = 1e-4) -> np.ndarray:
        """``[[du/dx, du/dy], [dv/dx, dv/dy]]`` at ``X``, shape ``(N, 2, 2)`` (central differences)."""
        X = np.asarray(X, dtype=np.float64)
        g = np.empty((len(X), 2, 2))
        for j in range(2):
            e = np.zeros(2)
            e[j] = h
            g[:, :, j] = (self.displacement(X + e) - self.displacement(X - e)) / (2 * h)
        return g

    def forward(self, X: np.ndarray) -> np.ndarray:
        X = np.asarray(X, dtype=np.float64)
        return X + self.displacement(X)

    def inverse(self, x: np.ndarray, iterations: int = 30, tol: float = 1e-11) -> np.ndarray:
        """Material points ``X`` with ``X + u(X) = x`` (Newton's method, vectorised; each point stops once its
        residual is below ``tol``, so a few slow points, near a fold of the map, do not keep the whole frame
        iterating: tests/test_tracking_synthetic.py's squeezed grain rendered 23 -> 3 s)."""
        x = np.asarray(x, dtype=np.float64)
        X = x - self.displacement(x)
        todo = np.arange(len(x))
        for _ in range(iterations):
            r = X[todo] + self.displacement(X[todo]) - x[todo]
            going = np.max(np.abs(r), axis=1, initial=0.0) >= tol
            todo, r = todo[going], r[going]
            if len(todo) == 0:
                break
            # (I + grad u)^-1 r in closed form: numpy's batched solve of 2 x 2 systems took 60 % of a frame's
            # rendering (tests/test_sequence.py's pressed disk)
            Finv = inverse_2x2(deformation_gradient(self.gradient(X[todo])))
            X[todo] -= np.einsum("nij,nj->ni", Finv, r)
        return X


@dataclass(frozen=True)
class Affine(Field):
    """``u(X) = t + A (X - c)``: homogeneous deformation about ``center`` plus a translation."""

    A: tuple = ((0.0, 0.0), (0.0, 0.0))
    t: tuple = (0.0, 0.0)
    center: tuple = (0.0, 0.0)

    def displacement(self, X):
        X = np.asarray(X, dtype=np.float64)
        return np.asarray(self.t) + (X - np.asarray(self.center)) @ np.asarray(self.A).T

    def gradient(self, X, h=None):
        return np.broadcast_to(np.asarray(self.A, dtype=np.float64), (len(X), 2, 2)).copy()

    def inverse(self, x, iterations=None, tol=None):
        # component-wise: numpy's (N, 2) @ (2, 2) is several times slower on the big pixel grids renderers pass
        x = np.asarray(x, dtype=np.float64)
        (a, b), (c, d) = np.linalg.inv(np.eye(2) + np.asarray(self.A, dtype=np.float64))
        dx = x[..., 0] - (self.center[0] + self.t[0])
        dy = x[..., 1] - (self.center[1] + self.t[1])
        out = np.empty_like(x)
        out[..., 0] = a * dx + b * dy + self.center[0]
        out[..., 1] = c * dx + d * dy + self.center[1]
        return out


def translation(u: float, v: float) -> Affine:
    return Affine(t=(float(u), float(v)))


def rotation(angle_deg: float, *, center, scale=(1.0, 1.0), t=(0.0, 0.0)) -> Affine:
    """Stretch by ``scale = (sx, sy)`` along x and y, then rotate by ``angle_deg``, about ``center``, then
    translate by ``t``. With y pointing down, a positive angle turns clockwise on screen."""
    F = rotation_matrix(angle_deg) @ np.diag(np.asarray(scale, dtype=np.float64))
    return Affine(A=tuple(map(tuple, F - np.eye(2))), t=tuple(t), center=tuple(center))


@dataclass(frozen=True)
class Quadratic(Field):
    """Second-order field about ``center``: ``u_i = t_i + A_ij dX_j + 1/2 B_ijk dX_j dX_k``.

    ``B`` has shape (2, 2, 2) and must be symmetric in its last two indices.
    """

    t: tuple = (0.0, 0.0)
    A: tuple = ((0.0, 0.0), (0.0, 0.0))
    B: tuple = (((0.0, 0.0), (0.0, 0.0)), ((0.0, 0.0), (0.0, 0.0)))
    center: tuple = (0.0, 0.0)

    def displacement(self, X):
        d = np.asarray(X, dtype=np.float64) - np.asarray(self.center)
        B = np.asarray(self.B)
        return np.asarray(self.t) + d @ np.asarray(self.A).T + 0.5 * np.einsum("ijk,nj,nk->ni", B, d, d)

    def gradient(self, X, h=None):
        d = np.asarray(X, dtype=np.float64) - np.asarray(self.center)
        return np.asarray(self.A)[None] + np.einsum("ijk,nk->nij", np.asarray(self.B), d)


@dataclass(frozen=True)
class Sinusoid(Field):
    """``u_c(X) = amplitude * sin(2 pi (X_a - origin) / period)`` for component ``c`` along axis ``a``.

    ``component`` and ``axis`` are 0 for x and 1 for y.
    """

    amplitude: float = 0.35
    period: float = 64.0
    component: int = 0
    axis: int = 0
    origin: float = 0.0

    def displacement(self, X):
        X = np.asarray(X, dtype=np.float64)
        u = np.zeros_like(X)
        u[:, self.component] = self.amplitude * np.sin(
            2 * np.pi * (X[:, self.axis] - self.origin) / self.period
        )
        return u

    def gradient(self, X, h=None):
        X = np.asarray(X, dtype=np.float64)
        g = np.zeros((len(X), 2, 2))
        k = 2 * np.pi / self.period
        g[:, self.component, self.axis] = self.amplitude * k * np.cos(k * (X[:, self.axis] - self.origin))
        return g


# -------------------------------------------------------------------------------------------------- rendering
def _gauss_legendre(n: int) -> tuple[np.ndarray, np.ndarray]:
    nodes, weights = np.polynomial.legendre.leggauss(n)
    return nodes / 2.0, weights / 2.0  # on [-1/2, 1/2], weights summing to 1


def render(
    speckle: Speckle,
    shape: tuple[int, int],
    field: Field | None = None,
    *,
    origin: tuple[float, float] = (0.0, 0.0),
    quadrature: int = 4,
    noise: float = 0.0,
    bits: int | None = 8,
    seed: int | np.random.Generator = 0,
    block_rows: int = 256,
    region=None,
    outside: float = 10.0,
) -> np.ndarray:
    """Render the speckle as seen after the deformation ``field`` (None: the reference).

    Parameters
    ----------
    shape : (rows, cols)
        Image size.
    origin : (x, y)
        Coordinates of pixel ``[0, 0]``'s centre in the frame of ``field`` and ``speckle``.
    quadrature : int
        Gauss-Legendre points per axis over each pixel (the sensor integrates over the pixel).
    noise : float
        Standard deviation of additive Gaussian noise, in grey levels.
    bits : int or None
        Quantise to ``uint8`` (8) or ``uint16`` (16), clipping at the range; ``None`` returns float64.
    block_rows : int
        Rows rendered at a time (bounds memory for large images).
    region : callable, optional
        ``region(X) -> bool (M,)`` for material points ``X (M, 2)``: where False the material is absent
        and the sensor sees ``outside`` (a dark background); pixels on the edge are partially covered.
    outside : float
        Grey value where ``region`` is False.

    Returns
    -------
    ndarray of shape (rows, cols)
    """
    rows, cols = (int(s) for s in shape)
    rng = np.random.default_rng(seed)
    nodes, weights = _gauss_legendre(int(quadrature))
    qx, qy = np.meshgrid(nodes, nodes)
    qw = np.outer(weights, weights).ravel()
    out = np.empty((rows, cols), dtype=np.float64)
    evaluate = speckle._binned()
    jj = np.arange(cols, dtype=np.float64) + origin[0]
    for r0 in range(0, rows, block_rows):
        r1 = min(rows, r0 + block_rows)
        ii = np.arange(r0, r1, dtype=np.float64) + origin[1]
        Xc, Yc = np.meshgrid(jj, ii)
        acc = np.zeros(Xc.shape)
        for q in range(len(qw)):
            pts = np.column_stack([(Xc + qx.ravel()[q]).ravel(), (Yc + qy.ravel()[q]).ravel()])
            if field is not None:
                pts = field.inverse(pts)
            val = evaluate(pts[:, 0].copy(), pts[:, 1].copy()) + speckle.background
            if region is not None:
                val = np.where(region(pts), val, outside)
            acc += qw[q] * val.reshape(Xc.shape)
        out[r0:r1] = acc
    if noise > 0:
        out += rng.normal(0.0, noise, out.shape)
    if bits is None:
        return out
    if bits not in (8, 16):
        raise ValueError(f"bits={bits!r}: must be 8, 16 or None")
    top = 2**bits - 1
    return np.clip(np.rint(out), 0, top).astype(np.uint8 if bits == 8 else np.uint16)


def image_pair(
    shape: tuple[int, int],
    field: Field,
    *,
    noise: float = 0.0,
    bits: int | None = 8,
    seed: int = 0,
    speckle: Speckle | None = None,
    **speckle_options,
) -> tuple[np.ndarray, np.ndarray, Speckle]:
    """Reference and deformed images of one speckle, with independent noise in each.

    The speckle covers the image plus a margin wide enough for the material that moves in.
    """
    rows, cols = shape
    if speckle is None:
        m = 40.0 + 0.25 * max(rows, cols)
        speckle = make_speckle((-m, cols + m, -m, rows + m), seed=seed, **speckle_options)
    rng = np.random.default_rng(seed + 1)
    ref = render(speckle, shape, None, noise=noise, bits=bits, seed=rng)
    deformed = render(speckle, shape, field, noise=noise, bits=bits, seed=rng)
    return ref, deformed, speckle


def disk(center: tuple[float, float], radius: float):
    """A ``region`` for :func:`render`: the material disk of ``radius`` about ``center`` (frame-0 coordinates)."""
    c = np.asarray(center, dtype=np.float64)

    def inside(X: np.ndarray) -> np.ndarray:
        return np.hypot(X[:, 0] - c[0], X[:, 1] - c[1]) <= radius

    return inside
