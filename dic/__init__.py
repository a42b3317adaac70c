"""granular-dic: digital image correlation for 2-D granular packings.

>>> import dic
>>> s = dic.Settings(subset=31, shape="affine", interpolation="bicubic")
>>> r = dic.correlate(reference, deformed, points, settings=s)       # doctest: +SKIP
"""

import os

# GNU OpenMP (numba's default threading layer here) keeps a parallel kernel's threads spinning for a while
# after it ends. When the cores are shared -- another process, dask workers, the pipeline's thread pools,
# pyfftw's threads -- the spinning threads take the CPU that the next kernel's threads wait for: measured on 2
# loaded cores, a small parallel kernel then took 4 ms on average (16 ms with OMP_WAIT_POLICY=ACTIVE) against
# 7 us with PASSIVE, and the DIC of a dozen particles 10.7 s of CPU against 2.9 s. Passive threads sleep at
# once; a large kernel does not notice. A user's own setting wins. It must be set before numba starts its
# thread pool (its first parallel kernel), hence here, before anything else of the package is imported.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from dic import strain  # noqa: E402
from dic.correlate import Result, correlate  # noqa: E402
from dic.points import grid_points  # noqa: E402
from dic.sequence import FrameResult, correlate_sequence  # noqa: E402
from dic.settings import Settings  # noqa: E402
from dic.status import Status, status_counts  # noqa: E402

__version__ = "0.1.0"
__all__ = [
    "FrameResult",
    "Result",
    "Settings",
    "Status",
    "correlate",
    "correlate_sequence",
    "grid_points",
    "status_counts",
    "strain",
    "__version__",
]
