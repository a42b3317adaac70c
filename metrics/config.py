"""Tunables and calibration defaults of ``metrics`` (one place, as STYLE.md asks).

Lengths are in pixels inside the package; physical units appear only where a calibration is passed.
"""

from __future__ import annotations

#: scanner resolution of the letter, dots per inch
SCANNER_DPI: float = 2400.0
#: default pixel size in mm (25.4 mm / 2400 dpi = 10.58 um/px)
PIXEL_SIZE_MM: float = 25.4 / SCANNER_DPI
#: particle (cylinder) height in mm, used to turn a force into a 2-D stress
GRAIN_HEIGHT_MM: float = 15.0
#: two deformed boundaries touch where they come closer than this, in px (about 21 um at 2400 dpi)
CONTACT_TOLERANCE_PX: float = 2.0
#: particles with fewer contacts than this are rattlers (removed iteratively)
RATTLER_MIN_CONTACTS: int = 2
#: stress threshold of the jamming point, in Pa (the letter: 1 kPa)
JAMMING_PRESSURE_PA: float = 1.0e3
#: valid DIC points used to extrapolate the displacement to each boundary point (local affine fit)
BOUNDARY_NEIGHBOURS: int = 8

__all__ = [
    "SCANNER_DPI",
    "PIXEL_SIZE_MM",
    "GRAIN_HEIGHT_MM",
    "CONTACT_TOLERANCE_PX",
    "RATTLER_MIN_CONTACTS",
    "JAMMING_PRESSURE_PA",
    "BOUNDARY_NEIGHBOURS",
]
