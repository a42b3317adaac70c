"""Tunables and calibration defaults of ``metrics`` (one place, as STYLE.md asks).

Lengths are in pixels inside the package; physical units appear only where a calibration is passed.
:class:`MetricsSettings` gathers the ones a run chooses (the ``[metrics]`` table of ``dic-run``), with
these constants as its defaults; its docstring is the documentation of that table.
"""

from __future__ import annotations

from dataclasses import dataclass

#: scanner resolution of the letter, dots per inch
SCANNER_DPI: float = 2400.0
#: default pixel size in mm (25.4 mm / 2400 dpi = 10.58 um/px)
PIXEL_SIZE_MM: float = 25.4 / SCANNER_DPI
#: particle (cylinder) height in mm, used to turn a force into a 2-D stress
GRAIN_HEIGHT_MM: float = 15.0
#: two deformed boundaries touch where they come closer than this, in px; 0: where they overlap (the measured
#: shapes interpenetrate by the indentation the DIC cannot resolve), whatever the resolution (metrics.contacts)
CONTACT_TOLERANCE_PX: float = 0.0
#: two deformed boundaries closer than this are in contact, px, even where they do not overlap: the measured
#: boundaries' error at a contact. Two grains that touch show a gap of up to ~0.2 px between their measured
#: boundaries at 4 and 10 px/mm (the segmentation places a contour 0.04-0.05 px inside the true boundary
#: along a bridged contact, 0.015-0.02 px on a free edge, and each boundary is good to ~0.05 px): without it
#: a light contact (an indentation below that error) is missed. A measurement error in px, the same at any
#: resolution in px; in mm it shrinks as the resolution grows, as the boundaries' error does (metrics.contacts)
CONTACT_GAP_PX: float = 0.2
#: boundaries closer than this carry force in the force balance (`metrics.MetricsSettings.force_balance`)
#: without being counted as contacts, px: the loaded contacts the boundaries missed. On the 40-grain
#: mechanical bench at 4 px/mm (kappa 1) the frames of 1-110 Pa each missed one or two, 0.21-0.41 px apart
#: (10-30 mN at 14 and 107 Pa), and the balance then dropped the grains around them: Z 1.80 for a true 2.75.
#: Worst |dZ| over the 60 frames (kappa 1 / 0.5): none 0.95 / 0.25; 0.3 px 0.35 / 0.10; 0.42 and 0.5 px
#: 0.35-0.40 / 0.10 (a wider support loads pairs that touch without force: 6 more at 910 Pa); 1 px 0.40 / 0.10
BALANCE_SUPPORT_GAP_PX: float = 0.3
#: particles with fewer contacts than this are rattlers (removed iteratively)
RATTLER_MIN_CONTACTS: int = 2
#: stress threshold of the jamming point, in Pa (the letter: 1 kPa)
JAMMING_PRESSURE_PA: float = 1.0e3
#: valid DIC points used to extrapolate the displacement to each boundary point (local affine fit)
BOUNDARY_NEIGHBOURS: int = 8
#: a rigid grain whose reference contour lies within this RMS distance of its least-squares circle is carried
#: as that circle (metrics.fields.rigid_outline), px: a rigid body keeps its shape, and the segmented contour of
#: a speckled disk wanders +-0.15-0.3 px about it (the speckle at the edge moves the half-level crossing; RMS
#: 0.065 px at 4 px/mm), which left touching rigid pairs up to 0.29 px apart, beyond the contact gap
RIGID_CIRCLE_RMS_PX: float = 0.15
#: Gaussian sigma along the arc of a soft grain's edge offsets (metrics.fields.edge_outline), px: the speckle at
#: the edge moves each crossing by ~0.1 px; the segmentation smooths its contours by the same 2 px
EDGE_SMOOTHING_PX: float = 2.0
#: where a soft grain's edge is hidden (a contact, a neck narrower than 1.5 px), its outline takes this fraction
#: of the offset interpolated from the edges seen on both sides (metrics.fields.edge_outline): 0 keeps the
#: field's outline, which misses the bulge, 1 carries the bulge across and into the neighbour. Chosen on the
#: 40-grain mechanical bench (kappa 0.5 at 4 and 10 px/mm, kappa 1 at 4 px/mm; worst |d<a>| past step 0: 0 ->
#: 1.4e-3, 3.5e-3, 1.1e-4; 1 -> 2.8e-3, 1.6e-3, 5.1e-4; 0.5 -> 8.4e-4, 1.1e-3, 1.4e-4), a heuristic, checked on
#: runs not used to choose it: kappa 1 at 10 px/mm 2.6e-4 (6.8e-3 from the boundaries), the letter's 94.5 px/mm
#: (12 grains, kappa 0.5) 1.5e-3 (1.7e-2)
EDGE_HIDDEN_FRACTION: float = 0.5
#: an edge offset that folds the outline back (its tangent reversed against the field outline's: an edge found
#: 2-4 px out beside a contact's corner, where the field outline curves tightly) is not trusted: it and this
#: many vertices either side are treated as hidden (metrics.fields.edge_outline). On the 40-grain bench at
#: kappa 0.5, 4 px/mm, one grain's fold put <a> 2.35e-3 off in the last frame (1.21e-3 without it); the other
#: runs have no fold
EDGE_FOLD_VERTICES: int = 2
#: the walls of the compression box, by the coordinate they fix
WALLS = ("x_min", "x_max", "y_min", "y_max")

__all__ = [
    "SCANNER_DPI",
    "PIXEL_SIZE_MM",
    "GRAIN_HEIGHT_MM",
    "CONTACT_TOLERANCE_PX",
    "CONTACT_GAP_PX",
    "BALANCE_SUPPORT_GAP_PX",
    "RATTLER_MIN_CONTACTS",
    "JAMMING_PRESSURE_PA",
    "BOUNDARY_NEIGHBOURS",
    "RIGID_CIRCLE_RMS_PX",
    "EDGE_SMOOTHING_PX",
    "EDGE_HIDDEN_FRACTION",
    "EDGE_FOLD_VERTICES",
    "WALLS",
    "MetricsSettings",
]


@dataclass(frozen=True, kw_only=True)
class MetricsSettings:
    """Calibration and tunables of the per-frame observables and the loading (``[metrics]`` of a run).

    Parameters
    ----------
    pixel_size_mm : float
        Pixel size, mm (2400 dpi: 25.4 / 2400 = 0.01058 mm).
    grain_height_mm : float
        Cylinder height, mm: a force f becomes the stress P = f / (piston length x height).
    contact_tolerance : float
        Two deformed boundaries touch where they come closer than this, px; the contact length counts the
        boundary within it. 0 (default): two grains touch where their measured boundaries overlap, over the
        length of the overlap, at any resolution (a positive tolerance lengthens every contact by about
        2 sqrt(2 t R) and, in px, means a different distance at each resolution).
    contact_gap : float
        Two deformed boundaries (a boundary and a wall) closer than this are in contact, px, even where
        they do not overlap (their contact length, within ``contact_tolerance``, may then be 0): the
        boundaries' error at a contact (`metrics.config.CONTACT_GAP_PX`). 0: only where they overlap.
    box : tuple or None
        (x_min, x_max, y_min, y_max) of the box in frame 0, px; None: the particles' extent in each frame.
    piston_wall : str
        The wall that moves: x_min, x_max, y_min or y_max.
    piston_step : float
        Piston advance per frame, px (0: the box of frame 0 in every frame).
    piston_length_mm : float or None
        Piston length, mm; None: the box side it faces.
    jamming_pressure : float
        The jamming point is the first frame with P above this, Pa (the letter: 1 kPa).
    rigid_boundary : bool
        True (default): a rigid grain's deformed boundary is its reference contour carried by the rigid
        motion fitted to all its DIC points (`metrics.rigid_boundary`: the boundary error is the reference
        contour's; a contour within `RIGID_CIRCLE_RMS_PX` of a circle is carried as that circle,
        `metrics.fields.rigid_outline`); False: extrapolated from the nearest points like a soft grain's
        (`metrics.deformed_boundary`, which adds their noise: 0.05-0.1 px at the demo's contacts).
    edges : bool
        True (default): ``dic-run`` finds each soft grain's visible edge in every frame (`tracking.edges`) and
        takes its area, perimeter and asphericity, and the packing fraction, from that outline with the
        contacts' facets cut (`metrics.observables`); False: from the deformed boundaries (for images whose
        grains show no clean edge against the background). The contacts are the boundaries' either way.
    unloaded_force : float
        N; with a force log, a frame whose piston force is at most this counts no contact (Z = 0, no
        contact lengths): frictionless grains with no in-plane body force, quasi-static, store no more than
        the work of the piston, so before the piston first pushes no contact carries force, whatever two
        boundaries show within their error (grains resting against each other); and after an avalanche
        that unloads the piston (the force falls to the sensors' noise: the packing has unjammed) the
        contacts that remain carry no more than that noise. Give the sensors' noise on a frame's mean.
        0 (default): off (with friction or gravity a packing can hold forces the piston does not see).
    force_balance : bool
        True: with the box given (``box``), a contact counts only where some static equilibrium of the
        frame's contact network can load it (`metrics.contacts.loadable`: every grain's contact forces
        balance, within `metrics.contacts.BALANCE_SLACK`, with ``contact_friction``): two boundaries that
        touch within their error but cannot press (a grain held by one contact, or by contacts that do not
        face each other) are not a contact. For grains free of in-plane body forces (the letter's, on oiled
        glass; the mechanical demo's, which turns it on). On the 40-grain mechanical bench at 4 px/mm
        (`bench/bench_compaction_pipeline.py`, frictionless), the worst |ΔZ| over every frame went 0.40 ->
        0.20 (kappa 1) and 1.00 -> 0.70 (kappa 0.5, at 6 Pa, a packing half unjammed), over the frames above
        1 kPa 0.20 -> 0.10 and 0.10 -> 0.10; contacts counted that the solver's truth has not, summed over
        the frames, 117 -> 30 and 80 -> 36, true ones missed 10 -> 16 and 6 -> 10; the fits of Z_J and
        alpha agree with the truth's at kappa 0.5 (7.7 and 4.7 sigma apart before). Those figures are of a
        truth solved to 2 mN near jamming; on the truth solved to 0.05 mN (`synthetic.compaction`'s
        ``force_floor_N``), every frame, kappa 1 / 0.5: without the balance 0.50 / 0.25, with it and its
        support (``balance_support_gap``) 0.35 / 0.10 at 4 px/mm, 0.25 / 0.10 at 10 px/mm. False (default):
        every contact the boundaries show.
    balance_support_gap : float
        px; in that balance, pairs of boundaries (and a boundary and a wall) this close that do not touch
        may carry force too, without being counted (`metrics.contacts.loadable`'s ``support``,
        `metrics.config.BALANCE_SUPPORT_GAP_PX`, 0.3): a loaded contact the boundaries missed by a fraction
        of a pixel no longer unbalances the grains around it; where the force log shows the piston pressing
        and the balance loads no contact on it, wider (`metrics.observables.BALANCE_SUPPORT_WIDENING`). 0:
        none.
    subset_smoothing : bool
        True: the soft grains' ``<C>`` is taken from their subset gradients corrected for the subsets'
        smoothing (`dic.strain.subset_smoothing_correction`; `metrics.frame_observables` needs the subset size
        and grid step, which ``dic-run`` gives). False (default): the subsets' gradients as measured. At the
        grains' points the correction is right: on the 40-grain mechanical bench
        (`bench/bench_compaction_pipeline.py`, κ 0.5, last frame, 31 kPa) the mean's error there goes -8.4e-3
        -> -2.9e-3 at 4 px/mm and -2.8e-3 -> -1.6e-3 at 10 px/mm. Against the whole grains it exposes what
        the points miss, the outer millimetre where the strain peaks at the contacts (the exact field's mean
        there is 5.7e-3 and 3.5e-3 below the points'), which the uncorrected reading partly cancelled: the
        worst frame's |Δ<C>| goes 3.5e-3 -> 2.8e-3 (κ 0.5) and 1.25e-3 -> 0.30e-3 (κ 1) at 4 px/mm, but
        0.75e-3 -> 1.89e-3 at 10 px/mm (κ 0.5); the fits agreeing with the truth's stay 10 and 8 of 12 at
        4 px/mm (C_c 3.2 -> 2.2 sigma, the large-strain slope at κ 1 1.5 -> 0.2 sigma) and go 11 -> 10 at
        10 px/mm (C_c 1.2 -> 2.2 sigma), on the κ-list demo 10 -> 9 at κ 1 (C_c 2.4 sigma). Off until the
        band is corrected too.
    contact_zones : bool
        True (default): a soft grain's ``sigma_C`` (its ``vm_std`` and the frame's ``vm_std_soft``) adds, where
        the DIC points do not reach, each of its contacts' plane Hertz field (`metrics.hertz`: half-width and
        radii from the contact's measured length and the grains' sizes, so no modulus needed; frictionless,
        plane stress). Under a contact the surface is compressed by ``p0 / E``, 0.04-0.1 in C, within a
        pixel or two of the edge at 4 px/mm, where no subset reads it: there the grains' spread holds half of
        the exact field's variance. Each point is taken to read the zones' strain through its strain window
        (`metrics.hertz.zone_strain_stats`'s ``window``). On the κ-list demo (κ 0.5, 4 px/mm) ``sigma_C`` went
        6.1e-3 / 1.10e-2 / 3.15e-2 -> 9.3e-3 / 1.51e-2 / 3.58e-2 for the truth's 8.8e-3 / 1.60e-2 / 4.13e-2 at
        4.4 / 9.5 / 29 kPa. ``<C>`` stays the subsets' (module
        docstring). A contact's length sizes its field: with a ``contact_tolerance`` every length, and so
        every field, is longer. False: the points' spread alone (for contacts that do not press).
    poisson_ratio : float
        In-plane Poisson ratio of the soft grains in plane stress, for those Hertz fields (default 0.5, the
        incompressible silicone of the letter).
    contact_friction : float
        Coulomb coefficient of the grains' contacts in that balance (default 0: frictionless, as the
        mechanical demo's grains; the letter's slippery grains jam at Z_J = 3.77, near the frictionless 4).
        A larger one keeps more contacts: at 1, a grain wedged between two walls at a right angle holds.
    """

    pixel_size_mm: float = PIXEL_SIZE_MM
    grain_height_mm: float = GRAIN_HEIGHT_MM
    contact_tolerance: float = CONTACT_TOLERANCE_PX
    contact_gap: float = CONTACT_GAP_PX
    box: tuple | None = None
    piston_wall: str = "x_max"
    piston_step: float = 0.0
    piston_length_mm: float | None = None
    jamming_pressure: float = JAMMING_PRESSURE_PA
    rigid_boundary: bool = True
    edges: bool = True
    unloaded_force: float = 0.0
    force_balance: bool = False
    balance_support_gap: float = BALANCE_SUPPORT_GAP_PX
    contact_friction: float = 0.0
    subset_smoothing: bool = False
    contact_zones: bool = True
    poisson_ratio: float = 0.5

    def __post_init__(self) -> None:
        if self.piston_wall not in WALLS:
            raise ValueError(f"metrics.piston_wall={self.piston_wall!r}: must be one of {', '.join(WALLS)}")
        if self.box is not None and len(self.box) != 4:
            raise ValueError(f"metrics.box={self.box!r}: must be [x_min, x_max, y_min, y_max]")
        if not self.pixel_size_mm > 0 or not self.grain_height_mm > 0:
            raise ValueError("metrics.pixel_size_mm and metrics.grain_height_mm must be > 0")
        if not self.contact_tolerance >= 0:
            raise ValueError(f"metrics.contact_tolerance={self.contact_tolerance!r}: must be >= 0")
        if not self.contact_gap >= 0:
            raise ValueError(f"metrics.contact_gap={self.contact_gap!r}: must be >= 0")
        if not self.unloaded_force >= 0:
            raise ValueError(f"metrics.unloaded_force={self.unloaded_force!r}: must be >= 0")
        if not self.balance_support_gap >= 0:
            raise ValueError(f"metrics.balance_support_gap={self.balance_support_gap!r}: must be >= 0")
        if not 0.0 <= self.poisson_ratio <= 0.5:
            raise ValueError(f"metrics.poisson_ratio={self.poisson_ratio!r}: must be in [0, 0.5]")
        if not self.contact_friction >= 0:
            raise ValueError(f"metrics.contact_friction={self.contact_friction!r}: must be >= 0")
