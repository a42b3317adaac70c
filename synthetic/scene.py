"""A synthetic granular packing compressed by a piston, with the exact motion of every particle.

The scene imitates the letter's experiment seen from below: bidisperse disks (20 and 30 mm by default), some
soft and some rigid, each with its own speckle, on a dark background, in a box whose right wall (the
piston) advances ``piston_step_mm`` per step. It is kinematic, not mechanical: the motion is chosen so that
particles never overlap, and it is known exactly.

Packing
    Disks settle under gravity towards the floor (+y) in an overdamped soft-disk relaxation, then relax
    without gravity until no two overlap; contacts of the settled pile end up touching (gaps of a few
    micrometres). These disks are the *slots*.
Motion at step ``k``
    The piston squeezes the box along x about the left wall: ``S_k = diag(s_k, 1)``,
    ``s_k = (W - k * step) / W``. A slot centre ``c`` moves to ``S_k c``. Every particle also turns by its own
    angle ``theta_i(k)`` (a steady rate plus a random walk).

    - rigid particle: ``x = S_k c + R(theta) (X - c)`` with its slot's radius. Rigid particles are chosen
      so that none touches another rigid one or a side wall where possible (a greedy independent set of the
      contact graph); one that does gets its slot's radius times ``s_min`` (the last step's squeeze).
    - soft particle: ``x = S_k c + lambda S_k R(theta) (X - c)``. With ``lambda = 1`` it fills its slot's
      image exactly (an affine map keeps tangency), so touching soft particles stay touching; next to a
      rigid particle (which sticks out of its squeezed slot by up to ``(1 - s_k) r``) ``lambda < 1`` is the
      largest isotropic shrink that keeps them apart. ``F = lambda S_k R(theta) = R(theta) U`` with
      ``U = lambda R^T S_k R`` symmetric: the polar rotation is ``theta``.

    So every particle touches its neighbours in the reference frame, and nothing ever overlaps.
Rendering
    Each particle is rendered only inside its deformed bounding box, by row blocks: pixels whose centre maps
    back inside the reference disk take the particle's analytic speckle (:func:`synthetic.speckle.render` with the
    particle's :class:`synthetic.speckle.Affine` field); the edge is anti-aliased with the signed distance to the
    deformed boundary. Large frames go to a tiled BigTIFF one tile row at a time (:meth:`Scene.write`).
Kinds
    Soft and rigid particles have speckles of different mean grey level: the default speckle ``background``
    is 175 for soft and 125 for rigid particles (same bright blobs, +25 to +55), on a background of 10. The
    segmentation's default kind rule ("rigid = the darker class") therefore classifies them.

Coordinates are pixels, ``(x, y)`` with ``y`` down; angles in degrees, positive clockwise on screen (y down),
as in :func:`synthetic.speckle.rotation`.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dic.frames import write_tiled_tiff
from dic.rotation import rotation_matrix
from synthetic.speckle import Affine, Speckle, make_speckle, render

__all__ = ["SpeckleStyle", "Pose", "Scene", "make_scene"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class SpeckleStyle:
    """Speckle of one particle kind (in pixels and grey levels), see :func:`synthetic.speckle.make_speckle`."""

    background: float
    density: float = 0.03
    radius: tuple[float, float] = (1.2, 2.2)
    amplitude: tuple[float, float] = (25.0, 55.0)


_NOISE_ROWS = 64
SOFT_STYLE = SpeckleStyle(background=175.0)
RIGID_STYLE = SpeckleStyle(background=125.0)


@dataclass(frozen=True)
class Pose:
    """Exact state of every particle at one step.

    Attributes
    ----------
    centroid : ndarray of shape (N, 2)
        Particle centroids ``(x, y)`` in px (the image of the reference centroid).
    translation : ndarray of shape (N, 2)
        ``centroid - reference centroid``.
    angle : ndarray of shape (N,)
        Rotation in degrees (polar rotation of ``F`` for soft particles).
    F : ndarray of shape (N, 2, 2)
        Deformation gradient about the centroid (a rotation for rigid particles).
    """

    centroid: np.ndarray
    translation: np.ndarray
    angle: np.ndarray
    F: np.ndarray


@dataclass(frozen=True, eq=False)
class Scene:
    """A compressed bidisperse packing; build it with :func:`make_scene`.

    Attributes
    ----------
    shape : (int, int)
        Frame size ``(rows, cols)``.
    px_per_mm : float
        Scale.
    centers : ndarray of shape (N, 2)
        Reference centroids in px.
    radii : ndarray of shape (N,)
        Disk radii in px.
    kinds : tuple of str
        ``"soft"`` or ``"rigid"`` per particle.
    angles : ndarray of shape (n_steps + 1, N)
        Rotation of every particle at every step, degrees (row 0 is zero).
    squeeze : ndarray of shape (n_steps + 1,)
        ``s_k``, the box's x-scale at every step.
    shrink : ndarray of shape (n_steps + 1, N)
        ``lambda`` of every soft particle at every step (1 for rigid ones).
    """

    shape: tuple[int, int]
    px_per_mm: float
    box_px: tuple[float, float, float, float]  # x_left, y_top, width, height of the box (px)
    centers: np.ndarray
    radii: np.ndarray
    kinds: tuple[str, ...]
    angles: np.ndarray
    squeeze: np.ndarray
    shrink: np.ndarray
    styles: dict = field(default_factory=lambda: {"soft": SOFT_STYLE, "rigid": RIGID_STYLE})
    background: float = 10.0
    noise: float = 2.0
    seed: int = 0

    # ------------------------------------------------------------------------------------------ truth
    @property
    def n_particles(self) -> int:
        return len(self.radii)

    @property
    def n_steps(self) -> int:
        return len(self.squeeze) - 1

    @property
    def rigid(self) -> np.ndarray:
        """Boolean ``(N,)``: True for rigid particles."""
        return np.array([k == "rigid" for k in self.kinds])

    def pose(self, step: int) -> Pose:
        """Exact centroids, rotations and deformation gradients at ``step`` (0 = reference)."""
        s = float(self.squeeze[step])
        x_left = self.box_px[0]
        c = self.centers
        new = np.column_stack([x_left + s * (c[:, 0] - x_left), c[:, 1]])
        R = rotation_matrix(self.angles[step])
        F = R.copy()
        soft = ~self.rigid
        F[soft] = self.shrink[step][soft, None, None] * (np.diag([s, 1.0])[None] @ R[soft])
        return Pose(new, new - c, self.angles[step].copy(), F)

    def field(self, particle: int, step: int, pose: Pose | None = None) -> Affine:
        """The map reference -> frame ``step`` of one particle, as a :class:`synthetic.speckle.Affine` field
        (``pose``: ``self.pose(step)`` when the caller has it already)."""
        p = self.pose(step) if pose is None else pose
        A = p.F[particle] - np.eye(2)
        return Affine(
            A=tuple(map(tuple, A)), t=tuple(p.translation[particle]), center=tuple(self.centers[particle])
        )

    def speckle(self, particle: int) -> Speckle:
        """The particle's own speckle (reproducible), restricted to blobs centred inside its disk."""
        style = self.styles[self.kinds[particle]]
        cx, cy = self.centers[particle]
        r = float(self.radii[particle])
        pad = 4.0 * style.radius[1]
        sp = make_speckle(
            (cx - r - pad, cx + r + pad, cy - r - pad, cy + r + pad),
            density=style.density,
            radius=style.radius,
            amplitude=style.amplitude,
            background=style.background,
            seed=np.random.default_rng([self.seed, 7919, particle]),
        )
        keep = np.hypot(sp.centers[:, 0] - cx, sp.centers[:, 1] - cy) <= r
        return sp.select(keep)

    # -------------------------------------------------------------------------------------- rendering
    def _extent(self, F: np.ndarray, r: float) -> tuple[float, float]:
        return r * float(np.hypot(F[0, 0], F[0, 1])), r * float(np.hypot(F[1, 0], F[1, 1]))

    def _render_band(
        self, step: int, r0: int, r1: int, pose: Pose, speckles: dict, quadrature: int, block_rows: int
    ) -> np.ndarray:
        """Noise-free float32 band ``[r0:r1, :]`` of frame ``step``."""
        cols = self.shape[1]
        band = np.full((r1 - r0, cols), self.background, dtype=np.float32)
        for i in range(self.n_particles):
            F = pose.F[i]
            cx, cy = pose.centroid[i]
            r = float(self.radii[i])
            ex, ey = self._extent(F, r)
            y0, y1 = max(r0, int(np.floor(cy - ey - 1))), min(r1, int(np.ceil(cy + ey + 1)) + 1)
            x0, x1 = max(0, int(np.floor(cx - ex - 1))), min(cols, int(np.ceil(cx + ex + 1)) + 1)
            if y1 <= y0 or x1 <= x0:
                continue
            fld = self.field(i, step, pose)
            Finv = np.linalg.inv(F)
            sp = speckles.get(i)
            if sp is None:
                sp = speckles[i] = self.speckle(i)
            # keep only the blobs that can reach these rows
            reach = sp.cutoff * float(sp.sigma.max(initial=1.0)) * float(np.linalg.norm(F, 2)) + 2.0
            fy = fld.forward(sp.centers)[:, 1] if len(sp.centers) else np.empty(0)
            sub = sp.select((fy > y0 - reach) & (fy < y1 + reach))
            for b0 in range(y0, y1, block_rows):
                b1 = min(y1, b0 + block_rows)
                xx, yy = np.meshgrid(np.arange(x0, x1, dtype=np.float64), np.arange(b0, b1, dtype=np.float64))
                dx, dy = xx - (cx), yy - (cy)
                Xx = Finv[0, 0] * dx + Finv[0, 1] * dy  # reference offset from the centre
                Xy = Finv[1, 0] * dx + Finv[1, 1] * dy
                rho = np.maximum(np.hypot(Xx, Xy), 1e-12)
                # |grad_x rho| = |F^-T n|: signed distance to the deformed edge in px
                g = np.hypot(Xx * Finv[0, 0] + Xy * Finv[1, 0], Xx * Finv[0, 1] + Xy * Finv[1, 1]) / rho
                g = np.maximum(g, 1e-12)  # the pixel at the very centre: coverage 1 either way
                cov = np.clip((r - rho) / g + 0.5, 0.0, 1.0)
                hit = np.nonzero(cov.any(axis=0))[0]
                if hit.size == 0:
                    continue
                a0, a1 = int(hit[0]), int(hit[-1]) + 1
                cov = cov[:, a0:a1]
                img = render(
                    sub,
                    (b1 - b0, a1 - a0),
                    fld,
                    origin=(x0 + a0, b0),
                    quadrature=quadrature,
                    bits=None,
                    block_rows=block_rows,
                )
                view = band[b0 - r0 : b1 - r0, x0 + a0 : x0 + a1]
                view *= (1.0 - cov).astype(np.float32)
                view += (cov * img).astype(np.float32)
        return band

    def _bands(
        self, step: int, band_rows: int, quadrature: int, block_rows: int
    ) -> Iterator[tuple[int, np.ndarray]]:
        if band_rows % _NOISE_ROWS:
            raise ValueError(f"band_rows={band_rows}: must be a multiple of {_NOISE_ROWS}")
        pose = self.pose(step)
        speckles: dict[int, Speckle] = {}
        for r0 in range(0, self.shape[0], band_rows):
            r1 = min(self.shape[0], r0 + band_rows)
            band = self._render_band(step, r0, r1, pose, speckles, quadrature, block_rows)
            # forget speckles of particles entirely above the next band
            for i in list(speckles):
                ey = self._extent(pose.F[i], float(self.radii[i]))[1]
                if pose.centroid[i, 1] + ey + 2 < r1:
                    del speckles[i]
            if self.noise > 0:
                # noise drawn per chunk of _NOISE_ROWS rows: the frame does not depend on the band size
                for c0 in range(r0, r1, _NOISE_ROWS):
                    c1 = min(r1, c0 + _NOISE_ROWS)
                    rng = np.random.default_rng([self.seed, 104729, step, c0 // _NOISE_ROWS])
                    band[c0 - r0 : c1 - r0] += self.noise * rng.standard_normal(
                        (c1 - c0, band.shape[1]), dtype=np.float32
                    )
            yield r0, band

    @staticmethod
    def _quantise(a: np.ndarray, dtype: np.dtype) -> np.ndarray:
        top = np.iinfo(dtype).max
        return np.clip(np.rint(a), 0, top).astype(dtype)

    def render(self, step: int, *, quadrature: int = 1, bits: int = 8, band_rows: int = 256) -> np.ndarray:
        """The whole frame ``step`` as ``uint8``/``uint16`` (for frames that fit in memory).

        Parameters
        ----------
        quadrature : int
            Gauss-Legendre points per axis over each pixel for the speckle (1: its value at the pixel
            centre; the edges are anti-aliased analytically either way).
        bits : {8, 16}
            Output depth (16 bits scales grey levels by 257).
        band_rows : int
            Rows rendered at a time (a multiple of 64). The result does not depend on it: it equals
            :meth:`write`'s frame for the same ``quadrature``.
        """
        dtype = np.uint8 if bits == 8 else np.uint16
        scale = 1.0 if bits == 8 else 257.0
        out = np.empty(self.shape, dtype=dtype)
        for r0, band in self._bands(step, band_rows, quadrature, band_rows):
            out[r0 : r0 + len(band)] = self._quantise(band * scale, dtype)
        return out

    def write(
        self,
        step: int,
        path: str | os.PathLike,
        *,
        tile: int = 512,
        compression: str | None = None,
        quadrature: int = 1,
        bits: int = 8,
    ) -> Path:
        """Render frame ``step`` straight to a tiled BigTIFF, one tile row at a time.

        Memory is one float32 band of ``tile`` rows plus one particle row block: a 500 Mpx frame never
        exists in memory, as floats or otherwise.

        Parameters
        ----------
        path : path
            Output file (written as ``path.part`` and renamed when complete).
        tile : int
            Tile side in px, a multiple of 64.
        compression : str or None
            tifffile compression (``"zlib"``, ``"lzw"``, ``"zstd"``...), None for raw tiles.
        quadrature, bits
            As in :meth:`render`.
        """
        dtype = np.uint8 if bits == 8 else np.uint16
        scale = 1.0 if bits == 8 else 257.0
        cols = self.shape[1]

        def tiles() -> Iterator[np.ndarray]:
            for r0, band in self._bands(step, tile, quadrature, 256):
                logger.debug("frame %d: rows %d-%d rendered", step, r0, r0 + len(band))
                for c0 in range(0, cols, tile):
                    yield self._quantise(band[:, c0 : c0 + tile] * scale, dtype)

        desc = f"synthetic.scene step={step} px_per_mm={self.px_per_mm} n={self.n_particles} seed={self.seed}"
        return write_tiled_tiff(
            path, self.shape, tiles(), dtype=dtype, tile=tile, compression=compression, description=desc
        )


# ------------------------------------------------------------------------------------------------ packing
def _pack(
    width: float,
    height: float,
    radii_choices: tuple[float, float],
    n_max: int | None,
    rng: np.random.Generator,
    fill: float = 0.86,
    iterations: int = 3000,
) -> tuple[np.ndarray, np.ndarray]:
    """Disks settled by gravity in the box ``[0, width] x [0, height]`` (y down, floor at ``y = height``).

    Overdamped soft-disk relaxation: disks start at random (non-overlapping) in a box twice as tall, settle
    under gravity with a linear overlap repulsion, then relax without gravity until the overlaps vanish
    (the settled contacts end up touching). Disks sticking out of the top are dropped, and finally every
    centre distance is checked to be at least the sum of radii (radii are scaled down by the tiny residual).
    """
    mean_area = np.pi * np.mean(np.square(radii_choices))
    n = int(np.ceil(fill * width * height / mean_area)) + 2
    if n_max is not None:
        n = min(n, int(n_max) + 4)
    r = rng.choice(np.asarray(radii_choices, dtype=np.float64), n)
    pos = np.empty((n, 2))
    placed = 0
    for _ in range(200 * n):
        if placed == n:
            break
        p = np.array(
            [rng.uniform(r[placed], width - r[placed]), rng.uniform(-1.5 * height, height - r[placed])]
        )
        if placed and np.any(np.hypot(*(pos[:placed] - p).T) < r[:placed] + r[placed]):
            continue
        pos[placed] = p
        placed += 1
    pos, r = pos[:placed], r[:placed]
    rmax = float(np.max(radii_choices))
    for it in range(2 * iterations):
        d = pos[:, None, :] - pos[None, :, :]
        dist = np.hypot(d[..., 0], d[..., 1])
        np.fill_diagonal(dist, np.inf)
        over = np.maximum(r[:, None] + r[None, :] - dist, 0.0)
        step = 0.4 * np.sum((over / dist)[..., None] * d, axis=1)
        if it < iterations:
            step[:, 1] += 0.01 * rmax
        pos += step
        pos[:, 0] = np.clip(pos[:, 0], r, width - r)
        pos[:, 1] = np.minimum(pos[:, 1], height - r)
    keep = pos[:, 1] - r >= 0
    if n_max is not None:
        keep &= np.cumsum(keep) <= n_max
    pos, r = pos[keep], r[keep]
    d = np.hypot(*(pos[:, None, :] - pos[None, :, :]).transpose(2, 0, 1))
    np.fill_diagonal(d, np.inf)
    ratio = float(min(1.0, np.min(d / (r[:, None] + r[None, :]), initial=1.0)))
    return pos, r * ratio * (1.0 - 1e-9)


def _choose_rigid(
    c: np.ndarray, r: np.ndarray, width: float, n_rigid: int, s_min: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Rigid set (greedy random independent set of the contact graph, away from the side walls first)."""
    n = len(r)
    d = np.hypot(*(c[:, None, :] - c[None, :, :]).transpose(2, 0, 1))
    np.fill_diagonal(d, np.inf)
    near = d - (r[:, None] + r[None, :]) < 1e-2 * r.max()
    on_wall = (c[:, 0] - r < 1e-2 * r.max()) | (c[:, 0] + r > width - 1e-2 * r.max())
    rigid = np.zeros(n, dtype=bool)
    order = rng.permutation(n)
    for i in order:
        if rigid.sum() == n_rigid:
            break
        if not on_wall[i] and not (near[i] & rigid).any():
            rigid[i] = True
    for i in order:  # not enough room: the rest touch another rigid particle or a wall
        if rigid.sum() == n_rigid:
            break
        rigid[i] = True
    r = r.copy()
    crowded = rigid & (on_wall | (near & rigid[None, :]).any(axis=1))
    r[crowded] *= s_min * (1.0 - 1e-9)
    return rigid, r


def _soft_shrink(c: np.ndarray, r: np.ndarray, rigid: np.ndarray, squeeze: np.ndarray) -> np.ndarray:
    """Largest ``lambda <= 1`` per soft particle and step keeping it off every rigid particle (bisection)."""
    n = len(r)
    lam = np.ones((len(squeeze), n))
    t = np.linspace(0.0, 2.0 * np.pi, 720, endpoint=False)
    ring = np.column_stack([np.cos(t), np.sin(t)])
    gap = 1e-4 * float(r.max())
    d = np.hypot(*(c[:, None, :] - c[None, :, :]).transpose(2, 0, 1))
    for k, s in enumerate(squeeze):
        if s >= 1.0:
            continue  # the reference: slots touch at most
        S = np.array([s, 1.0])
        cs = c * S
        for j in np.nonzero(~rigid)[0]:
            nb = np.nonzero(rigid & (d[j] < r + r[j] + 0.1 * r.max()))[0]
            if nb.size == 0:
                continue

            def clear(lmb: float, j=j, nb=nb, S=S, cs=cs) -> bool:
                pts = cs[j] + lmb * r[j] * ring * S
                dist = np.hypot(*(pts[:, None, :] - cs[nb][None, :, :]).transpose(2, 0, 1))
                return bool(np.all(dist >= r[nb][None, :] + gap))

            if clear(1.0):
                continue
            lo, hi = 0.5, 1.0
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if clear(mid) else (lo, mid)
            lam[k, j] = lo
    return lam


def make_scene(
    *,
    px_per_mm: float = 5.0,
    box_mm: tuple[float, float] = (170.0, 120.0),
    diameters_mm: tuple[float, float] = (20.0, 30.0),
    rigid_fraction: float = 0.3,
    n_particles: int | None = None,
    n_steps: int = 10,
    piston_step_mm: float = 0.5,
    rotation_rate_deg: float = 0.4,
    rotation_jitter_deg: float = 0.1,
    margin_mm: float = 4.0,
    background: float = 10.0,
    noise: float = 2.0,
    styles: dict | None = None,
    seed: int = 0,
) -> Scene:
    """Build a compressed bidisperse packing.

    Parameters
    ----------
    px_per_mm : float
        Scale. The letter's box (270 x 202 mm) at 94.5 px/mm (2400 dpi) is ~25 500 x 19 100 px (~490 Mpx).
    box_mm : (width, height)
        Box in mm; the piston is its right wall, the floor is at the bottom (largest y).
    diameters_mm : (float, float)
        The two particle diameters (chosen with equal probability).
    rigid_fraction : float
        Fraction of rigid particles (the letter's ``1 - kappa``). Up to ~0.3 they can all be placed
        without touching each other, so every particle touches its neighbours in the reference.
    n_particles : int or None
        Stop after this many; ``None`` fills the box.
    n_steps : int
        Compression steps after the reference (frames ``0 ... n_steps``).
    piston_step_mm : float
        Piston advance per step.
    rotation_rate_deg, rotation_jitter_deg : float
        Each particle turns ``U(-rate, rate)`` degrees per step plus ``N(0, jitter)``.
    margin_mm : float
        Dark border around the box in the frame.
    background, noise : float
        Grey level between particles and Gaussian noise (grey levels).
    styles : dict or None
        ``{"soft": SpeckleStyle, "rigid": SpeckleStyle}`` to replace the defaults.
    seed : int
        Everything (packing, kinds, rotations, speckles, noise) follows from it.

    Returns
    -------
    Scene
    """
    rng = np.random.default_rng(seed)
    W, H = (float(v) for v in box_mm)
    total = piston_step_mm * n_steps
    if total >= W:
        raise ValueError(f"piston travel {total} mm >= box width {W} mm")
    centres_mm, r_mm = _pack(W, H, (diameters_mm[0] / 2, diameters_mm[1] / 2), n_particles, rng)
    n = len(r_mm)
    n_rigid = int(round(rigid_fraction * n))
    squeeze = (W - piston_step_mm * np.arange(n_steps + 1)) / W
    s_min = float(squeeze[-1])
    rigid, r_mm = _choose_rigid(centres_mm, r_mm, W, n_rigid, s_min, rng)
    shrink = _soft_shrink(centres_mm, r_mm, rigid, squeeze)
    ppm = float(px_per_mm)
    margin = margin_mm * ppm
    x_left, y_top = margin - 0.5, margin - 0.5
    centers = np.column_stack([x_left + centres_mm[:, 0] * ppm, y_top + centres_mm[:, 1] * ppm])
    radii = r_mm * ppm
    rate = rng.uniform(-rotation_rate_deg, rotation_rate_deg, n)
    incr = rate[None] + rng.normal(0.0, rotation_jitter_deg, (n_steps, n))
    angles = np.vstack([np.zeros(n), np.cumsum(incr, axis=0)])
    shape = (int(np.ceil(H * ppm + 2 * margin)), int(np.ceil(W * ppm + 2 * margin)))
    kinds = tuple("rigid" if k else "soft" for k in rigid)
    logger.info("scene: %d particles (%d rigid) in %s px, %d steps", n, n_rigid, shape, n_steps)
    return Scene(
        shape=shape,
        px_per_mm=ppm,
        box_px=(x_left, y_top, W * ppm, H * ppm),
        centers=centers,
        radii=radii,
        kinds=kinds,
        angles=angles,
        squeeze=squeeze,
        shrink=shrink,
        styles=dict(styles) if styles else {"soft": SOFT_STYLE, "rigid": RIGID_STYLE},
        background=float(background),
        noise=float(noise),
        seed=int(seed),
    )
