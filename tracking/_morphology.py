"""Grey-level reconstruction and h-maxima for the segmentation's coarse level, in numba.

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

__all__ = ["deeper_than", "h_maxima", "reconstruct_by_dilation"]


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
