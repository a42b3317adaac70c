"""Per-point and per-particle observables from a particle's DIC result.

Strain measures come from `dic.strain` (the one place their formulas live); this module adds the statistics of
the von Mises measure over a particle and the deformed boundary, i.e. the reference contour moved by the
measured displacement field. Positions and displacements are in px (DESIGN.md conventions: Lagrangian
``u(X) = x(X) - X`` given at reference points ``X``).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from dic.kernels.strain import boundary_affine_fits, continuous_weights
from dic.points import circle_fit, outward_normals
from dic.rotation import polar_rotation
from dic.status import Status
from dic.strain import deformation_gradient, green_lagrange, right_cauchy_green, von_mises
from metrics.config import (
    BOUNDARY_NEIGHBOURS,
    EDGE_FOLD_VERTICES,
    EDGE_HIDDEN_FRACTION,
    EDGE_SMOOTHING_PX,
    RIGID_CIRCLE_RMS_PX,
)
from metrics.geometry import as_polygon

logger = logging.getLogger(__name__)

__all__ = [
    "deformation_gradient",
    "right_cauchy_green",
    "green_lagrange",
    "von_mises",
    "von_mises_field",
    "valid_points",
    "StrainStats",
    "particle_strain",
    "frame_strain",
    "deformed_boundary",
    "field_outlines",
    "cell_areas",
    "edge_outline",
    "rigid_motion",
    "rigid_boundary",
]


def von_mises_field(grad: np.ndarray) -> np.ndarray:
    """The von Mises measure of ``C = F^T F`` at every point (dimensionless, 1 at rest).

    Parameters
    ----------
    grad : ndarray of shape (N, 2, 2)
        Displacement gradients ``[[du/dx, du/dy], [dv/dx, dv/dy]]``; NaN rows stay NaN.

    Returns
    -------
    ndarray of shape (N,)
        ``von_mises(right_cauchy_green(grad))`` (formula in `dic.strain.von_mises`).
    """
    return von_mises(right_cauchy_green(grad))


def valid_points(values: np.ndarray, status: np.ndarray | None = None) -> np.ndarray:
    """Boolean mask of the points that carry a measurement.

    Parameters
    ----------
    values : ndarray of shape (N, ...)
        Any per-point array (displacements, gradients); a point with a non-finite entry is invalid.
    status : ndarray of shape (N,), optional
        `dic.Status` codes; when given, only ``Status.CONVERGED`` points are valid.

    Returns
    -------
    ndarray of shape (N,), bool
    """
    v = np.asarray(values, dtype=np.float64)
    ok = np.all(np.isfinite(v.reshape(len(v), -1)), axis=1) if v.size else np.zeros(len(v), dtype=bool)
    if status is not None:
        st = np.asarray(status).ravel()
        if st.shape != (len(v),):
            raise ValueError(f"status must have shape ({len(v)},), got {st.shape}")
        ok &= st == Status.CONVERGED
    return ok


@dataclass(frozen=True)
class StrainStats:
    """Statistics of the von Mises measure over a set of points (dimensionless).

    Attributes
    ----------
    mean, std : float
        Mean and population standard deviation (``ddof=0``) over the valid points; NaN when none is valid.
    n_valid : int
        Points used.
    n_dropped : int
        Points left out (NaN values or a status other than converged).
    """

    mean: float
    std: float
    n_valid: int
    n_dropped: int
    #: what the points stand for when pooled (`frame_strain`): their total weight (None: one per point)
    weight: float | None = None


def particle_strain(grad: np.ndarray, *, status: np.ndarray | None = None,
                    weights: np.ndarray | None = None) -> StrainStats:
    """Mean and standard deviation of the von Mises measure of C over one particle.

    Parameters
    ----------
    grad : ndarray of shape (N, 2, 2)
        Displacement gradients at the particle's DIC points.
    status : ndarray of shape (N,), optional
        `dic.Status` codes; non-converged points are left out like NaN points.
    weights : ndarray of shape (N,), optional
        Each point's weight (`cell_areas`: the area it stands for); default one per point. Valid points of
        zero total weight fall back to equal weights.

    Returns
    -------
    StrainStats
    """
    g = np.asarray(grad, dtype=np.float64)
    if g.ndim != 3 or g.shape[1:] != (2, 2):
        raise ValueError(f"grad must have shape (N, 2, 2), got {g.shape}")
    ok = valid_points(g, status)
    vm = von_mises_field(g[ok])
    n = int(ok.sum())
    if n == 0:
        logger.warning("particle_strain: no valid point among %d", len(g))
        return StrainStats(float("nan"), float("nan"), 0, len(g))
    if weights is None:
        return StrainStats(float(vm.mean()), float(vm.std()), n, len(g) - n)
    w = np.asarray(weights, dtype=np.float64).ravel()
    if w.shape != (len(g),) or not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ValueError(f"weights must be {len(g)} finite values >= 0, got shape {w.shape}")
    w = w[ok]
    if not w.sum() > 0:
        w = np.ones(n)
    mean = float(np.sum(w * vm) / w.sum())
    return StrainStats(mean, float(np.sqrt(np.sum(w * (vm - mean) ** 2) / w.sum())), n, len(g) - n, float(w.sum()))


def cell_areas(points: np.ndarray, contour: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """The area each valid point stands for in the particle: the part of the polygon ``contour`` nearer to it
    than to any other valid point (its Voronoi cell clipped to the particle), 0 for the others.

    A particle's DIC points lie on a grid inside its mask eroded by ``grid.rim`` (`tracking.roi.dic_points`),
    so the outermost ones sit between ``rim`` and ``rim`` plus a grid step from its edge (3-10 px at the
    mechanical demo's 4 px/mm), and with one weight per point that band, where contacts strain a grain most,
    counts for little; with these weights the outer ring of points stands for it. Sampled on a grid of half the points' spacing (the median distance
    between nearest points, all of them): an interior point of a regular grid gets its square. On the 40-grain
    mechanical bench (`bench/bench_compaction_pipeline.py`), the worst |Δ⟨𝒞⟩| over 60 frames went 3.1e-3 -> 1.8e-3
    (kappa 0.5) and 1.2e-3 -> 1.1e-3 (kappa 1) at 4 px/mm, 1.8e-3 -> 1.9e-3 and 3.9e-4 -> 4.8e-4 at 10 px/mm;
    the fits of the σ_𝒞 slope came to agree with the truth's at 4 px/mm (2.3 and 2.1 sigma apart before).

    The samples and their nearest point among all ``points`` depend only on ``points`` and ``contour``, which
    a run's grain keeps from frame to frame: they are kept for the last `CELL_MEMO` particles (keyed by the
    arrays' bytes), and a call re-assigns only the samples whose nearest point is not valid. 71 ms for a
    2400-dpi grain's 10 000 points the first time, a few ms after.

    Parameters
    ----------
    points : ndarray of shape (N, 2)
        Reference points, px.
    contour : ndarray of shape (M, 2)
        The particle's reference contour, px.
    valid : ndarray of bool, shape (N,), optional

    Returns
    -------
    ndarray of shape (N,), px^2
    """
    X = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    ok = np.ones(len(X), bool) if valid is None else np.asarray(valid, bool).ravel()
    if ok.shape != (len(X),):
        raise ValueError(f"valid must have shape ({len(X)},), got {ok.shape}")
    out = np.zeros(len(X))
    idx = np.flatnonzero(ok)
    cells = _cell_samples(X, as_polygon(contour)) if len(idx) >= 2 else None
    if cells is None:
        out[idx] = 1.0
        return out
    samples, share, nearest, area = cells
    lost = ~ok[nearest]
    if lost.any():  # the samples of invalid points go to their nearest valid one
        nearest = nearest.copy()
        nearest[lost] = idx[cKDTree(X[idx]).query(samples[lost])[1]]
    out[:] = np.bincount(nearest, weights=share, minlength=len(X)) * area
    return out


#: particles whose `cell_areas` samples are kept (a run's grains: about 100, 1 MB each at 2400 dpi)
CELL_MEMO = 256
_cell_memo: dict = {}


def _cell_samples(X: np.ndarray, poly: np.ndarray):
    """The samples of `cell_areas` in ``poly`` (float32 (S, 2)), each one's share (1 inside, 0.5 on the edge,
    float32), its nearest point of ``X`` (int32) and a sample's area; None when there are none (memoised)."""
    import hashlib

    import cv2

    key = hashlib.blake2b(X.tobytes() + b"|" + poly.tobytes(), digest_size=16).digest()
    if key in _cell_memo:
        _cell_memo[key] = _cell_memo.pop(key)  # most recently used last
        return _cell_memo[key]
    tree = cKDTree(X)
    spacing = float(np.median(tree.query(X, k=2)[0][:, 1]))
    cells = None
    if spacing > 0:
        h = 0.5 * spacing
        lo = poly.min(axis=0)
        # the samples are the centres of an h grid's cells inside the polygon: OpenCV's scan fill, O(area) (a
        # point-in-polygon test per sample is O(area x vertices): 1 s for a 2400-dpi grain's 4 000-vertex
        # contour, and 0.2 s for the edge's cells alone)
        q = (poly - lo) / h - 0.5
        size = np.ceil(q.max(axis=0)).astype(int) + 2
        mask = np.zeros((size[1], size[0]), np.uint8)
        cv2.fillPoly(mask, [np.rint(q * 256).astype(np.int32)], 1, lineType=cv2.LINE_8, shift=8)
        # the fill takes every cell the edge crosses, about half of each inside: they count half
        inner = cv2.erode(mask, np.ones((3, 3), np.uint8))
        rr, cc = np.nonzero(mask)
        if len(rr):
            samples = (lo + (np.column_stack([cc, rr]) + 0.5) * h).astype(np.float32)
            share = np.where(inner[rr, cc] > 0, 1.0, 0.5).astype(np.float32)
            cells = (samples, share, tree.query(samples)[1].astype(np.int32), h * h)
    _cell_memo[key] = cells
    while len(_cell_memo) > CELL_MEMO:
        _cell_memo.pop(next(iter(_cell_memo)))
    return cells


def frame_strain(stats: Sequence[StrainStats]) -> StrainStats:
    """Pool per-particle statistics into those of all their points (e.g. the soft particles of a frame).

    The letter's ``<C>`` and ``σ_C`` of a frame: mean and population standard deviation over every valid
    point of the given particles, each point weighted equally, or by its weight where the statistics carry
    one (`particle_strain`'s ``weights``: give them for all particles or none; exact pooling of the
    per-particle weight, mean and variance). Particles without valid points contribute nothing.

    Parameters
    ----------
    stats : sequence of StrainStats

    Returns
    -------
    StrainStats
    """
    n = np.array([(s.n_valid if s.weight is None else s.weight) if s.n_valid > 0 else 0.0 for s in stats],
                 dtype=np.float64)
    use = n > 0
    dropped = int(sum(s.n_dropped for s in stats))
    if not np.any(use):
        return StrainStats(float("nan"), float("nan"), 0, dropped)
    m = np.array([s.mean for s in stats])[use]
    sd = np.array([s.std for s in stats])[use]
    n = n[use]
    mean = float(np.sum(n * m) / n.sum())
    var = float(np.sum(n * (sd**2 + (m - mean) ** 2)) / n.sum())
    weighted = any(s.weight is not None for s in stats)
    return StrainStats(mean, float(np.sqrt(var)), int(sum(s.n_valid for s in stats)), dropped,
                       float(n.sum()) if weighted else None)


def deformed_boundary(
    contour: np.ndarray,
    points: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    *,
    status: np.ndarray | None = None,
    n_neighbours: int = BOUNDARY_NEIGHBOURS,
    continuous: bool = False,
) -> np.ndarray:
    """Move a reference contour by a displacement field measured at scattered interior points.

    The displacement at each contour point is extrapolated from its ``n_neighbours`` nearest valid DIC
    points by a least-squares affine fit ``u(X) ≈ u_b + G (X - X_b)`` evaluated at the contour point
    ``X_b``. An affine field (rigid motion, homogeneous strain) is therefore reproduced exactly; a smooth
    field to second order in the neighbour spacing.

    With equal weights the fit jumps where the set of nearest points changes along the contour (0.3 px
    against a typical 0.008 px from vertex to vertex on a smooth field): a zigzag that lengthens the outline.
    ``continuous=True`` weights the ``n_neighbours`` nearest by ``(1 - (d / d_next)^2)^2``, ``d_next`` the
    distance to the next nearest, so that a point's weight falls to 0 as it leaves the set and the outline is
    as smooth as the field: the base that :func:`edge_outline` moves to the image's edge. The contacts are
    found on the equal-weight outline (`metrics.contacts`: its error at contacts is what the contact gap
    was measured on).

    Parameters
    ----------
    contour : ndarray of shape (M, 2)
        Reference boundary ``(x, y)``, px.
    points : ndarray of shape (N, 2)
        Reference positions of the particle's DIC points, px.
    u, v : ndarray of shape (N,)
        Displacements along x and y at ``points``, px. NaN points are left out.
    status : ndarray of shape (N,), optional
        `dic.Status` codes; only converged points are used.
    n_neighbours : int, default `metrics.config.BOUNDARY_NEIGHBOURS`
        Valid points per local fit (at least 3).

    Returns
    -------
    ndarray of shape (M, 2)
        Deformed boundary ``X_b + u(X_b)``, px.

    Raises
    ------
    ValueError
        Fewer than 3 valid points, or inconsistent shapes.

    Notes
    -----
    When a contour point's neighbours are (nearly) collinear the affine fit is under-determined and the
    minimum-norm least-squares solution is used (the gradient along the missing direction is set to zero).
    """
    return _extrapolated(contour, points, u, v, status, n_neighbours, (bool(continuous),))[0]


def field_outlines(
    contour: np.ndarray,
    points: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    *,
    status: np.ndarray | None = None,
    n_neighbours: int = BOUNDARY_NEIGHBOURS,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`deformed_boundary` with equal weights and with ``continuous=True``, from one neighbour search (the
    boundary a soft grain's contacts are found on, and the outline its edge is looked for from)."""
    equal, smooth = _extrapolated(contour, points, u, v, status, n_neighbours, (False, True))
    return equal, smooth


def _extrapolated(contour, points, u, v, status, n_neighbours, modes) -> list[np.ndarray]:
    """:func:`deformed_boundary` for each of ``modes`` (False: equal weights, True: continuous)."""
    X_b = as_polygon(contour)
    X = np.asarray(points, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != 2:
        raise ValueError(f"points must have shape (N, 2), got {X.shape}")
    disp = np.stack(
        [np.asarray(u, dtype=np.float64).ravel(), np.asarray(v, dtype=np.float64).ravel()], axis=1
    )
    if disp.shape[0] != X.shape[0]:
        raise ValueError(f"u and v must have {X.shape[0]} entries, got {disp.shape[0]}")
    ok = valid_points(disp, status) & np.all(np.isfinite(X), axis=1)
    n_ok = int(ok.sum())
    if n_ok < 3:
        raise ValueError(f"deformed_boundary needs at least 3 valid points, got {n_ok} of {len(X)}")
    if n_ok < len(X):
        logger.debug("deformed_boundary: %d of %d points invalid, left out", len(X) - n_ok, len(X))
    Xv, dv = X[ok], disp[ok]
    k = max(3, min(int(n_neighbours), n_ok))
    further = any(modes) and n_ok > k  # the (k+1)-th point, which the continuous weights need
    dist, idx = cKDTree(Xv).query(X_b, k=k + 1 if further else k, workers=-1)  # the same result on all cores
    idx = idx.reshape(len(X_b), -1)
    d = np.ascontiguousarray(dist.reshape(len(X_b), -1), dtype=np.float64)
    idx = np.ascontiguousarray(idx, dtype=np.int64)
    weighted = np.array([bool(c and further) for c in modes], dtype=np.uint8)
    # every contour point's fits, one per weighting, summed and solved in one kernel from one neighbour set
    # (dic.kernels.strain.boundary_affine_fits); the few ill-conditioned ones (collinear neighbours) by the
    # minimum-norm solution below
    vals, goods = boundary_affine_fits(X_b, Xv, dv, idx, d, k, weighted, NORMAL_RCOND)
    out = []
    for val, good, wt in zip(vals, goods, weighted, strict=True):
        bad = np.flatnonzero(~good)
        if len(bad):
            dx = Xv[idx[bad, :k]] - X_b[bad, None, :]  # (B, k, 2), relative to the contour point
            scale = np.maximum(np.sqrt(np.mean(np.sum(dx**2, axis=2), axis=1)), 1e-12)[:, None, None]
            A = np.concatenate([np.ones(dx.shape[:2] + (1,)), dx / scale], axis=2)  # (B, k, 3)
            b = dv[idx[bad, :k]]
            if wt:  # the kernel's weights
                sw = np.sqrt(continuous_weights(np.ascontiguousarray(d[bad]), k))[:, :, None]
                A, b = A * sw, b * sw
            val[bad] = _min_norm_values(A, b)
        out.append(X_b + val)
    return out


def edge_outline(outline: np.ndarray, offsets: np.ndarray, *, smoothing: float = EDGE_SMOOTHING_PX,
                 hidden: float = EDGE_HIDDEN_FRACTION) -> np.ndarray:
    """A predicted outline moved to the particle's visible edge: ``outline + t n`` along its outward normals.

    ``offsets`` are :func:`tracking.edges.edge_offsets` of ``outline`` (NaN where no edge was seen: a
    contact, a narrow neck). Across such a stretch the offset is ``hidden`` times the one interpolated
    linearly along the arc from the edges seen on both sides: the field's outline there (0) misses the bulge
    that the edges on both sides show, and the bulge carried across (1) pushes the outline into the
    neighbour it touches, further than the contact's facet (cut afterwards, :func:`metrics.contacts.
    facet_outlines`) can bring back; the truth lies between. Then the offsets are smoothed along the arc by a
    periodic Gaussian of ``smoothing`` px, as the segmentation smooths its contours (the speckle at the edge
    moves each crossing by ~0.1 px). Where the moved outline folds back (a segment's direction reversed against
    ``outline``'s), the offsets there and `EDGE_FOLD_VERTICES` either side count as hidden, and the outline is
    moved again (up to 3 times). Fewer than 3 offsets: the outline unchanged.

    Parameters
    ----------
    outline : ndarray of shape (M, 2)
        Closed outline ``(x, y)``, px (:func:`deformed_boundary` with ``continuous=True``).
    offsets : ndarray of shape (M,)
        Distance to the edge along each vertex's outward normal, px (> 0 outwards).
    smoothing : float
        Gaussian sigma along the arc, px (0: none).
    hidden : float
        Fraction of the interpolated offset given to the stretches without an edge
        (`metrics.config.EDGE_HIDDEN_FRACTION`).

    Returns
    -------
    ndarray of shape (M, 2)
    """
    p = as_polygon(outline)
    t = np.asarray(offsets, dtype=np.float64).ravel()
    if t.shape != (len(p),):
        raise ValueError(f"offsets must have shape ({len(p)},), got {t.shape}")
    q = _moved(p, t, smoothing, hidden)
    step = np.roll(p, -1, axis=0) - p
    for _ in range(3):  # an offset that folds the outline back is hidden (`metrics.config.EDGE_FOLD_VERTICES`)
        fold = np.sum((np.roll(q, -1, axis=0) - q) * step, axis=1) <= 0.0
        if not fold.any():
            break
        bad = np.zeros(len(t), bool)
        for shift in range(-EDGE_FOLD_VERTICES, EDGE_FOLD_VERTICES + 2):  # segment i joins vertices i, i + 1
            bad |= np.roll(fold, shift)
        t = np.where(bad, np.nan, t)
        q = _moved(p, t, smoothing, hidden)
    return q


def _moved(p: np.ndarray, t: np.ndarray, smoothing: float, hidden: float) -> np.ndarray:
    """:func:`edge_outline`'s outline for offsets ``t`` (before the fold check)."""
    from scipy.ndimage import gaussian_filter1d

    ok = np.isfinite(t)
    if ok.sum() < 3:
        return p
    seg = np.hypot(*(np.roll(p, -1, axis=0) - p).T)
    arc = np.concatenate([[0.0], np.cumsum(seg)[:-1]])
    length = float(seg.sum())
    known = arc[ok]
    tf = np.interp(arc, np.concatenate([known - length, known, known + length]), np.tile(t[ok], 3))
    tf[~ok] *= float(hidden)
    if smoothing > 0 and length > 0:
        tf = gaussian_filter1d(tf, smoothing * len(p) / length, mode="wrap")
    return p + tf[:, None] * outward_normals(p)


#: the boundary fits (`dic.kernels.strain.boundary_affine_fits`) solve their normal equations where this bound on
#: their reciprocal condition number holds (then they lose at most 8 of the 16 digits); the others (collinear
#: neighbours) take the minimum-norm least-squares solution (`_min_norm_values`)
NORMAL_RCOND = 1e-8


def _min_norm_values(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row 0 of the minimum-norm least-squares solutions of ``A[m] c = b[m]`` (``A`` (M, k, 3), ``b`` (M, k,
    2)): the fitted value at each contour point whose fit is ill-conditioned."""
    return (np.linalg.pinv(A, rcond=1e-8) @ b)[:, 0, :]


def rigid_motion(
    points: np.ndarray, u: np.ndarray, v: np.ndarray, *, status: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The least-squares rigid motion ``x = c' + R (X - c)`` of a particle's measured displacement field.

    The rotation ``R`` and translation minimise ``sum |X + u(X) - (c' + R (X - c))|^2`` over the valid points
    (2-D Procrustes without scaling: the angle of the cross-covariance), ``c`` and ``c'`` the centroids of the
    valid reference and deformed points.

    Parameters
    ----------
    points : ndarray of shape (N, 2)
        Reference positions, px.
    u, v : ndarray of shape (N,)
        Displacements, px; NaN points are left out.
    status : ndarray of shape (N,), optional
        `dic.Status` codes; only converged points are used.

    Returns
    -------
    R : ndarray of shape (2, 2)
    c, c_def : ndarray of shape (2,)

    Raises
    ------
    ValueError
        Fewer than 2 valid points, or inconsistent shapes.
    """
    X = np.asarray(points, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != 2:
        raise ValueError(f"points must have shape (N, 2), got {X.shape}")
    disp = np.stack([np.asarray(u, dtype=np.float64).ravel(), np.asarray(v, dtype=np.float64).ravel()], axis=1)
    if disp.shape[0] != X.shape[0]:
        raise ValueError(f"u and v must have {X.shape[0]} entries, got {disp.shape[0]}")
    ok = valid_points(disp, status) & np.all(np.isfinite(X), axis=1)
    if int(ok.sum()) < 2:
        raise ValueError(f"rigid_motion needs at least 2 valid points, got {int(ok.sum())} of {len(X)}")
    P, Q = X[ok], X[ok] + disp[ok]
    c, c_def = P.mean(axis=0), Q.mean(axis=0)
    a, b = P - c, Q - c_def
    # the least-squares rotation of a onto b: the polar angle of sum b a^T
    return polar_rotation(b.T @ a), c, c_def


def rigid_outline(contour: np.ndarray, max_rms: float = RIGID_CIRCLE_RMS_PX) -> np.ndarray:
    """A rigid grain's reference outline: the least-squares circle of its contour (algebraic fit), sampled at
    the contour's own vertex angles, where the contour lies within ``max_rms`` px RMS of it; else the contour.

    A rigid body keeps its shape, so its outline is best estimated from the whole contour at once. The segmented
    contour of a speckled disk wanders about the true circle by +-0.15-0.3 px, slowly along the edge (the
    speckle there moves the half-level crossing; smoothing along the arc barely helps), and two touching rigid
    grains showed gaps of up to 0.29 px, beyond `metrics.config.CONTACT_GAP_PX`: 3-4 contacts in every heavy
    frame of the 40-grain kappa 0.5 bench at 4 px/mm, all of them missed. A grain that is not a circle to that
    tolerance keeps its contour."""
    c = as_polygon(contour)
    if len(c) < 8 or not max_rms > 0:
        return c
    mean = c.mean(axis=0)
    fit = circle_fit(c - mean)  # centred: well conditioned
    if fit is None:
        return c
    centre, r = fit
    d = c - mean - centre
    if np.sqrt(np.mean((np.hypot(d[:, 0], d[:, 1]) - r) ** 2)) > max_rms:
        return c
    theta = np.arctan2(d[:, 1], d[:, 0])
    return mean + centre + r * np.column_stack([np.cos(theta), np.sin(theta)])


def rigid_boundary(
    contour: np.ndarray, points: np.ndarray, u: np.ndarray, v: np.ndarray, *, status: np.ndarray | None = None
) -> np.ndarray:
    """Move a rigid particle's reference contour by the rigid motion of its whole measured field.

    A rigid grain does not deform, so its deformed boundary is its reference contour carried by one rigid
    motion (:func:`rigid_motion`) fitted to every valid point: the noise of the points averages out over the
    grain (the local affine extrapolation of :func:`deformed_boundary` carries the noise of the few points near
    the edge, amplified by the distance to it: 0.05-0.1 px at the demo's contacts), and the boundary error is
    the reference contour's.

    Parameters
    ----------
    contour : ndarray of shape (M, 2)
        Reference boundary, px.
    points, u, v, status
        As :func:`rigid_motion`.

    Returns
    -------
    ndarray of shape (M, 2)
        Deformed boundary, px.
    """
    R, c, c_def = rigid_motion(points, u, v, status=status)
    return c_def + (as_polygon(contour) - c) @ R.T
