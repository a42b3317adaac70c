"""Starts for large motion in one step: feature matching with a robust affine fit.

When neither a tracker nor a previous frame gives a start, and the displacement is beyond the FFT search
(a 170 degree rotation, a 30 % stretch), scale- and rotation-invariant features (OpenCV's SIFT) are matched
between the images (Lowe's ratio test), a global affine map is fitted robustly (RANSAC), and each point gets
the affine map fitted to the inlier matches around it (or the global one where too few are near).

References
----------
D. G. Lowe, "Distinctive image features from scale-invariant keypoints", Int. J. Comput. Vis. 60 (2004) 91,
doi:10.1023/B:VISI.0000029664.99615.94.
"""

from __future__ import annotations

import logging

import cv2
import numpy as np
from scipy.spatial import cKDTree

log = logging.getLogger(__name__)

__all__ = ["match_features", "affine_starts", "sift_keypoints", "ratio_matches"]


def _to_uint8(img: np.ndarray) -> np.ndarray:
    a = np.asarray(img, dtype=np.float64)
    finite = np.isfinite(a)
    if not finite.any():
        return np.zeros(a.shape, np.uint8)
    lo, hi = np.percentile(a[finite], [0.5, 99.5])
    scale = 255.0 / max(hi - lo, 1e-12)
    return np.clip((np.where(finite, a, lo) - lo) * scale, 0, 255).astype(np.uint8)


def sift_keypoints(image: np.ndarray, mask: np.ndarray | None = None, *, max_features: int = 0):
    """SIFT keypoints of ``image`` (inside ``mask`` when given): ``(points (K, 2) x, y, descriptors (K, 128)
    or None)``; ``max_features`` 0 keeps them all."""
    sift = cv2.SIFT_create(nfeatures=int(max_features))
    m8 = None if mask is None else np.asarray(mask).astype(np.uint8) * 255
    kp, desc = sift.detectAndCompute(_to_uint8(image), m8)
    return np.array([k.pt for k in kp], dtype=np.float64).reshape(-1, 2), desc


def ratio_matches(d1, d2, ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """Indices ``(i, j)`` of the descriptors ``d1[i]`` whose nearest ``d2[j]`` passes Lowe's ratio test
    (brute force, L2); empty when either side has fewer than 3."""
    if d1 is None or d2 is None or len(d1) < 3 or len(d2) < 3:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    pairs = cv2.BFMatcher(cv2.NORM_L2).knnMatch(d1, d2, k=2)
    good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < ratio * p[1].distance]
    return (np.array([m.queryIdx for m in good], dtype=np.int64),
            np.array([m.trainIdx for m in good], dtype=np.int64))


def match_features(
    reference: np.ndarray,
    deformed: np.ndarray,
    *,
    mask: np.ndarray | None = None,
    max_features: int = 20000,
    ratio: float = 0.75,
) -> tuple[np.ndarray, np.ndarray]:
    """SIFT keypoints matched between the images.

    Returns
    -------
    src, dst : ndarray of shape (M, 2)
        Matched ``(x, y)`` positions in the reference and the deformed image.
    """
    p1, d1 = sift_keypoints(reference, mask, max_features=max_features)
    p2, d2 = sift_keypoints(deformed, None, max_features=max_features)
    i, j = ratio_matches(d1, d2, ratio)
    log.debug("features: %d and %d keypoints, %d matches", len(p1), len(p2), len(i))
    return p1[i], p2[j]


def _lstsq_affine(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """2 x 3 affine map ``dst ~ A src + t`` by least squares (coordinates relative to the source mean)."""
    c = src.mean(0)
    X = np.column_stack([src - c, np.ones(len(src))])
    sol, *_ = np.linalg.lstsq(X, dst, rcond=None)
    A = sol[:2].T
    t = sol[2] - A @ c
    return np.column_stack([A, t])


def affine_starts(
    points: np.ndarray,
    src: np.ndarray,
    dst: np.ndarray,
    *,
    radius: float,
    min_matches: int = 12,
    threshold: float = 2.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Starting warps ``(u, v, du/dx, du/dy, dv/dx, dv/dy)`` at ``points`` from feature matches.

    A global affine map is fitted with RANSAC (``threshold`` px); each point then gets the least-squares
    affine map of the inlier matches within ``radius`` px, or the global map where fewer than
    ``min_matches`` are near.

    Returns
    -------
    init : ndarray of shape (N, 6)
    ok : ndarray of shape (N,), bool
        False everywhere when no affine map could be fitted, and where the map is not finite at the point
        (its start is then zeros).
    """
    n = len(points)
    init = np.zeros((n, 6))
    if len(src) < 3:
        return init, np.zeros(n, bool)
    M, inl = cv2.estimateAffine2D(
        src.astype(np.float32), dst.astype(np.float32), ransacReprojThreshold=threshold, maxIters=5000
    )
    if M is None or inl is None or inl.sum() < 3 or not np.all(np.isfinite(M)):
        return init, np.zeros(n, bool)
    inl = inl.ravel().astype(bool)
    s_in, d_in = src[inl], dst[inl]
    tree = cKDTree(s_in)
    for i, p in enumerate(points):
        near = tree.query_ball_point(p, radius)
        A = M
        if len(near) >= min_matches:
            local = _lstsq_affine(s_in[near], d_in[near])
            resid = np.abs(s_in[near] @ local[:, :2].T + local[:, 2] - d_in[near]).max()
            if resid < 4 * threshold:  # NaN (a degenerate local fit) is not
                A = local
        with np.errstate(invalid="ignore", over="ignore"):
            x = A[:, :2] @ p + A[:, 2]
        init[i, :2] = x - p
        init[i, 2:] = (A[:, :2] - np.eye(2)).ravel()
    log.debug("features: RANSAC kept %d of %d matches", int(inl.sum()), len(src))
    # a map that overflows at a point (RANSAC on near-degenerate matches) gives that point no start
    ok = np.all(np.isfinite(init), axis=1)
    init[~ok] = 0.0
    return init, ok
