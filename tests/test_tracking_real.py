"""Segmentation (and a tracking smoke test) on real photographs from ../shared/data (skipped when absent).

- ptracker_schneebeli_rods (p-tracker example, V. Richefeu & G. Combe; GPL-3.0): the 9 grains listed in
  recentered.data must be found with centres within 3 px.
- pegs_photoelastic_disks (PeGS test image, J. Kollmer; cite Daniels, Kollmer & Puckett, Rev. Sci. Instrum.
  88 (2017) 051808): disks segmented; the count is reported (29 by our visual count of the image).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tracking import segment, track

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
RODS = DATA / "ptracker_schneebeli_rods"
PEGS = DATA / "pegs_photoelastic_disks"


def _need(path: Path) -> None:
    if not path.exists():
        pytest.skip(f"real data not available: {path}")


def _rods_truth() -> np.ndarray:
    lines = (RODS / "recentered.data").read_text().split("\n")
    n = int(lines[0].split()[0])
    rows = [list(map(float, ln.split())) for ln in lines[1:] if ln.strip()]
    assert len(rows) == n == 9
    return np.array(rows)  # x, y, rotation, radius (px)


def test_ptracker_rods_nine_grains_found():
    _need(RODS / "TEST01.tiff")
    truth = _rods_truth()
    table = segment(RODS / "TEST01.tiff")
    d = np.hypot(*(truth[:, None, :2] - table.centroids[None]).transpose(2, 0, 1))
    nearest = d.argmin(axis=1)
    assert len(set(nearest.tolist())) == 9
    assert d.min(axis=1).max() <= 3.0, d.min(axis=1)
    np.testing.assert_allclose(table.radii[nearest], truth[:, 3], rtol=0.1)


def test_ptracker_rods_tracked_into_second_photo():
    _need(RODS / "TEST02.tiff")
    truth = _rods_truth()
    table = segment(RODS / "TEST01.tiff")
    tracks = track([RODS / "TEST01.tiff", RODS / "TEST02.tiff"], table)
    nearest = np.hypot(*(truth[:, None, :2] - table.centroids[None]).transpose(2, 0, 1)).argmin(axis=1)
    # every grain of the photo is followed (most move ~2 px right; the one at (147, 257) jumps by ~(10, 9) px
    # and turns ~5 deg, which the rotation-aware template search recovers)
    assert tracks.ok[1].all()
    assert tracks.zncc[1].min() > 0.9
    # there is no truth for the second photo: check against an independent measurement, the segmentation of
    # the second photo itself (its centroids are good to ~1 px, less than any grain moves)
    second = segment(RODS / "TEST02.tiff")
    d = np.hypot(*(tracks.centroid[1][:, None] - second.centroids[None]).transpose(2, 0, 1)).min(axis=1)
    assert d.max() <= 2.0, d
    assert np.median(d) <= 0.3, d
    jump = nearest[np.argmin(np.hypot(*(truth[:, :2] - [147.1, 256.9]).T))]
    np.testing.assert_allclose(tracks.translation[1, jump], [9.8, 9.05], atol=0.5)
    assert abs(tracks.angle[1, jump]) > 3.0


def test_pegs_photoelastic_disks_segmented(record_property):
    _need(PEGS / "Step09-0001.jpg")
    table = segment(PEGS / "Step09-0001.jpg", channel=0)  # the disks are red, the floor grey-green
    n = len(table)
    record_property("pegs_disk_count", n)
    assert 27 <= n <= 33, f"{n} disks"
    # two sizes of disk, none cut by the frame edge
    r = np.sort(table.radii)
    assert r[0] > 40 and r[-1] < 90 and r[-1] / r[0] > 1.2
    assert not any(p.on_border for p in table)
    luma = segment(PEGS / "Step09-0001.jpg")  # the default grey conversion works too
    assert len(luma) == n
