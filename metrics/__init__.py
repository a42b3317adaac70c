"""From displacement fields to the letter's observables, laws and figures (layer 4, DESIGN.md).

Modules
-------
- `metrics.fields`: von Mises measure of C per point and per particle, deformed boundaries.
- `metrics.geometry`: polygon area, perimeter, asphericity, signed distance; the compression `Box`;
  packing fraction.
- `metrics.contacts`: contacts from the proximity of deformed boundaries, contact lengths, coordination
  with and without rattlers.
- `metrics.loading`: force log, synchronisation with the frames, stress, global strain, jamming point.
- `metrics.observables`: everything one frame yields (strain fields, boundaries, packing fraction,
  contacts, coordination, soft-grain statistics) as one typed `FrameObservables`.
- `metrics.laws`: compaction law (eq. 1) and the fits, each returning a frozen `FitResult`.
- `metrics.kappa`: several runs, one per softness ratio κ: per-run and joint fits, κ series, truth comparison.
- `metrics.figures`: the letter's figures, for one run or several (imported on demand: ``from metrics import
  figures``).
- `metrics.config`: tunables and calibration defaults (`MetricsSettings`: those a run chooses).

Lengths are in px unless a function says otherwise; forces in N, stresses in Pa.
"""

from metrics import config, kappa
from metrics.config import MetricsSettings
from metrics.contacts import (
    Contacts,
    Coordination,
    contact_length_along,
    coordination,
    facet_outlines,
    find_contacts,
    lengths_from_outlines,
    no_contacts,
)
from metrics.fields import (
    StrainStats,
    deformed_boundary,
    edge_outline,
    field_outlines,
    frame_strain,
    particle_strain,
    rigid_boundary,
    rigid_motion,
    valid_points,
    von_mises_field,
)
from metrics.geometry import (
    Box,
    as_polygon,
    asphericity,
    closest_points,
    equivalent_diameter,
    packing_fraction,
    polygon_area,
    polygon_centroid,
    polygon_perimeter,
    shape_descriptors,
    signed_distance,
)
from metrics.laws import (
    COMPACTION_PARAMETERS,
    Crossover,
    FitResult,
    compaction_pressure,
    effective_modulus,
    fit_compaction,
    fit_crossover,
    fit_linear,
    fit_linear_regime_end,
    fit_power_law,
    fit_saturation,
    fit_two_regime,
)
from metrics.loading import (
    ForceLog,
    FrameForces,
    JammingPoint,
    frame_forces,
    global_strain,
    jamming_point,
    read_force_log,
    stress,
    windows_before_frames,
    windows_end_of_steps,
)
from metrics.observables import FrameObservables, Grain, GrainObservables, frame_box, frame_observables

__all__ = [
    "config",
    "MetricsSettings",
    "FrameObservables",
    "Grain",
    "GrainObservables",
    "frame_box",
    "frame_observables",
    "kappa",
    "Contacts",
    "Coordination",
    "contact_length_along",
    "coordination",
    "find_contacts",
    "lengths_from_outlines",
    "no_contacts",
    "StrainStats",
    "deformed_boundary",
    "edge_outline",
    "field_outlines",
    "facet_outlines",
    "rigid_boundary",
    "rigid_motion",
    "frame_strain",
    "particle_strain",
    "valid_points",
    "von_mises_field",
    "Box",
    "as_polygon",
    "asphericity",
    "equivalent_diameter",
    "packing_fraction",
    "polygon_area",
    "polygon_centroid",
    "polygon_perimeter",
    "shape_descriptors",
    "signed_distance",
    "closest_points",
    "COMPACTION_PARAMETERS",
    "Crossover",
    "FitResult",
    "compaction_pressure",
    "effective_modulus",
    "fit_compaction",
    "fit_crossover",
    "fit_linear",
    "fit_linear_regime_end",
    "fit_power_law",
    "fit_saturation",
    "fit_two_regime",
    "FrameForces",
    "ForceLog",
    "JammingPoint",
    "frame_forces",
    "global_strain",
    "jamming_point",
    "read_force_log",
    "stress",
    "windows_before_frames",
    "windows_end_of_steps",
]
