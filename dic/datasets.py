"""Readers for the public DIC Challenge translation series (SEM/iDICs DIC Challenge 1.0).

The images are not shipped; point these functions at a folder laid out as the Challenge distributes them.
Cite Reu et al., Exp. Mech. 58 (2018) 1067, doi:10.1007/s11340-017-0349-0, wherever a result on them is
reported.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

__all__ = ["TranslationFrame", "translation_series"]


@dataclass(frozen=True)
class TranslationFrame:
    path: Path
    u: float
    v: float


def translation_series(folder: str | Path) -> tuple[Path, list[TranslationFrame]]:
    """Reference image and the frames with their known uniform shift ``(u, v)`` in pixels.

    Understands sample 1 (``trxy_s2_KK.tif``: ``u = +0.05 k``, ``v = -0.05 k``) and samples 2, 3 and 5
    (``... X0.10 Y0.10 ...tif`` names relative to ``... Reference.tif``; sample 2 follows sample 1's rule).
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"folder {folder} does not exist")
    numbered = sorted(folder.glob("trxy_s2_*.tif")) or sorted(folder.glob("trs2_b8_*.tif"))
    if numbered:
        frames = []
        for k, p in enumerate(numbered):
            if int(re.findall(r"(\d+)\.tif$", p.name)[0]) != k:
                raise ValueError(f"{p}: frames are not numbered 00, 01, ... in order")
            frames.append(TranslationFrame(p, 0.05 * k, -0.05 * k))
        return numbered[0], frames[1:]
    refs = sorted(folder.glob("* Reference.tif"))
    if len(refs) != 1:
        raise ValueError(f"{folder}: expected one '* Reference.tif', found {len(refs)}")
    frames = []
    for p in sorted(folder.glob("*.tif")):
        m = re.search(r"X(-?[\d.]+) Y(-?[\d.]+)", p.name)
        if m and p != refs[0]:
            frames.append(TranslationFrame(p, float(m[1]), float(m[2])))
    if not frames:
        raise ValueError(f"{folder}: no frame named with its shift ('... X0.10 Y0.10 ...tif')")
    return refs[0], frames
