"""Per-point status codes, as the kernels return them (DESIGN.md: "status, not sentinels").

Plain integers, so that the numba kernels (CPU and CUDA) see them as compile-time constants; the public
enum :class:`dic.Status` is built on them. The values are stable: they are stored in output files.
"""

from __future__ import annotations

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
AMBIGUOUS = 11  #: too little texture to tell a false match, and a larger subset did not confirm it
REPEATED = 12  #: the subset's texture repeats within the search region: its match cannot be unique
