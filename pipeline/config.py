"""Run configuration of ``dic-run --particles``: every setting, its default and its meaning, in one place.

A configuration is read from a TOML file (tables ``[dic]``, ``[sequence]``, ``[grid]``, ``[segmentation]``,
``[tracking]``, ``[metrics]``, ``[force]``, ``[laws]``) and from ``--set section.key=value`` on the command
line (the command line wins). Unknown sections or keys are errors. The whole configuration is stored in
the output file.
"""

from __future__ import annotations

import tomllib
from dataclasses import MISSING, asdict, dataclass, field, fields, replace
from pathlib import Path

from dic.settings import Settings
from tracking.track import TrackSettings


@dataclass(frozen=True, kw_only=True)
class SequenceConfig:
    soft_reference: str = field(default="auto", metadata={"doc": "reference strategy of soft grains: auto, incremental or fixed"})
    rigid_reference: str = field(default="fixed", metadata={"doc": "reference strategy of rigid grains (fixed: no drift)"})
    update_zncc: float = field(default=0.95, metadata={"doc": "auto: move the reference when the 5th-percentile ZNCC falls below this"})
    update_strain: float = field(default=0.05, metadata={"doc": "auto: ... or when the 95th-percentile principal strain increment exceeds this"})


@dataclass(frozen=True, kw_only=True)
class GridConfig:
    step: int = field(default=12, metadata={"doc": "spacing of the DIC points inside each particle, px"})
    rim: float = field(default=3.0, metadata={"doc": "band along the particle edge left out of the DIC mask, px"})
    strain_window: float = field(default=30.0, metadata={"doc": "radius of the least-squares strain window, px"})
    roi_margin: int = field(default=24, metadata={"doc": "margin around a particle's box when its ROI is cut, px"})


@dataclass(frozen=True, kw_only=True)
class SegmentationConfig:
    threshold: float | None = field(default=None, metadata={"doc": "grey threshold particles/background (none: Otsu)"})
    dark_particles: bool = field(default=False, metadata={"doc": "particles darker than the background"})
    min_radius: float | None = field(default=None, metadata={"doc": "smallest particle radius kept, px (none: automatic)"})
    max_radius: float | None = field(default=None, metadata={"doc": "largest particle radius kept, px (none: no limit)"})
    kinds: str | None = field(default=None, metadata={"doc": "CSV file 'id,kind' overriding the soft/rigid rule"})


@dataclass(frozen=True, kw_only=True)
class MetricsConfig:
    pixel_size_mm: float = field(default=25.4 / 2400, metadata={"doc": "pixel size, mm (2400 dpi = 0.01058 mm)"})
    grain_height_mm: float = field(default=15.0, metadata={"doc": "cylinder height, mm (stress = force / (piston length x height))"})
    contact_tolerance: float = field(default=2.0, metadata={"doc": "boundaries closer than this touch, px"})
    box: tuple | None = field(default=None, metadata={"doc": "[x_min, x_max, y_min, y_max] of the box in frame 0, px (none: the particles' extent)"})
    piston_wall: str = field(default="x_max", metadata={"doc": "the wall that moves: x_min, x_max, y_min or y_max"})
    piston_step: float = field(default=0.0, metadata={"doc": "piston advance per frame, px (0: follow the particles' extent)"})
    piston_length_mm: float | None = field(default=None, metadata={"doc": "piston length, mm (none: the box side it faces)"})
    jamming_pressure: float = field(default=1000.0, metadata={"doc": "jamming = first frame with P above this, Pa"})


@dataclass(frozen=True, kw_only=True)
class ForceConfig:
    time_column: int = field(default=0, metadata={"doc": "column of the time in the force log"})
    force_columns: tuple | None = field(default=None, metadata={"doc": "columns of the force sensors (none: all others)"})
    time_scale: float = field(default=1.0, metadata={"doc": "factor from the log's time unit to s"})
    force_scale: float = field(default=1.0, metadata={"doc": "factor from the log's force unit to N"})
    frame_times: tuple | None = field(default=None, metadata={"doc": "time of every frame, s (none: one frame at the end of each loading step)"})
    window: float = field(default=30.0, metadata={"doc": "relaxed interval averaged before each frame, s"})


@dataclass(frozen=True, kw_only=True)
class LawsConfig:
    E0: float = field(default=0.45e6, metadata={"doc": "Young modulus of the soft grains, Pa"})
    nu: float = field(default=0.5, metadata={"doc": "Poisson ratio of the soft grains"})
    mu_M: float = field(default=0.25, metadata={"doc": "macroscopic friction of eq. (1)"})
    Gamma: float = field(default=1.0, metadata={"doc": "geometrical parameter of eq. (1)"})
    alpha: float = field(default=0.7, metadata={"doc": "exponent of Z - Z_J = k (phi - phi_J)^alpha (fixed in eq. 1)"})


SECTIONS = {
    "dic": Settings,
    "sequence": SequenceConfig,
    "grid": GridConfig,
    "segmentation": SegmentationConfig,
    "tracking": TrackSettings,
    "metrics": MetricsConfig,
    "force": ForceConfig,
    "laws": LawsConfig,
}

DIC_DOCS = {
    "subset": "subset side, px (odd)",
    "shape": "subset shape function: affine or quadratic",
    "interpolation": "B-spline interpolation: bicubic or quintic",
    "max_iterations": "Gauss-Newton iterations before a point is flagged",
    "tolerance": "convergence on the warp increment, px",
    "min_zncc": "points below this ZNCC are flagged LOW_ZNCC",
    "min_valid_fraction": "fewest valid pixels of a subset (fraction)",
    "search_radius": "FFT search half-width around the start, px",
    "seed_spacing": "spacing of FFT seed points, px (none: 2 x subset)",
    "max_condition": "largest accepted Hessian condition number",
    "threads": "numba threads (none: all cores)",
    "feature_start": "feature-matching start: auto, always or never",
    "backend": "where IC-GN runs: cpu, cuda or auto (the GPU when there is one)",
}


@dataclass(frozen=True)
class RunConfig:
    dic: Settings = field(default_factory=Settings)
    sequence: SequenceConfig = field(default_factory=SequenceConfig)
    grid: GridConfig = field(default_factory=GridConfig)
    segmentation: SegmentationConfig = field(default_factory=SegmentationConfig)
    tracking: TrackSettings = field(default_factory=TrackSettings)
    metrics: MetricsConfig = field(default_factory=MetricsConfig)
    force: ForceConfig = field(default_factory=ForceConfig)
    laws: LawsConfig = field(default_factory=LawsConfig)

    def __post_init__(self) -> None:
        for key in ("soft_reference", "rigid_reference"):
            if getattr(self.sequence, key) not in ("auto", "incremental", "fixed"):
                raise ValueError(f"sequence.{key}={getattr(self.sequence, key)!r}: must be auto, incremental or fixed")
        if self.grid.step < 1:
            raise ValueError(f"grid.step={self.grid.step!r}: must be >= 1")
        if self.metrics.piston_wall not in ("x_min", "x_max", "y_min", "y_max"):
            raise ValueError(f"metrics.piston_wall={self.metrics.piston_wall!r}: must be x_min, x_max, y_min or y_max")
        if self.metrics.box is not None and len(self.metrics.box) != 4:
            raise ValueError("metrics.box must be [x_min, x_max, y_min, y_max]")

    def to_dict(self) -> dict:
        return {name: asdict(getattr(self, name)) for name in SECTIONS}


def _coerce(cls, name: str, value):
    f = {f.name: f for f in fields(cls)}[name]
    if isinstance(value, list):
        value = tuple(value)
    default = f.default if f.default is not MISSING else None
    if isinstance(default, bool) and not isinstance(value, bool):
        raise ValueError(f"{name}: expected true or false, got {value!r}")
    if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    return value


def build(sections: dict) -> RunConfig:
    """A RunConfig from ``{section: {key: value}}``; unknown names raise ValueError naming them."""
    kw = {}
    for sec, values in sections.items():
        if sec not in SECTIONS:
            raise ValueError(f"unknown config section [{sec}] (known: {', '.join(SECTIONS)})")
        cls = SECTIONS[sec]
        names = {f.name for f in fields(cls)}
        for key in values:
            if key not in names:
                raise ValueError(f"unknown config key {sec}.{key} (known: {', '.join(sorted(names))})")
        base = cls()
        try:
            kw[sec] = replace(base, **{k: _coerce(cls, k, v) for k, v in values.items()})
        except (TypeError, ValueError) as e:
            raise ValueError(f"config [{sec}]: {e}") from e
    return RunConfig(**kw)


def parse_assignment(text: str) -> tuple[str, str, object]:
    """``"section.key=value"`` -> (section, key, value), the value read as TOML (else as a string)."""
    if "=" not in text or "." not in text.split("=", 1)[0]:
        raise ValueError(f"--set {text!r}: expected section.key=value")
    lhs, rhs = text.split("=", 1)
    sec, key = lhs.strip().split(".", 1)
    try:
        value = tomllib.loads(f"v = {rhs.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = rhs.strip()
    if value == "none":
        value = None
    return sec, key, value


def load(path: Path | None = None, overrides: list[str] | None = None) -> RunConfig:
    """Configuration from an optional TOML file and ``section.key=value`` overrides."""
    return build(read_sections(path, overrides))


def read_sections(path: Path | None = None, overrides: list[str] | None = None) -> dict[str, dict]:
    """``{section: {key: value}}`` from an optional TOML file and ``section.key=value`` overrides (which win),
    not yet checked against any section (see :func:`build`)."""
    sections: dict[str, dict] = {}
    if path is not None:
        p = Path(path)
        if not p.is_file():
            raise ValueError(f"config file not found: {p}")
        try:
            data = tomllib.loads(p.read_text())
        except tomllib.TOMLDecodeError as e:
            raise ValueError(f"config file {p}: {e}") from e
        for sec, values in data.items():
            if not isinstance(values, dict):
                raise ValueError(f"config file {p}: '{sec}' must be a [table]")
            sections[sec] = dict(values)
    for text in overrides or []:
        sec, key, value = parse_assignment(text)
        sections.setdefault(sec, {})[key] = value
    return sections


def describe() -> str:
    """Every setting with its default and meaning, for ``dic-run --help``."""
    lines = ["settings (TOML [section] key = value, or --set section.key=value):"]
    for sec, cls in SECTIONS.items():
        lines.append(f"  [{sec}]")
        base = cls()
        for f in fields(cls):
            doc = DIC_DOCS.get(f.name, "") if sec == "dic" else f.metadata.get("doc", "")
            if sec == "tracking":
                doc = "see tracking.TrackSettings"
            lines.append(f"    {f.name} = {getattr(base, f.name)!r}  {doc}")
    return "\n".join(lines)
