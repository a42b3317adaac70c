"""granular-dic: digital image correlation for 2-D granular packings.

>>> import dic
>>> s = dic.Settings(subset=31, shape="affine", interpolation="bicubic")
>>> r = dic.correlate(reference, deformed, points, settings=s)       # doctest: +SKIP
"""

from dic import strain
from dic.correlate import Result, correlate
from dic.points import grid_points
from dic.sequence import FrameResult, correlate_sequence
from dic.settings import Settings
from dic.status import Status, status_counts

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
