"""Per-point status codes shared by every layer (DESIGN.md: "status, not sentinels")."""

from __future__ import annotations

from enum import IntEnum

import numpy as np


class Status(IntEnum):
    """Outcome of the correlation of one point.

    Only ``CONVERGED`` carries values; every other status has NaN displacement, gradient and ZNCC.
    The integer values are stable: they are stored in output files.
    """

    CONVERGED = 0  #: warp increment fell below the tolerance and ZNCC >= min_zncc
    MAX_ITERATIONS = 1  #: tolerance not reached within max_iterations
    DIVERGED = 2  #: warp left the search region or grew without bound
    OUT_OF_BOUNDS = 3  #: the warped subset left the deformed image
    TOO_FEW_VALID = 4  #: fewer valid (in-mask, in-image) pixels than min_valid_fraction of the subset
    ILL_CONDITIONED = 5  #: Hessian singular or too ill-conditioned (no texture, 1-D texture)
    LOW_ZNCC = 6  #: converged, but the match is poorer than min_zncc
    NAN_INPUT = 7  #: NaN or inf in the image data under the subset
    NOT_COMPUTED = 8  #: not attempted (e.g. no start could be found)
    HIGH_RESIDUAL = 9  #: converged, but the residual is more than noise and interpolation leave (false match)
    ONE_SIDED = 10  #: the subset's texture lies on one side: it cannot pin the displacement at its centre
    AMBIGUOUS = 11  #: too little texture to tell the match from a false one, and a larger subset did not confirm it
    REPEATED = 12  #: the subset's texture repeats within the search region: its match cannot be unique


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
