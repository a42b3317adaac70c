"""B-spline interpolation kernels (orders 3 and 5), evaluated on prefiltered coefficients.

Scalar helpers allocate nothing and take only scalars and preallocated arrays: each is written once and
compiled for the CPU (inlined into the numba kernels) and, on demand, as a CUDA device function for the
GPU kernels (:mod:`dic.kernels.targets`).

Coefficient arrays are padded by :data:`PAD` pixels on each side (see :func:`dic.bspline.coefficients`):
image pixel ``[i, j]`` is coefficient ``[i + PAD, j + PAD]``.

References
----------
M. Unser, "Splines: a perfect fit for signal and image processing", IEEE Signal Process. Mag. 16 (1999) 22,
doi:10.1109/79.799930.
"""

from __future__ import annotations

import math

from numba import uint64

from dic.kernels.targets import scalar

# ``scalar``: helpers inlined into the CPU kernels that call them, and compiled from the same bodies as
# CUDA device functions by :func:`dic.kernels.targets.cuda_device`; keep them free of allocation and
# Python objects.

#: coefficient padding on every side; enough for the 6 taps of the quintic B-spline at the image edge.
PAD = 4


@scalar
def cubic_weights(t, w, dw):
    """Cubic B-spline weights and derivative weights for taps ``floor(x) - 1 ... floor(x) + 2``; t = frac."""
    s = 1.0 - t
    t2 = t * t
    w[0] = s * s * s / 6.0
    w[1] = (3.0 * t2 * t - 6.0 * t2 + 4.0) / 6.0
    w[2] = (-3.0 * t2 * t + 3.0 * t2 + 3.0 * t + 1.0) / 6.0
    w[3] = t2 * t / 6.0
    dw[0] = -0.5 * s * s
    dw[1] = 1.5 * t2 - 2.0 * t
    dw[2] = -1.5 * t2 + t + 0.5
    dw[3] = 0.5 * t2


@scalar
def beta5(x):
    """Centred quintic B-spline ``beta5(x)``."""
    a = abs(x)
    if a < 1.0:
        a2 = a * a
        return (66.0 - 60.0 * a2 + 30.0 * a2 * a2 - 10.0 * a2 * a2 * a) / 120.0
    if a < 2.0:
        a2 = a * a
        return (51.0 + 75.0 * a - 210.0 * a2 + 150.0 * a2 * a - 45.0 * a2 * a2 + 5.0 * a2 * a2 * a) / 120.0
    if a < 3.0:
        b = 3.0 - a
        return b * b * b * b * b / 120.0
    return 0.0


@scalar
def dbeta5(x):
    """Derivative of :func:`beta5`."""
    a = abs(x)
    sg = 1.0 if x >= 0.0 else -1.0
    if a < 1.0:
        a2 = a * a
        return sg * (-120.0 * a + 120.0 * a2 * a - 50.0 * a2 * a2) / 120.0
    if a < 2.0:
        a2 = a * a
        return sg * (75.0 - 420.0 * a + 450.0 * a2 - 180.0 * a2 * a + 25.0 * a2 * a2) / 120.0
    if a < 3.0:
        b = 3.0 - a
        return -sg * 5.0 * b * b * b * b / 120.0
    return 0.0


@scalar
def quintic_weights(t, w, dw):
    """Quintic weights for taps ``floor(x) - 2 ... floor(x) + 3``; tap k sits at distance ``t - (k - 2)``."""
    for k in range(6):
        d = t - (k - 2.0)
        w[k] = beta5(d)
        dw[k] = dbeta5(d)


@scalar
def weights(order, t, w, dw):
    """Fill ``w``/``dw`` for the B-spline of ``order``; return (number of taps, offset of the first tap)."""
    if order == 3:
        cubic_weights(t, w, dw)
        return 4, -1
    quintic_weights(t, w, dw)
    return 6, -2


@scalar
def interpolate(c, x, y, order, wx, wy, dwx, dwy):
    """Value of the spline with coefficients ``c`` at image point ``(x, y)`` (unpadded pixel coordinates)."""
    fx = math.floor(x)
    fy = math.floor(y)
    n, off = weights(order, x - fx, wx, dwx)
    weights(order, y - fy, wy, dwy)
    r0 = int(fy) + off + PAD
    c0 = int(fx) + off + PAD
    acc = 0.0
    for a in range(n):
        row = 0.0
        for b in range(n):
            row += wx[b] * c[r0 + a, c0 + b]
        acc += wy[a] * row
    return acc


@scalar
def interpolate_cubic(c, x, y):
    """Cubic B-spline value at image point ``(x, y)``: :func:`interpolate` unrolled for order 3 (hot path).

    ``x`` and ``y`` must be at least -1 (every caller checks that the point lies in the image first): the
    coefficient indices are then non-negative and are computed as unsigned integers, which spares numba's
    negative-index correction on each of the 16 reads and lets LLVM vectorise a loop of calls over pixels
    (gathers). The same value, bit for bit, as with signed indices."""
    fx = math.floor(x)
    fy = math.floor(y)
    t = x - fx
    s = 1.0 - t
    t2 = t * t
    a0 = s * s * s * (1.0 / 6.0)
    a3 = t2 * t * (1.0 / 6.0)
    a1 = 0.5 * t2 * t - t2 + 2.0 / 3.0
    a2 = 1.0 - a0 - a1 - a3
    t = y - fy
    s = 1.0 - t
    t2 = t * t
    b0 = s * s * s * (1.0 / 6.0)
    b3 = t2 * t * (1.0 / 6.0)
    b1 = 0.5 * t2 * t - t2 + 2.0 / 3.0
    b2 = 1.0 - b0 - b1 - b3
    # floor + PAD - 1 >= PAD - 2 > 0: unsigned (uint64 of the float, not of an int: the form that vectorises)
    r0 = uint64(fy + (PAD - 1))
    q0 = uint64(fx + (PAD - 1))
    r1 = r0 + uint64(1)
    r2 = r0 + uint64(2)
    r3 = r0 + uint64(3)
    q1 = q0 + uint64(1)
    q2 = q0 + uint64(2)
    q3 = q0 + uint64(3)
    v0 = a0 * c[r0, q0] + a1 * c[r0, q1] + a2 * c[r0, q2] + a3 * c[r0, q3]
    v1 = a0 * c[r1, q0] + a1 * c[r1, q1] + a2 * c[r1, q2] + a3 * c[r1, q3]
    v2 = a0 * c[r2, q0] + a1 * c[r2, q1] + a2 * c[r2, q2] + a3 * c[r2, q3]
    v3 = a0 * c[r3, q0] + a1 * c[r3, q1] + a2 * c[r3, q2] + a3 * c[r3, q3]
    return b0 * v0 + b1 * v1 + b2 * v2 + b3 * v3


@scalar
def _quintic_row_weights(t, w):
    """The six quintic weights for fractional position ``t`` (taps floor-2 ... floor+3), values only."""
    s = 1.0 - t
    s2 = s * s
    t2 = t * t
    w[0] = s2 * s2 * s / 120.0
    w[5] = t2 * t2 * t / 120.0
    a = 1.0 + t
    a2 = a * a
    w[1] = (51.0 + 75.0 * a - 210.0 * a2 + 150.0 * a2 * a - 45.0 * a2 * a2 + 5.0 * a2 * a2 * a) / 120.0
    a = 2.0 - t
    a2 = a * a
    w[4] = (51.0 + 75.0 * a - 210.0 * a2 + 150.0 * a2 * a - 45.0 * a2 * a2 + 5.0 * a2 * a2 * a) / 120.0
    w[2] = (66.0 - 60.0 * t2 + 30.0 * t2 * t2 - 10.0 * t2 * t2 * t) / 120.0
    w[3] = 1.0 - w[0] - w[1] - w[2] - w[4] - w[5]


@scalar
def interpolate_quintic(c, x, y, wx, wy):
    """Quintic B-spline value at image point ``(x, y)``: :func:`interpolate` specialised for order 5."""
    fx = math.floor(x)
    fy = math.floor(y)
    _quintic_row_weights(x - fx, wx)
    _quintic_row_weights(y - fy, wy)
    r = int(fy) - 2 + PAD
    q = int(fx) - 2 + PAD
    acc = 0.0
    for a in range(6):
        rr = r + a
        acc += wy[a] * (
            wx[0] * c[rr, q]
            + wx[1] * c[rr, q + 1]
            + wx[2] * c[rr, q + 2]
            + wx[3] * c[rr, q + 3]
            + wx[4] * c[rr, q + 4]
            + wx[5] * c[rr, q + 5]
        )
    return acc


@scalar
def spline_value(c, x, y, order, wx, wy):
    """B-spline value at image point ``(x, y)`` for ``order`` 3 (:func:`interpolate_cubic`) or 5
    (:func:`interpolate_quintic`, with ``wx``, ``wy`` length-6 scratch arrays)."""
    if order == 3:
        return interpolate_cubic(c, x, y)
    return interpolate_quintic(c, x, y, wx, wy)
