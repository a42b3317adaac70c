"""The segmentation's morphology in numba: grey-level reconstruction and h-maxima for its coarse level; and
for the full-resolution windows, erosion/dilation of up-sampled blocks (:func:`block_morphology`), hole
filling and the largest component through the rows' runs (:func:`fill_holes`, :func:`keep_largest`), the
Euclidean erosion (:func:`deeper_than`) and the marching-squares segments of the clamped window
(:func:`edge_segments`). Each gives the pixels (or segments) of the public function it replaces; the tests
compare them (``tests/test_segment_fast.py``).

``skimage.morphology.h_maxima`` reconstructs by dilation through a sort of every pixel value
(``skimage.morphology.reconstruction``: 4 s of the 500 Mpx reference's 5 s coarse split, on its 3 Mpx level).
Reconstruction by dilation is uniquely defined (each pixel: the largest, over the paths reaching it, of the
seed where a path starts capped by the smallest mask value along it), so any correct algorithm returns the
same values, taken from the seed and the mask without arithmetic. Here: Vincent's hybrid algorithm (a raster
and an anti-raster scan, then a FIFO propagation), linear in the pixels.

L. Vincent, "Morphological grayscale reconstruction in image analysis: applications and efficient
algorithms", IEEE Trans. Image Processing 2(2), 176-201 (1993), doi:10.1109/83.217222.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = [
    "block_morphology", "deeper_than", "edge_segments", "fill_holes", "h_maxima", "keep_largest", "reconstruct_by_dilation"
]


@numba.njit(cache=True, nogil=True)
def _reconstruct(seed: np.ndarray, mask: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    h, w = seed.shape
    rec = np.minimum(seed, mask)
    # raster scan: the causal half of the 8-neighbourhood (up-left, up, up-right, left)
    for i in range(h):
        for j in range(w):
            m = rec[i, j]
            if i > 0:
                if j > 0 and rec[i - 1, j - 1] > m:
                    m = rec[i - 1, j - 1]
                if rec[i - 1, j] > m:
                    m = rec[i - 1, j]
                if j < w - 1 and rec[i - 1, j + 1] > m:
                    m = rec[i - 1, j + 1]
            if j > 0 and rec[i, j - 1] > m:
                m = rec[i, j - 1]
            rec[i, j] = min(m, mask[i, j])
    # anti-raster scan; a pixel whose anti-causal neighbour it could still raise goes in the queue
    n = h * w
    queue = np.empty(n, dtype=np.int64)
    queued = np.zeros(n, dtype=np.bool_)
    head = 0
    size = 0
    for i in range(h - 1, -1, -1):
        for j in range(w - 1, -1, -1):
            m = rec[i, j]
            if i < h - 1:
                if j < w - 1 and rec[i + 1, j + 1] > m:
                    m = rec[i + 1, j + 1]
                if rec[i + 1, j] > m:
                    m = rec[i + 1, j]
                if j > 0 and rec[i + 1, j - 1] > m:
                    m = rec[i + 1, j - 1]
            if j < w - 1 and rec[i, j + 1] > m:
                m = rec[i, j + 1]
            v = min(m, mask[i, j])
            rec[i, j] = v
            push = False
            for di, dj in ((0, 1), (1, -1), (1, 0), (1, 1)):
                a, b = i + di, j + dj
                if 0 <= a < h and 0 <= b < w and rec[a, b] < v and rec[a, b] < mask[a, b]:
                    push = True
            if push:
                k = i * w + j
                queue[(head + size) % n] = k
                queued[k] = True
                size += 1
    # propagation
    while size > 0:
        k = queue[head]
        head = (head + 1) % n
        size -= 1
        queued[k] = False
        i, j = k // w, k % w
        v = rec[i, j]
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                a, b = i + di, j + dj
                if (di == 0 and dj == 0) or a < 0 or a >= h or b < 0 or b >= w:
                    continue
                if rec[a, b] < v and mask[a, b] != rec[a, b]:
                    rec[a, b] = min(v, mask[a, b])
                    q = a * w + b
                    if not queued[q]:
                        queue[(head + size) % n] = q
                        queued[q] = True
                        size += 1
    return rec


def reconstruct_by_dilation(seed: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Grey reconstruction by dilation of ``seed`` under ``mask`` (8-connected): the values of
    ``skimage.morphology.reconstruction(seed, mask, method="dilation")``.

    Parameters
    ----------
    seed, mask : ndarray of shape (M, N)
        Float images of one shape; ``seed <= mask`` is not required (the seed is capped by the mask).

    Returns
    -------
    ndarray of shape (M, N)
        float32 for a float16 or float32 mask, else float64 (as skimage: the seed is first rounded to it).
    """
    seed, mask = np.asarray(seed), np.asarray(mask)
    if seed.ndim != 2 or seed.shape != mask.shape:
        raise ValueError(f"seed {seed.shape} and mask {mask.shape}: must be 2-D arrays of one shape")
    dtype = np.float32 if mask.dtype in (np.float16, np.float32) else np.float64
    rec = _reconstruct(np.ascontiguousarray(seed.astype(dtype, copy=False), dtype=np.float64),
                       np.ascontiguousarray(mask.astype(dtype, copy=False), dtype=np.float64))
    return rec.astype(dtype, copy=False)


def h_maxima(image: np.ndarray, h: float) -> np.ndarray:
    """``skimage.morphology.h_maxima(image, h)`` of a float image (8-connected), pixel for pixel: uint8, 1 on
    the maxima of height at least ``h`` (its float branch: the shifted seed lowered by twice the float
    resolution of each value, then the residue of the reconstruction compared with ``h``)."""
    image = np.asarray(image)
    if not np.issubdtype(image.dtype, np.floating):
        raise TypeError(f"image of dtype {image.dtype}: h_maxima here takes float images")
    if h == 0:
        raise ValueError("h = 0 is ambiguous")
    resolution = 2 * np.finfo(image.dtype).resolution * np.abs(image)
    shifted = image - h - resolution
    rec = reconstruct_by_dilation(shifted, image)
    return (image - rec >= h).astype(np.uint8)


@numba.njit(cache=True, nogil=True)
def _deeper_than(m: np.ndarray, r: int) -> np.ndarray:  # pragma: no cover - compiled
    h, w = m.shape
    # vertical distance of each pixel to the nearest pixel outside m in its column (rows -1 and h: outside)
    vd = np.empty((h, w), dtype=np.int32)
    for j in range(w):
        vd[0, j] = 1 if m[0, j] else 0
    for i in range(1, h):
        for j in range(w):
            vd[i, j] = vd[i - 1, j] + 1 if m[i, j] else 0
    for j in range(w):
        if vd[h - 1, j] > 1:
            vd[h - 1, j] = 1
    for i in range(h - 2, -1, -1):
        for j in range(w):
            up = vd[i + 1, j] + 1
            if up < vd[i, j]:
                vd[i, j] = up
    # a pixel at vertical distance v <= r in column l covers the columns l - s .. l + s of its row, s the
    # largest integer with s^2 + v^2 <= r^2: the pixels within r of it; columns -1 and w are outside
    span = np.empty(r + 1, dtype=np.int64)
    for v in range(r + 1):
        s = int(np.sqrt(float(r * r - v * v)))
        while s * s > r * r - v * v:
            s -= 1
        while (s + 1) * (s + 1) <= r * r - v * v:
            s += 1
        span[v] = s
    out = np.empty((h, w), dtype=np.bool_)
    cover = np.zeros(w + 1, dtype=np.int32)
    for i in range(h):
        cover[:] = 0
        for col in range(-1, w + 1):
            v = 0 if col < 0 or col >= w else vd[i, col]
            if v > r:
                continue
            s = span[v]
            a = max(col - s, 0)
            b = min(col + s, w - 1)
            if a <= b:
                cover[a] += 1
                cover[b + 1] -= 1
        run = 0
        for j in range(w):
            run += cover[j]
            out[i, j] = run == 0
    return out


def deeper_than(mask: np.ndarray, radius: int) -> np.ndarray:
    """Pixels of ``mask`` farther than ``radius`` px (Euclidean) from every pixel outside it, the outside of
    the array included: ``cv2.distanceTransform(np.pad(mask, 1), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]
    > radius``, in integers (no pixel lies within ``radius`` of it along a column distance ``v`` and a row
    distance ``s`` with ``s^2 + v^2 <= radius^2``): three passes over the array, where the exact transform
    computes every distance.

    Parameters
    ----------
    mask : ndarray of shape (M, N), bool
    radius : int
        >= 0.

    Returns
    -------
    ndarray of shape (M, N), bool
    """
    mask = np.ascontiguousarray(mask, dtype=bool)
    if mask.ndim != 2:
        raise ValueError(f"mask of shape {mask.shape}: must be 2-D")
    if int(radius) != radius or radius < 0:
        raise ValueError(f"radius={radius!r}: must be an integer >= 0")
    return _deeper_than(mask, int(radius))


@numba.njit(cache=True, nogil=True, parallel=True)
def _block_morphology(blocks, f, h, w, half, dilate):  # pragma: no cover - compiled
    bh, bw = blocks.shape
    r = (half.size - 1) // 2
    hit = 1 if dilate else 0  # the block value that decides a pixel: a 1 for a dilation, a 0 for an erosion
    # each block row's runs of deciding blocks, as pixel columns [p0, p1] within the window
    starts = np.empty((bh, bw), dtype=np.int64)
    ends = np.empty((bh, bw), dtype=np.int64)
    count = np.zeros(bh, dtype=np.int64)
    for b in range(bh):
        c = 0
        while c < bw and c * f < w:
            if blocks[b, c] != hit:
                c += 1
                continue
            c1 = c
            while c1 + 1 < bw and (c1 + 1) * f < w and blocks[b, c1 + 1] == hit:
                c1 += 1
            starts[b, count[b]] = c * f
            ends[b, count[b]] = min(c1 * f + f - 1, w - 1)
            count[b] += 1
            c = c1 + 1
    out = np.empty((h, w), dtype=np.uint8)
    nmax = (2 * r) // f + 2
    for y in numba.prange(h):
        row = out[y]
        row[:] = 1 - hit
        b_lo = max(y - r, 0) // f
        reach = np.full(nmax, -1, dtype=np.int64)  # the widest kernel row that lands in each block row
        for dy in range(-r, r + 1):
            yy = y + dy
            if yy < 0 or yy >= h or half[dy + r] < 0:
                continue
            k = yy // f - b_lo
            if half[dy + r] > reach[k]:
                reach[k] = half[dy + r]
        for k in range(nmax):
            wk = reach[k]
            if wk < 0:
                continue
            b = b_lo + k
            for q in range(count[b]):
                a0 = max(starts[b, q] - wk, 0)
                a1 = min(ends[b, q] + wk, w - 1)
                for x in range(a0, a1 + 1):
                    row[x] = hit
    return out


def block_morphology(blocks: np.ndarray, factor: int, shape: tuple[int, int], kernel: np.ndarray,
                     dilate: bool) -> np.ndarray | None:
    """``cv2.dilate(img, kernel)`` (``dilate``) or ``cv2.erode(img, kernel)`` of the uint8 0/1 image ``img``
    whose pixels are ``blocks`` (bool) repeated ``factor`` times along each axis and cut to ``shape``, with
    OpenCV's default border (the outside of the image takes no part), computed from the blocks.

    A pixel's result depends on the blocks its kernel touches: in each block row, the widest kernel row that
    lands in it spans a range of pixel columns. Each output row is therefore the row's default value with the
    runs of deciding blocks (ones for a dilation, zeros for an erosion) of the few block rows it touches,
    grown by those widths, painted over: a fill of the row and a few intervals, where OpenCV visits every
    kernel row at every pixel. ``kernel`` must be symmetric with every row a centred run of ones (or none),
    as ``cv2.MORPH_ELLIPSE`` and ``MORPH_RECT`` kernels are; None otherwise (use OpenCV).
    """
    k = np.asarray(kernel) != 0
    kh, kw = k.shape
    if kh % 2 == 0 or kw % 2 == 0 or not np.array_equal(k, k[::-1, ::-1]):
        return None
    half = np.full(kh, -1, dtype=np.int64)
    for i, row in enumerate(k):
        on = np.flatnonzero(row)
        if on.size == 0:
            continue
        if on[-1] - on[0] + 1 != on.size or on[0] + on[-1] != kw - 1:
            return None
        half[i] = kw // 2 - on[0]
    h, w = int(shape[0]), int(shape[1])
    b = np.ascontiguousarray(blocks, dtype=bool).view(np.uint8)
    if b.ndim != 2 or factor < 1 or b.shape[0] * factor < h or b.shape[1] * factor < w:
        raise ValueError(f"blocks {b.shape} x {factor} do not cover an image of shape {shape}")
    return _block_morphology(b, int(factor), h, w, half, bool(dilate))


@numba.njit(cache=True, nogil=True)
def _runs(m, value):  # pragma: no cover - compiled
    """The runs of pixels equal to ``value`` along each row: (x0, x1 inclusive) and each row's first run."""
    h, w = m.shape
    want = np.uint8(1 if value else 0)
    first = np.empty(h + 1, dtype=np.int64)
    n = 0
    for i in range(h):  # count: a run starts where the row turns to the value
        first[i] = n
        prev = np.uint8(1 - want)
        for j in range(w):
            v = m[i, j]
            n += (v == want) & (prev != want)
            prev = v
    first[h] = n
    x0 = np.empty(n, dtype=np.int64)
    x1 = np.empty(n, dtype=np.int64)
    for i in range(h):
        k = first[i]
        if first[i + 1] == k:
            continue
        prev = np.uint8(1 - want)
        for j in range(w):
            v = m[i, j]
            if v != prev:
                if v == want:
                    x0[k] = j
                else:
                    x1[k] = j - 1
                    k += 1
                prev = v
        if prev == want:
            x1[k] = w - 1
    return x0, x1, first


@numba.njit(cache=True, nogil=True)
def _root(parent, a):  # pragma: no cover - compiled
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


@numba.njit(cache=True, nogil=True)
def _components(x0, x1, first, h):  # pragma: no cover - compiled
    """4-connected components of runs (runs of consecutive rows that share a column): each run's root, the
    smallest run index of its component."""
    n = x0.size
    parent = np.arange(n)
    for i in range(1, h):
        a, a_end = first[i - 1], first[i]
        b, b_end = first[i], first[i + 1]
        while a < a_end and b < b_end:
            if x0[a] <= x1[b] and x0[b] <= x1[a]:
                ra, rb = _root(parent, a), _root(parent, b)
                if ra < rb:
                    parent[rb] = ra
                elif rb < ra:
                    parent[ra] = rb
            if x1[a] < x1[b]:
                a += 1
            else:
                b += 1
    for r in range(n):
        parent[r] = _root(parent, r)
    return parent


@numba.njit(cache=True, nogil=True)
def _fill_holes(m):  # pragma: no cover - compiled
    h, w = m.shape
    out = m.copy()
    x0, x1, first = _runs(m, False)
    one = np.uint8(1)
    root = _components(x0, x1, first, h)
    n = x0.size
    open_ = np.zeros(n, dtype=np.bool_)
    for i in range(h):
        for r in range(first[i], first[i + 1]):
            if i == 0 or i == h - 1 or x0[r] == 0 or x1[r] == w - 1:
                open_[root[r]] = True
    for i in range(h):
        for r in range(first[i], first[i + 1]):
            if not open_[root[r]]:
                out[i, x0[r] : x1[r] + 1] = one
    return out


@numba.njit(cache=True, nogil=True)
def _keep_largest(m):  # pragma: no cover - compiled
    h, w = m.shape
    x0, x1, first = _runs(m, True)
    root = _components(x0, x1, first, h)
    n = x0.size
    size = np.zeros(n, dtype=np.int64)
    for r in range(n):
        size[root[r]] += x1[r] - x0[r] + 1
    best = -1
    for r in range(n):  # roots are their component's first run in raster order: the first of the largest
        if root[r] == r and (best < 0 or size[r] > size[best]):
            best = r
    out = np.zeros((h, w), dtype=np.bool_)
    for i in range(h):
        for r in range(first[i], first[i + 1]):
            if root[r] == best:
                out[i, x0[r] : x1[r] + 1] = True
    return out


def fill_holes(mask: np.ndarray) -> np.ndarray:
    """``scipy.ndimage.binary_fill_holes(mask)``: the 4-connected regions outside ``mask`` that do not reach the
    array's edge join it. Through the rows' runs (a union-find over runs that share a column with a run of
    the row above): one read of the pixels, where labelling every background pixel and gathering them
    (OpenCV, 20-40 ms on a 2400-dpi grain's window) reads and writes each several times."""
    m = np.ascontiguousarray(mask, dtype=bool)
    if m.ndim != 2:
        raise ValueError(f"mask of shape {m.shape}: must be 2-D")
    return _fill_holes(m.view(np.uint8)).view(bool) if m.size else m.copy()


def keep_largest(mask: np.ndarray) -> np.ndarray:
    """The largest 4-connected component of ``mask`` (the first in raster order among equals, as the label
    order of ``cv2.connectedComponentsWithStats``), by the rows' runs as :func:`fill_holes`; all False when
    ``mask`` is."""
    m = np.ascontiguousarray(mask, dtype=bool)
    if m.ndim != 2:
        raise ValueError(f"mask of shape {m.shape}: must be 2-D")
    return _keep_largest(m.view(np.uint8)) if m.size else m.copy()


@numba.njit(cache=True, nogil=True)
def padded(m, ring):  # pragma: no cover - compiled
    """The uint8 mask ``m`` with a ring of ``ring`` zero pixels around it."""
    h, w = m.shape
    mp = np.zeros((h + 2 * ring, w + 2 * ring), dtype=np.uint8)
    mp[ring : ring + h, ring : ring + w] = m
    return mp


@numba.njit(cache=True, nogil=True)
def tiles_not_uniform(mp, n_rows, n_cols, tile, lo, hi):  # pragma: no cover - compiled
    """Tiles of ``tile`` x ``tile`` items of a grid of ``n_rows`` x ``n_cols`` over which ``mp`` (uint8 0/1) is
    not one value: the tile of items ``i0 .. i1 - 1`` (and likewise columns) reads the rows
    ``i0 + lo .. i1 + hi - 1`` of ``mp``, cut to it. The columns' all/any over a tile row's rows, then per tile
    (a pass over ``mp`` and a little more)."""
    nr, nc = -(-n_rows // tile), -(-n_cols // tile)
    active = np.zeros((nr, nc), dtype=np.bool_)
    H, W = mp.shape
    all_col = np.empty(W, dtype=np.uint8)
    any_col = np.empty(W, dtype=np.uint8)
    for tr in range(nr):
        a0, a1 = max(tr * tile + lo, 0), min(min(tr * tile + tile, n_rows) + hi, H)
        all_col[:] = 1
        any_col[:] = 0
        for a in range(a0, a1):
            row = mp[a]
            for b in range(W):
                all_col[b] &= row[b]
                any_col[b] |= row[b]
        for tc in range(nc):
            b0, b1 = max(tc * tile + lo, 0), min(min(tc * tile + tile, n_cols) + hi, W)
            all_, any_ = np.uint8(1), np.uint8(0)
            for b in range(b0, b1):
                all_ &= all_col[b]
                any_ |= any_col[b]
            active[tr, tc] = all_ != any_
    return active


@numba.njit(cache=True, nogil=True, inline="always")
def _clamped(mp, grey, a, b, hi, lo, hi32, lo32, negate):  # pragma: no cover - compiled
    """The value at padded pixel (a, b) of the array _subpixel_contour hands to marching squares: the grey
    (as float32) clamped to its side of the level on the mask's edge pixels (3 x 3 neighbourhood not
    uniform), the level +- eps elsewhere, the level - eps on the padding (``mp``: the padded mask)."""
    H, W = mp.shape
    if a == 0 or b == 0 or a == H - 1 or b == W - 1:
        return lo
    inside = mp[a, b]
    if (mp[a - 1, b - 1] == inside and mp[a - 1, b] == inside and mp[a - 1, b + 1] == inside
            and mp[a, b - 1] == inside and mp[a, b + 1] == inside and mp[a + 1, b - 1] == inside
            and mp[a + 1, b] == inside and mp[a + 1, b + 1] == inside):
        return hi if inside else lo
    v = np.float32(grey[a - 1, b - 1])
    if negate:
        v = -v
    if inside:
        return np.float64(v if (v > hi32 or v != v) else hi32)
    return np.float64(v if (v < lo32 or v != v) else lo32)


@numba.njit(cache=True, nogil=True, inline="always")
def _fraction(a, b, level):  # pragma: no cover - compiled
    if b == a:
        return 0.0
    return (level - a) / (b - a)


#: marching squares (skimage's, low values fully connected): for each case (ul > level: 1, ur: 2, ll: 4,
#: lr: 8) its segments as (from, to) sides, 0 top, 1 right, 2 bottom, 3 left, drawn so that the low values lie
#: on their left; two segments for the saddles 6 and 9, -1 for none
_SQUARE_CASES = np.full((16, 2, 2), -1, dtype=np.int64)
for _case, _segments in {1: [(0, 3)], 2: [(1, 0)], 3: [(1, 3)], 4: [(3, 2)], 5: [(0, 2)], 6: [(1, 0), (3, 2)],
                         7: [(1, 2)], 8: [(2, 1)], 9: [(0, 3), (2, 1)], 10: [(2, 0)], 11: [(2, 3)],
                         12: [(3, 1)], 13: [(0, 1)], 14: [(3, 0)]}.items():
    _SQUARE_CASES[_case, : len(_segments)] = _segments


@numba.njit(cache=True, nogil=True)
def _edge_segments(m, grey, level, eps, tile, negate):  # pragma: no cover - compiled
    h, w = m.shape
    H, W = h + 2, w + 2  # the padded array; squares' top-left corners 0..H-2, 0..W-2
    mp = padded(m, 1)
    hi, lo = level + eps, level - eps
    hi32, lo32 = np.float32(hi), np.float32(lo)
    # tiles of squares (by their top-left corner); a tile is visited unless the padded mask is one value over
    # it grown by 2 px (a square's corners and their neighbourhoods reach that far)
    active = tiles_not_uniform(mp, H - 1, W - 1, tile, -1, 2)
    nc = active.shape[1]
    # room for two segments in every visited square, not grown in the loop (a reassigned array costs numba a
    # reference count on every pass); only the rows written are ever touched
    out = np.empty((2 * int(active.sum()) * tile * tile, 4), dtype=np.float64)
    n = 0
    top_row = np.empty(W, dtype=np.float64)
    bottom_row = np.empty(W, dtype=np.float64)
    ends = np.empty((4, 2), dtype=np.float64)
    cases = _SQUARE_CASES
    for r0 in range(H - 1):
        tr = r0 // tile
        if r0 % tile != 0:  # the row above's bottom values are this row's top ones (the same tiles)
            top_row, bottom_row = bottom_row, top_row
        else:
            for tc in range(nc):
                if active[tr, tc]:
                    for c in range(tc * tile, min(tc * tile + tile, W - 1) + 1):
                        top_row[c] = _clamped(mp, grey, r0, c, hi, lo, hi32, lo32, negate)
        for tc in range(nc):
            if active[tr, tc]:
                for c in range(tc * tile, min(tc * tile + tile, W - 1) + 1):
                    bottom_row[c] = _clamped(mp, grey, r0 + 1, c, hi, lo, hi32, lo32, negate)
        for tc in range(nc):
            if not active[tr, tc]:
                continue
            c_start, c_stop = tc * tile, min(tc * tile + tile, W - 1)
            for c0 in range(c_start, c_stop):
                ul, ur = top_row[c0], top_row[c0 + 1]
                ll, lr = bottom_row[c0], bottom_row[c0 + 1]
                if ul != ul or ur != ur or ll != ll or lr != lr:
                    continue
                case = (1 if ul > level else 0) + (2 if ur > level else 0) + (4 if ll > level else 0) + (
                    8 if lr > level else 0)
                if case == 0 or case == 15:
                    continue
                # the crossings on the square's top, right, bottom and left sides, as skimage computes them
                ends[0, 0], ends[0, 1] = float(r0), c0 + _fraction(ul, ur, level)
                ends[1, 0], ends[1, 1] = r0 + _fraction(ur, lr, level), c0 + 1.0
                ends[2, 0], ends[2, 1] = r0 + 1.0, c0 + _fraction(ll, lr, level)
                ends[3, 0], ends[3, 1] = r0 + _fraction(ul, ll, level), float(c0)
                for q in range(2):
                    a, b = cases[case, q, 0], cases[case, q, 1]
                    if a < 0:
                        break
                    out[n, 0], out[n, 1], out[n, 2], out[n, 3] = ends[a, 0], ends[a, 1], ends[b, 0], ends[b, 1]
                    n += 1
    return out[:n]


#: side of the tiles in which :func:`edge_segments` looks for the mask's edge, px
EDGE_SEGMENT_TILE = 16


def kernel_grey(grey) -> np.ndarray:
    """A window's grey as the edge and band kernels take it: uint8 and uint16 as they are, any other dtype as
    float32, C-contiguous. Those kernels read every grey value through float32 (their integer histograms
    only from uint8 and uint16), so converting first gives the same values; it leaves them one compiled
    specialisation per kind (uint8, uint16, float32) instead of one per dtype and layout (each costs the
    cold test suite 2-5 s of compilation)."""
    g = np.asarray(grey)
    if g.dtype not in (np.uint8, np.uint16, np.float32):
        g = g.astype(np.float32)
    return np.ascontiguousarray(g)


def edge_segments(mask: np.ndarray, grey: np.ndarray, level: float, eps: float, sign: float = 1.0) -> list:
    """``skimage.measure._find_contours_cy._get_contour_segments(g, level, False, None)`` (marching squares,
    low values fully connected) of the padded array ``g`` that ``tracking.segment._subpixel_contour`` draws
    its contour on, without making ``g``: ``mask`` padded by one pixel of outside, the level + ``eps`` inside
    and - ``eps`` outside, and on the mask's edge pixels (those whose 3 x 3 neighbourhood is not uniform)
    the float32 ``grey`` clamped to their side. The same segments in the same order (rows, then columns),
    with the same arithmetic; only the squares in tiles of ``EDGE_SEGMENT_TILE`` px where the mask is not
    uniform are visited (elsewhere every corner has the same value and no segment is drawn): 10 ms on a
    2400-dpi grain's window, where making ``g`` and marching over it took 90 ms.

    With ``sign`` < 0 the grey is negated after its float32 conversion (dark particles, as a negated float32
    copy of the window). Returns a list of ``((r, c), (r, c))`` segments in padded coordinates, as
    ``_assemble_contours`` takes."""
    m = np.ascontiguousarray(mask, dtype=bool)
    if m.ndim != 2 or np.shape(grey) != m.shape:
        raise ValueError(f"mask {m.shape} and grey {np.shape(grey)}: one 2-D shape")
    seg = _edge_segments(m.view(np.uint8), kernel_grey(grey), float(level), float(eps), EDGE_SEGMENT_TILE,
                         bool(sign < 0))
    a, b, c, d = seg.T.tolist()
    return list(zip(zip(a, b, strict=True), zip(c, d, strict=True), strict=True))
