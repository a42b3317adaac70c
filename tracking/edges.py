"""A particle's visible edge in a deformed frame, found along the normals of its predicted outline.

The deformed boundary a run computes first (:func:`metrics.deformed_boundary`) is the reference contour moved
by the DIC field, extrapolated from points a rim and half a subset inside the grain: it follows the grain's
motion and smooth strain, but not what happens in the last millimetre. Under heavy load a soft grain bulges
between its contacts and flattens against its neighbours there. On the 40-grain mechanical bench at 4 px/mm
(frame 60, P ~ 31 kPa) the extrapolated outline lies 0.2-1.1 px inside the true boundary along its free
edges and 0.3-2 px beyond it at contacts, and the soft grains' mean asphericity comes out 7.5e-3 above the
truth. Where the grain meets the background the image shows the edge itself. :func:`edge_offsets` finds it
along each vertex's outward normal, at the particle's half level, as the segmentation of the reference
places its contour (:func:`tracking.segment._half_level`):

1. the grey profile along the normal (bilinear, every ``step`` px over ``+-(reach + 3.5)`` px);
2. an edge, within ``+-reach`` px of the outline: the profile falls below ``threshold`` there, having stayed
   above it over the ``INSIDE_PX`` before and staying below it over the ``BACKGROUND_PX`` after (background,
   not a gap to a neighbour narrower than that); of several, the one nearest to the predicted outline;
3. the half level: midway between the grey just inside the edge (0.75 px in, extrapolated linearly from the
   means over 1-2 and 2-3 px inside with the segmentation's weights: the demo's speckle thins out towards the
   edge; per vertex, where the segmentation takes one level per particle) and the background (the median over
   the particle's edges of the mean 2-3.5 px outside); the edge is where the profile crosses it, within 1 px
   of the crossing of step 2.

A vertex whose normal meets no such edge (a contact: another particle, not background, lies beyond it; the
window's border; a neck narrower than ``BACKGROUND_PX``) has no offset (NaN). The offsets are a measurement;
:func:`metrics.fields.edge_outline` turns them into an outline, and the contacts' facets are cut by
:func:`metrics.contacts.facet_outlines`.

Bright particles on a dark background; ``sign=-1`` for dark ones (``segmentation.dark_particles``).
"""

from __future__ import annotations

import numba
import numpy as np

from dic.points import outward_normals

__all__ = ["edge_offsets", "EDGE_REACH_PX"]

#: how far along each normal the edge is looked for, px (the extrapolated outline's error on the free edges
#: of the demo's heavily loaded grains reaches ~3 px at 4 px/mm); the profile spans 3.5 px more each way,
#: for the rims and the background of step 3
EDGE_REACH_PX = 4.0
_RIMS_PX = 3.5
#: the profile stays above the threshold over this much before an edge, px
INSIDE_PX = 1.0
#: ... and below it over this much after: background, not a narrower gap to a neighbour, px
BACKGROUND_PX = 1.5
#: the profile's sample spacing, px
STEP_PX = 0.1


@numba.njit(cache=True, parallel=True)
def _profiles(g, sign, ox, oy, p, n, s, thr, a, b, reach):
    """Profiles along the normals (bilinear; NaN off the window) and, per vertex, the threshold crossing of
    step 2 nearest to the outline (``t0``, NaN: none), the grey just inside it and the background beyond it."""
    m, S = p.shape[0], s.shape[0]
    H, W = g.shape
    prof = np.full((m, S), np.nan)
    t0 = np.full(m, np.nan)
    inside = np.full(m, np.nan)
    outside = np.full(m, np.nan)
    step = s[1] - s[0]
    ii = int(round(1.0 / step))
    iout = int(round(3.5 / step))
    for q in numba.prange(m):
        for k in range(S):
            x = p[q, 0] + s[k] * n[q, 0] - ox
            y = p[q, 1] + s[k] * n[q, 1] - oy
            if x < 0.0 or y < 0.0 or x > W - 1 or y > H - 1:
                continue
            x0, y0 = min(int(x), W - 2), min(int(y), H - 2)
            fx, fy = x - x0, y - y0
            prof[q, k] = sign * ((1.0 - fy) * ((1.0 - fx) * float(g[y0, x0]) + fx * float(g[y0, x0 + 1]))
                                 + fy * ((1.0 - fx) * float(g[y0 + 1, x0]) + fx * float(g[y0 + 1, x0 + 1])))
        best, bestd = -1, np.inf
        for j in range(a - 1, S - 1 - b):
            sj = 0.5 * (s[j] + s[j + 1])
            if abs(sj) > reach or abs(sj) >= bestd:
                continue
            good = True
            for k in range(j + 1 - a, j + 1):  # above over INSIDE_PX up to j
                if not prof[q, k] > thr:
                    good = False
                    break
            if good:
                for k in range(j + 1, j + 1 + b):  # below over BACKGROUND_PX from j + 1
                    if not prof[q, k] <= thr:
                        good = False
                        break
            if good:
                best, bestd = j, abs(sj)
        if best < 0:
            continue
        f0, f1 = prof[q, best] - thr, prof[q, best + 1] - thr
        t = s[best] + step * f0 / (f0 - f1)
        t0[q] = t
        k0 = int(round((t - s[0]) / step))
        if k0 - 3 * ii < 0 or k0 + iout > S:
            continue
        near = far = out = 0.0
        full = True
        for k in range(ii):
            v1, v2 = prof[q, k0 - 2 * ii + k], prof[q, k0 - 3 * ii + k]
            if not (np.isfinite(v1) and np.isfinite(v2)):
                full = False
            near += v1
            far += v2
        for k in range(k0 + 2 * ii, k0 + iout):
            if not np.isfinite(prof[q, k]):
                full = False
            out += prof[q, k]
        if full:
            # the grey 0.75 px inside the edge, extrapolated linearly from the rims 1-2 and 2-3 px inside (mean
            # depths 1.5 and 2.5; the segmentation's weights, tracking.segment._half_level; 2.5 / -1.5 would
            # reach the edge itself: not tried)
            inside[q] = 1.75 * near / ii - 0.75 * far / ii
            outside[q] = out / (iout - 2 * ii)
    return prof, t0, inside, outside


@numba.njit(cache=True, parallel=True)
def _half_level_crossings(prof, s, t0, level):
    """The outermost fall through ``level[q]`` within 1 px of each ``t0`` (NaN: none)."""
    m, S = prof.shape
    step = s[1] - s[0]
    ii = int(round(1.0 / step))
    out = np.full(m, np.nan)
    for q in numba.prange(m):
        if not (np.isfinite(t0[q]) and np.isfinite(level[q])):
            continue
        k0 = int(round((t0[q] - s[0]) / step))
        lo, hi = max(k0 - ii, 0), min(k0 + ii, S - 2)
        for j in range(hi, lo - 1, -1):
            if prof[q, j] > level[q] and prof[q, j + 1] <= level[q]:
                e0, e1 = prof[q, j] - level[q], prof[q, j + 1] - level[q]
                out[q] = s[j] + step * e0 / (e0 - e1)
                break
    return out


def edge_offsets(
    image: np.ndarray,
    origin: tuple[float, float],
    outline: np.ndarray,
    threshold: float,
    *,
    sign: float = 1.0,
    reach: float = EDGE_REACH_PX,
    step: float = STEP_PX,
) -> np.ndarray:
    """Distance along each outward normal of ``outline`` to the particle's visible edge (module docstring).

    Parameters
    ----------
    image : ndarray of shape (H, W)
        A window of the frame (grey levels).
    origin : (float, float)
        Frame coordinates ``(x, y)`` of ``image[0, 0]``'s centre.
    outline : ndarray of shape (M, 2)
        Predicted closed outline ``(x, y)``, frame px.
    threshold : float
        A grey level between the particles and the background (the segmentation's).
    sign : float
        1 for bright particles, -1 for dark ones.
    reach, step : float
        Search half-length and sample spacing along the normals, px.

    Returns
    -------
    ndarray of shape (M,)
        Offsets ``t`` (px; > 0 outwards): the edge lies at ``outline + t * n``; NaN where no edge is seen.
    """
    p = np.asarray(outline, dtype=np.float64)
    m = len(p)
    out = np.full(m, np.nan)
    if m < 3 or not np.all(np.isfinite(p)):
        return out
    n = outward_normals(p)
    span = reach + _RIMS_PX
    s = np.arange(-span, span + 0.5 * step, step)
    g = np.asarray(image)
    if g.dtype.kind not in "uif":
        raise ValueError(f"image must hold grey levels (integers or floats), got dtype {g.dtype}")
    if g.ndim != 2 or min(g.shape) < 2:
        raise ValueError(f"image must be a 2-D window of at least 2 x 2 px, got shape {g.shape}")
    a, b = max(1, int(round(INSIDE_PX / step))), max(1, int(round(BACKGROUND_PX / step)))
    g = np.ascontiguousarray(g if g.dtype in (np.uint8, np.uint16, np.float32, np.float64) else g.astype(np.float64))
    prof, t0, inside, outside = _profiles(g, float(sign), float(origin[0]), float(origin[1]), p, n, s, sign * float(threshold),
                                          a, b, float(reach))
    if not np.any(np.isfinite(outside)):
        return out
    level = 0.5 * (inside + float(np.nanmedian(outside)))
    return _half_level_crossings(prof, s, t0, level)
