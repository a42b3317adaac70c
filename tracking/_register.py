"""Registration of one particle window: ECC (OpenCV) to approach, IC-GN (ZNSSD, cubic B-spline) to finish.

ECC (``cv2.findTransformECC``) interpolates bilinearly, which biases sub-pixel results on speckle by a few
hundredths of a pixel; the final step is therefore an inverse-compositional Gauss-Newton on the zero-mean
normalised sum of squared differences (as in DIC: B. Pan, K. Li and W. Tong, "Fast, robust and accurate
digital image correlation calculation without redundant computations", Exp. Mech. 53 (2013) 1277,
doi:10.1007/s11340-013-9717-6), with a rigid (u, v, theta) or affine warp and cubic B-spline
interpolation (``scipy.ndimage.map_coordinates``), over the particle's mask.

Warps are 2 x 3 matrices mapping template-local pixels ``(x, y)`` to input-local pixels.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy import ndimage as ndi

__all__ = ["ecc", "icgn"]


def ecc(template, image, W0, motion, mask, iterations, eps, gauss) -> tuple[float, np.ndarray]:
    """``cv2.findTransformECC`` with a copy of ``W0``; returns ``(rho, W)``; raises ``cv2.error``."""
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, int(iterations), float(eps))
    rho, W = cv2.findTransformECC(
        template, image, np.asarray(W0, dtype=np.float32).copy(), motion, crit, mask, int(gauss)
    )
    return float(rho), W


def icgn(
    template: np.ndarray,
    image: np.ndarray,
    mask: np.ndarray,
    W0: np.ndarray,
    centre: np.ndarray,
    *,
    rigid: bool,
    max_iterations: int = 30,
    tolerance: float = 1e-4,
    max_points: int | None = 200_000,
) -> tuple[np.ndarray, float, int]:
    """Refine the warp ``W0`` so that ``image(W(p)) ~ a * template(p) + b`` over ``mask``.

    Parameters
    ----------
    template, image : ndarray of shape (H, W) and (H', W')
        Grey windows (any real dtype).
    mask : ndarray of bool, shape (H, W)
        Template pixels used.
    W0 : ndarray of shape (2, 3)
        Starting warp template-local -> image-local.
    centre : ndarray of shape (2,)
        Template-local point the rotation/affine parameters refer to (the particle centroid).
    rigid : bool
        Rigid warp (u, v, theta) or affine (u, v, du/dx, du/dy, dv/dx, dv/dy).
    max_iterations : int
    tolerance : float
        Stop when the update moves no point of the mask by more than this (px).
    max_points : int or None
        Use at most this many mask pixels (a regular subset); None: all.

    Returns
    -------
    W : ndarray of shape (2, 3)
    zncc : float
        Zero-normalised cross-correlation at ``W`` (NaN when too few points stay inside the image).
    iterations : int
    """
    yy, xx = np.nonzero(mask)
    if max_points and len(yy) > max_points:  # a regular subset of the mask is plenty
        keep = slice(None, None, int(np.ceil(len(yy) / max_points)))
        yy, xx = yy[keep], xx[keep]
    centre = np.asarray(centre, dtype=np.float64)
    px = xx - centre[0]
    py = yy - centre[1]
    T = template.astype(np.float64)
    f = T[yy, xx]
    gy, gx = np.gradient(T)
    fx, fy = gx[yy, xx], gy[yy, xx]
    del T, gx, gy
    if rigid:
        SD = np.column_stack([fx, fy, -py * fx + px * fy])
    else:
        SD = np.column_stack([fx, fy, fx * px, fx * py, fy * px, fy * py])
    coef = ndi.spline_filter(image.astype(np.float64), order=3)
    h, w = image.shape
    A = np.asarray(W0, dtype=np.float64)[:, :2].copy()
    b = np.asarray(W0, dtype=np.float64)[:, 2] + A @ centre
    reach = float(np.sqrt(px**2 + py**2).max(initial=1.0))
    valid_prev = None
    Hinv = fd = df = sdv = None
    it = 0
    zncc = float("nan")
    for it in range(1, int(max_iterations) + 1):
        qx = A[0, 0] * px + A[0, 1] * py + b[0]
        qy = A[1, 0] * px + A[1, 1] * py + b[1]
        valid = (qx >= 1) & (qy >= 1) & (qx <= w - 2) & (qy <= h - 2)
        if valid.sum() < max(16, SD.shape[1] * 4):
            return np.column_stack([A, b - A @ centre]), float("nan"), it
        if valid_prev is None or not np.array_equal(valid, valid_prev):
            all_in = bool(valid.all())
            sdv = SD if all_in else SD[valid]
            Hinv = np.linalg.inv(sdv.T @ sdv)
            fv = f if all_in else f[valid]
            fd = fv - fv.mean()
            df = np.sqrt(np.sum(fd**2))
            valid_prev = valid
        if all_in:
            g = ndi.map_coordinates(coef, [qy, qx], order=3, prefilter=False)
        else:
            g = ndi.map_coordinates(coef, [qy[valid], qx[valid]], order=3, prefilter=False)
        gd = g - g.mean()
        dg = np.sqrt(np.sum(gd**2))
        if df == 0 or dg == 0:
            return np.column_stack([A, b - A @ centre]), float("nan"), it
        zncc = float(np.sum(fd * gd) / (df * dg))
        e = fd - (df / dg) * gd
        dq = -Hinv @ (sdv.T @ e)
        if rigid:
            c, s = np.cos(dq[2]), np.sin(dq[2])
            DA = np.array([[c, -s], [s, c]])
        else:
            DA = np.eye(2) + np.array([[dq[2], dq[3]], [dq[4], dq[5]]])
        DAi = np.linalg.inv(DA)
        # W <- W o Delta^-1
        b = b - A @ DAi @ dq[:2]
        A = A @ DAi
        if np.abs(dq[:2]).max() + reach * np.abs(dq[2:]).max() < tolerance:
            break
    return np.column_stack([A, b - A @ centre]), zncc, it
