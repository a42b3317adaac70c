"""Per-point status codes shared by every layer (DESIGN.md: "status, not sentinels").

The codes themselves live in :mod:`dic.kernels.status`, where the kernels that return them can see them;
:class:`Status` is the public enum over the same values.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np

from dic.kernels import status as _codes


class Status(IntEnum):
    """Outcome of the correlation of one point.

    Only ``CONVERGED`` carries values; every other status has NaN displacement, gradient and ZNCC.
    The integer values are stable: they are stored in output files.
    """

    CONVERGED = _codes.CONVERGED  #: warp increment fell below the tolerance and ZNCC >= min_zncc
    MAX_ITERATIONS = _codes.MAX_ITERATIONS  #: tolerance not reached within max_iterations
    DIVERGED = _codes.DIVERGED  #: warp left the search region or grew without bound
    OUT_OF_BOUNDS = _codes.OUT_OF_BOUNDS  #: the warped subset left the deformed image (shifted inward too)
    TOO_FEW_VALID = _codes.TOO_FEW_VALID  #: fewer valid (in-mask, in-image) pixels than min_valid_fraction
    ILL_CONDITIONED = _codes.ILL_CONDITIONED  #: Hessian singular or too ill-conditioned (no or 1-D texture)
    LOW_ZNCC = _codes.LOW_ZNCC  #: converged, but the match is poorer than min_zncc
    NAN_INPUT = _codes.NAN_INPUT  #: NaN or inf in the image data under the subset
    NOT_COMPUTED = _codes.NOT_COMPUTED  #: not attempted (e.g. no start could be found)
    HIGH_RESIDUAL = _codes.HIGH_RESIDUAL  #: converged, but the residual is beyond noise and interpolation
    ONE_SIDED = _codes.ONE_SIDED  #: the texture lies on one side: it cannot pin the centre's displacement
    AMBIGUOUS = _codes.AMBIGUOUS  #: too little texture to tell a false match; no larger subset confirmed it
    REPEATED = _codes.REPEATED  #: the texture repeats within the search region: the match cannot be unique


#: statuses that say "the correlation itself failed; another start might succeed"
RETRYABLE = (
    Status.MAX_ITERATIONS,
    Status.DIVERGED,
    Status.LOW_ZNCC,
    Status.OUT_OF_BOUNDS,
    Status.NOT_COMPUTED,
    Status.HIGH_RESIDUAL,
    Status.AMBIGUOUS,
)


#: statuses given by the uniqueness checks of :mod:`dic.uniqueness` (not by the IC-GN kernels)
UNIQUENESS = (Status.HIGH_RESIDUAL, Status.ONE_SIDED, Status.AMBIGUOUS, Status.REPEATED)


def status_counts(status: np.ndarray) -> dict[str, int]:
    """Return ``{status name: count}`` for the statuses present in ``status``."""
    values, counts = np.unique(np.asarray(status), return_counts=True)
    return {Status(int(v)).name: int(c) for v, c in zip(values, counts, strict=True)}
