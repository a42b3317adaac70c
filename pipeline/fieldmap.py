"""Fig. 1b of a run's frame: the run file's deformed grains over the frame itself, read downsampled.

:func:`downsampled_frame` is the one place the reports read a frame image: a block mean read band by band
through the frame reader (a 500 Mpx frame is never held whole, nor as floats). :func:`draw_field_map` reads
the frame's grains from the run file (:func:`pipeline.store.read_frame_fields`), finds their contacts again
(the touching arcs are not stored) and draws :func:`metrics.figures.plot_field_map`.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import numpy as np

import metrics
from pipeline.config import stored_metrics
from pipeline.store import read_frame_fields, read_run
from tracking import open_frame

log = logging.getLogger("pipeline")

#: bytes of frame rows read at a time while downsampling
BAND_BYTES = 64 * 2**20


def downsampled_frame(path: str | Path, *, max_side: int | None = None) -> tuple[np.ndarray, int]:
    """The frame at ``path``, block-averaged so that its longer side is at most ``max_side`` px.

    Parameters
    ----------
    path : str or Path
        A frame file (any format the frame reader reads).
    max_side : int, optional
        Default `metrics.figures.FIELD_MAP_SIDE`.

    Returns
    -------
    image : ndarray of shape (rows // factor, cols // factor)
        Grey, in the frame's dtype.
    factor : int
        Frame pixels per image pixel along each axis.
    """
    from metrics.figures import FIELD_MAP_SIDE, field_map_factor

    with open_frame(path) as reader:
        f = field_map_factor(reader.shape, max_side=max_side or FIELD_MAP_SIDE)
        rows = max(f, BAND_BYTES // max(reader.shape[1] * reader.dtype.itemsize, 1))
        # a copy: at factor 1 the reader returns a view of its memory map, which closing the reader unmaps
        return np.array(reader.downsample(f, band_rows=rows)), f


def _frame_file(run: Path, name: str) -> Path | None:
    p = Path(name)
    for cand in (p, Path(run).parent / p.name) if not p.is_absolute() else (p,):
        if cand.is_file():
            return cand
    return None


def draw_field_map(
    run: str | Path,
    frame: int,
    path: str | Path,
    *,
    formats: Sequence[str] = ("png", "pdf"),
    max_side: int | None = None,
):
    """Draw Fig. 1b of frame ``frame`` of ``run`` (negative: from the end) to ``path`` (suffix replaced).

    The frame image is looked for where the run read it, then beside the run file; without it the field
    fills the whole map (the returned notes say so).

    Returns
    -------
    metrics.figures.Drawn

    Raises
    ------
    ValueError
        The run or the frame does not exist, or no particle of the frame has a boundary.
    """
    from metrics import figures

    run = Path(run)
    ff = read_frame_fields(run, frame)
    stored = read_run(run).config
    cfg = stored_metrics(stored)
    notes = []
    image, factor, shape = None, 1, None
    src = _frame_file(run, ff.frame_path)
    if src is None:
        notes.append(f"frame image {ff.frame_path} not found: field only")
    else:
        try:
            image, factor = downsampled_frame(src, max_side=max_side)
        except (OSError, ValueError) as e:
            notes.append(f"frame image {src} unreadable ({e}): field only")
    if image is None and ff.box is not None:
        shape = (int(np.ceil(ff.box[3])) + 1, int(np.ceil(ff.box[1])) + 1)
    ok = [i for i, b in enumerate(ff.boundaries) if len(b) >= 3 and np.all(np.isfinite(b))]
    contacts = None
    if len(ok) >= 2:
        box = metrics.Box(*ff.box) if ff.box is not None else None
        contacts = metrics.find_contacts(
            [ff.boundaries[i] for i in ok],
            box=box,
            diameters=ff.diameters[ok],
            tolerance=cfg.contact_tolerance,
            gap=cfg.contact_gap,
        )
    parts = [
        {"boundary": b, "rigid": k == "rigid", "points": x, "vm": vm}
        for b, k, x, vm in zip(ff.boundaries, ff.kinds, ff.points, ff.von_mises, strict=True)
    ]
    drawn = figures.plot_field_map(
        parts,
        path,
        image=image,
        factor=factor,
        frame_shape=shape,
        contacts=contacts,
        pixel_size_mm=(stored.get("metrics") or {}).get("pixel_size_mm"),  # px axes unless the run gives it
        formats=formats,
    )
    drawn.notes[:0] = notes
    for n in notes:
        log.info("field map of %s frame %d: %s", run.name, ff.frame, n)
    return drawn
