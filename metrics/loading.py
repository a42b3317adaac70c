"""Global loading: the force log, its synchronisation with the frames, stress, strain and the jamming point.

The piston is driven stepwise: it moves (0.5 mm at 2 mm/min in the letter), stops, the packing relaxes
(1 min) and a frame is scanned. The force of a frame is the mean of the log over a *relaxed window* of its
step. Windows are ``(K, 2)`` arrays of ``[start, end]`` times (s, clock of the log), built either from the
frame timestamps (`windows_before_frames`) or from the step boundaries (`windows_end_of_steps`), then
averaged by `frame_forces`.

Units: time in s, force in N, lengths in mm, stress in Pa (pass ``time_scale`` / ``force_scale`` to
`read_force_log` when the file uses others).
"""

from __future__ import annotations

import csv
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from metrics.config import GRAIN_HEIGHT_MM, JAMMING_PRESSURE_PA

logger = logging.getLogger(__name__)

__all__ = [
    "ForceLog",
    "read_force_log",
    "windows_before_frames",
    "windows_end_of_steps",
    "FrameForces",
    "frame_forces",
    "stress",
    "global_strain",
    "JammingPoint",
    "jamming_point",
]


@dataclass(frozen=True)
class ForceLog:
    """A force log.

    Attributes
    ----------
    time : ndarray of shape (T,)
        Sample times, s, increasing.
    forces : ndarray of shape (T, S)
        Force of each of the S sensors (1 or 2), N.
    names : tuple of str, length S
        Sensor column names (from the header, else ``"sensor0"``, ...).
    """

    time: np.ndarray
    forces: np.ndarray
    names: tuple[str, ...]

    @property
    def total(self) -> np.ndarray:
        """Global force ``f``: the sum of the sensors, ndarray of shape (T,), N."""
        return self.forces.sum(axis=1)


def _parse_float(text: str) -> float:
    try:
        return float(text.strip().replace(",", ".")) if text.strip() else float("nan")
    except ValueError:
        return float("nan")


def read_force_log(
    path: str | Path,
    *,
    time_column: int = 0,
    force_columns: tuple[int, ...] | None = None,
    delimiter: str | None = None,
    time_scale: float = 1.0,
    force_scale: float = 1.0,
    require_increasing: bool = False,
) -> ForceLog:
    """Read a force log written as delimited text (~100 Hz: a time column and one or two force columns).

    Parameters
    ----------
    path : str or Path
    time_column : int, default 0
        Column of the time stamps.
    force_columns : tuple of int, optional
        Columns of the sensors; default every other column (one or two are expected).
    delimiter : str, optional
        Column separator; sniffed among ``, ; tab space`` when omitted. Unless the separator is a comma, a
        decimal comma is accepted.
    time_scale, force_scale : float, default 1
        Factors taking the file's units to s and N (e.g. ``time_scale=1e-3`` for ms).
    require_increasing : bool, default False
        Refuse a log whose times go back (ValueError naming the row) instead of sorting it.

    Returns
    -------
    ForceLog
        Rows with a non-numeric or missing time are dropped, and so are rows with a missing force (both
        counted in the log); rows are sorted by time.

    Raises
    ------
    ValueError
        No numeric row, or a file with no force column; with ``require_increasing``, a time before the one
        of the row above.
    """
    path = Path(path)
    text = path.read_text(encoding="utf-8", errors="replace")
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise ValueError(f"{path}: empty force log")
    if delimiter is None:
        try:
            delimiter = csv.Sniffer().sniff("\n".join(lines[:20]), delimiters=",;\t ").delimiter
        except csv.Error:
            delimiter = ","
    rows = list(csv.reader(lines, delimiter=delimiter, skipinitialspace=True))
    if delimiter == " ":
        rows = [[c for c in r if c] for r in rows]
    header = None
    if any(np.isnan(_parse_float(c)) for c in rows[0]):
        header, rows = rows[0], rows[1:]
    width = max((len(r) for r in rows), default=0)
    if width < 2:
        raise ValueError(f"{path}: a force log needs a time column and at least one force column")
    table = np.full((len(rows), width), np.nan)
    for r, row in enumerate(rows):
        for c, cell in enumerate(row):
            table[r, c] = _parse_float(cell)
    if force_columns is None:
        force_columns = tuple(c for c in range(width) if c != time_column)
    cols = list(force_columns)
    t = table[:, time_column] * time_scale
    f = table[:, cols] * force_scale
    good = np.isfinite(t) & np.all(np.isfinite(f), axis=1)
    if not np.any(good):
        raise ValueError(f"{path}: no numeric row")
    if not np.all(good):
        logger.warning(
            "read_force_log: %s: dropped %d of %d rows (missing values)", path, (~good).sum(), len(t)
        )
    if require_increasing:
        tg = t[good]
        back = np.nonzero(np.diff(tg) < 0)[0]
        if back.size:
            j = int(back[0]) + 1
            row = int(np.nonzero(good)[0][j]) + 1 + (header is not None)
            raise ValueError(f"{path}: time {tg[j]:g} s on data line {row} goes back (the data line above has {tg[j - 1]:g} s)")
    order = np.argsort(t[good], kind="stable")
    names = (
        tuple(header[c] for c in cols)
        if header is not None
        else tuple(f"sensor{i}" for i in range(len(cols)))
    )
    return ForceLog(time=t[good][order], forces=f[good][order], names=names)


def windows_before_frames(frame_times: np.ndarray, *, duration: float = 30.0, gap: float = 0.0) -> np.ndarray:
    """Relaxed windows ending ``gap`` s before each frame timestamp.

    Parameters
    ----------
    frame_times : ndarray of shape (K,)
        Time of each frame (start of its scan), s, on the clock of the force log.
    duration : float, default 30
        Window length, s (the letter relaxes 60 s before scanning; the second half is the relaxed part).
    gap : float, default 0
        Offset of the window end before the frame time, s (negative values extend into the scan).

    Returns
    -------
    ndarray of shape (K, 2)
        ``[start, end]`` of each window, s.
    """
    t = np.asarray(frame_times, dtype=np.float64).ravel()
    if duration <= 0:
        raise ValueError(f"duration must be positive, got {duration}")
    return np.stack([t - gap - duration, t - gap], axis=1)


def windows_end_of_steps(step_starts: np.ndarray, *, duration: float = 30.0) -> np.ndarray:
    """Relaxed windows: the last ``duration`` s of each loading step.

    Parameters
    ----------
    step_starts : ndarray of shape (K + 1,)
        Times at which the piston starts to move for each of K steps, followed by the end of the last step,
        s. Step ``k`` is ``[step_starts[k], step_starts[k + 1])``.
    duration : float, default 30
        s; must be shorter than every step.

    Returns
    -------
    ndarray of shape (K, 2)
    """
    b = np.asarray(step_starts, dtype=np.float64).ravel()
    if len(b) < 2 or np.any(np.diff(b) <= 0):
        raise ValueError("step_starts must hold at least two increasing times")
    if duration <= 0 or duration > np.diff(b).min():
        raise ValueError(f"duration must be positive and shorter than every step, got {duration}")
    return np.stack([b[1:] - duration, b[1:]], axis=1)


@dataclass(frozen=True)
class FrameForces:
    """Mean global force over each relaxed window.

    Attributes
    ----------
    mean, std : ndarray of shape (K,)
        Mean and standard deviation of the total force ``f`` in each window, N; NaN for an empty window.
    per_sensor : ndarray of shape (K, S)
        Mean force of each sensor, N.
    n_samples : ndarray of shape (K,), int
    """

    mean: np.ndarray
    std: np.ndarray
    per_sensor: np.ndarray
    n_samples: np.ndarray


def frame_forces(log: ForceLog, windows: np.ndarray) -> FrameForces:
    """Average the force log over relaxed windows (one per frame).

    Parameters
    ----------
    log : ForceLog
    windows : ndarray of shape (K, 2)
        ``[start, end]`` times, s (`windows_before_frames`, `windows_end_of_steps`); samples with
        ``start <= t <= end`` are averaged.

    Returns
    -------
    FrameForces
    """
    w = np.asarray(windows, dtype=np.float64).reshape(-1, 2)
    lo = np.searchsorted(log.time, w[:, 0], side="left")
    hi = np.searchsorted(log.time, w[:, 1], side="right")
    total = log.total
    k, s = len(w), log.forces.shape[1]
    mean, std, per = np.full(k, np.nan), np.full(k, np.nan), np.full((k, s), np.nan)
    n = np.maximum(hi - lo, 0)
    for i in np.nonzero(n > 0)[0]:
        mean[i] = total[lo[i] : hi[i]].mean()
        std[i] = total[lo[i] : hi[i]].std()
        per[i] = log.forces[lo[i] : hi[i]].mean(axis=0)
    if np.any(n == 0):
        logger.warning("frame_forces: %d of %d windows hold no sample", int((n == 0).sum()), k)
    return FrameForces(mean=mean, std=std, per_sensor=per, n_samples=n)


def stress(
    force: np.ndarray | float, piston_length_mm: float, *, grain_height_mm: float = GRAIN_HEIGHT_MM
) -> np.ndarray:
    """Global stress ``P = f / (L_piston × h)``.

    Parameters
    ----------
    force : float or ndarray of shape (K,)
        Global force ``f``, N.
    piston_length_mm : float
        Length of the piston's moving edge (the wall the force acts on), mm.
    grain_height_mm : float, default 15
        Particle height ``h``, mm.

    Returns
    -------
    float or ndarray of shape (K,)
        Stress, Pa.
    """
    if piston_length_mm <= 0 or grain_height_mm <= 0:
        raise ValueError("piston length and grain height must be positive")
    return np.asarray(force, dtype=np.float64) / (piston_length_mm * 1e-3 * grain_height_mm * 1e-3)


def global_strain(box_length: np.ndarray, *, initial_length: float | None = None) -> np.ndarray:
    """Global strain ``ε = (L_0 - L) / L_0`` along the compression axis (positive in compression).

    Parameters
    ----------
    box_length : ndarray of shape (K,)
        Distance between the piston and the opposite wall at each frame, any length unit.
    initial_length : float, optional
        ``L_0``; default ``box_length[0]``.

    Returns
    -------
    ndarray of shape (K,), dimensionless
    """
    L = np.asarray(box_length, dtype=np.float64).ravel()
    L0 = float(L[0]) if initial_length is None else float(initial_length)
    if not L0 > 0:
        raise ValueError(f"initial length must be positive, got {L0}")
    return (L0 - L) / L0


@dataclass(frozen=True)
class JammingPoint:
    """The jamming point: the first frame whose stress exceeds the threshold.

    Attributes
    ----------
    index : int
        Frame index.
    phi_J : float
        Packing fraction there.
    P_J : float
        Stress there, Pa.
    Z_J : float
        Coordination there (NaN when no Z was given).
    threshold : float
        Pa.
    """

    index: int
    phi_J: float
    P_J: float
    Z_J: float
    threshold: float


def jamming_point(
    phi: np.ndarray, P: np.ndarray, Z: np.ndarray | None = None, *, threshold: float = JAMMING_PRESSURE_PA
) -> JammingPoint:
    """Jamming point ``φ_J`` (and ``Z_J``): the first frame where ``P > threshold``.

    Parameters
    ----------
    phi : ndarray of shape (K,)
        Packing fraction per frame, in frame order.
    P : ndarray of shape (K,)
        Stress per frame, Pa; NaN frames never count as jammed.
    Z : ndarray of shape (K,), optional
        Coordination per frame (with or without rattlers, as the caller chooses).
    threshold : float, default 1 kPa
        Pa.

    Returns
    -------
    JammingPoint

    Raises
    ------
    ValueError
        No frame exceeds the threshold.
    """
    phi = np.asarray(phi, dtype=np.float64).ravel()
    P = np.asarray(P, dtype=np.float64).ravel()
    if phi.shape != P.shape or (Z is not None and np.shape(Z) != phi.shape):
        raise ValueError("phi, P and Z must have the same shape")
    above = np.nonzero(np.nan_to_num(P, nan=-np.inf) > threshold)[0]
    if len(above) == 0:
        raise ValueError(f"no frame has P > {threshold} Pa: the packing never jams in this run")
    i = int(above[0])
    z = float(np.asarray(Z, dtype=np.float64).ravel()[i]) if Z is not None else float("nan")
    return JammingPoint(index=i, phi_J=float(phi[i]), P_J=float(P[i]), Z_J=z, threshold=float(threshold))
