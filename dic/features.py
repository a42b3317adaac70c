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

__all__ = ["match_features", "affine_starts"]


def _to_uint8(img: np.ndarray) -> np.ndarray:
    a = np.asarray(img, dtype=np.float64)
    finite = np.isfinite(a)
    if not finite.any():
        return np.zeros(a.shape, np.uint8)
    lo, hi = np.percentile(a[finite], [0.5, 99.5])
    scale = 255.0 / max(hi - lo, 1e-12)
    return np.clip((np.where(finite, a, lo) - lo) * scale, 0, 255).astype(np.uint8)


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
    sift = cv2.SIFT_create(nfeatures=max_features)
    m8 = None if mask is None else mask.astype(np.uint8) * 255
    k1, d1 = sift.detectAndCompute(_to_uint8(reference), m8)
    k2, d2 = sift.detectAndCompute(_to_uint8(deformed), None)
    if d1 is None or d2 is None or len(k1) < 3 or len(k2) < 3:
        return np.empty((0, 2)), np.empty((0, 2))
    pairs = cv2.BFMatcher(cv2.NORM_L2).knnMatch(d1, d2, k=2)
    good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < ratio * p[1].distance]
    src = np.array([k1[m.queryIdx].pt for m in good], dtype=np.float64).reshape(-1, 2)
    dst = np.array([k2[m.trainIdx].pt for m in good], dtype=np.float64).reshape(-1, 2)
    log.debug("features: %d and %d keypoints, %d matches", len(k1), len(k2), len(good))
    return src, dst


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
        False everywhere when no affine map could be fitted.
    """
    n = len(points)
    init = np.zeros((n, 6))
    if len(src) < 3:
        return init, np.zeros(n, bool)
    M, inl = cv2.estimateAffine2D(
        src.astype(np.float32), dst.astype(np.float32), ransacReprojThreshold=threshold, maxIters=5000
    )
    if M is None or inl is None or inl.sum() < 3:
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
            if resid < 4 * threshold:
                A = local
        x = A[:, :2] @ p + A[:, 2]
        init[i, :2] = x - p
        init[i, 2:] = (A[:, :2] - np.eye(2)).ravel()
    log.debug("features: RANSAC kept %d of %d matches", int(inl.sum()), len(src))
    return init, np.ones(n, bool)
