"""Run configuration of ``dic-run --particles``: every setting, its default and its meaning, in one place.

A configuration is read from a TOML file (tables ``[dic]``, ``[sequence]``, ``[grid]``, ``[segmentation]``,
``[tracking]``, ``[metrics]``, ``[force]``, ``[laws]``) and from ``--set section.key=value`` on the command
line (the command line wins). Unknown sections or keys are errors. The whole configuration is stored in
the output file.
"""

from __future__ import annotations

import inspect
import re
import textwrap
import tomllib
from dataclasses import MISSING, asdict, dataclass, field, fields, replace
from pathlib import Path

from dic.settings import Settings
from metrics.config import MetricsSettings
from tracking.track import TrackSettings


@dataclass(frozen=True, kw_only=True)
class SequenceConfig:
    """How each particle is followed through the frames (:class:`dic.sequence.SequenceCorrelator`).

    Parameters
    ----------
    soft_reference : str
        Reference strategy of soft grains: auto, incremental or fixed.
    rigid_reference : str
        Reference strategy of rigid grains (fixed: no drift).
    update_zncc : float
        auto: move the reference when the 5th-percentile ZNCC falls below this.
    update_strain : float
        auto: ... or when the 95th-percentile principal strain increment exceeds this.
    """

    soft_reference: str = "auto"
    rigid_reference: str = "fixed"
    update_zncc: float = 0.95
    update_strain: float = 0.05


@dataclass(frozen=True, kw_only=True)
class GridConfig:
    """Where the DIC points of a particle go (:func:`tracking.roi.dic_points`) and the strain window.

    Parameters
    ----------
    step : int
        Spacing of the DIC points inside each particle, px.
    rim : float
        Band along the particle edge left out of the DIC mask, px.
    strain_window : float
        Radius of the least-squares strain window, px.
    roi_margin : int
        Margin around a particle's box when its ROI is cut, px.
    """

    step: int = 12
    rim: float = 3.0
    strain_window: float = 30.0
    roi_margin: int = 24


@dataclass(frozen=True, kw_only=True)
class SegmentationConfig:
    """Segmentation of the reference frame (:func:`tracking.segment`).

    Parameters
    ----------
    threshold : float or None
        Grey threshold particles/background (none: Otsu).
    dark_particles : bool
        Particles darker than the background.
    min_radius : float or None
        Smallest particle radius kept, px (none: automatic).
    max_radius : float or None
        Largest particle radius kept, px (none: no limit).
    kinds : str or None
        CSV file 'id,kind' overriding the soft/rigid rule.
    """

    threshold: float | None = None
    dark_particles: bool = False
    min_radius: float | None = None
    max_radius: float | None = None
    kinds: str | None = None


@dataclass(frozen=True, kw_only=True)
class ForceConfig:
    """The force log and its synchronisation with the frames (:mod:`metrics.loading`).

    Parameters
    ----------
    time_column : int
        Column of the time in the force log.
    force_columns : tuple or None
        Columns of the force sensors (none: all others).
    time_scale : float
        Factor from the log's time unit to s.
    force_scale : float
        Factor from the log's force unit to N.
    frame_times : tuple or None
        Time of every frame, s (none: one frame at the end of each loading step).
    window : float
        Relaxed interval averaged before each frame, s.
    """

    time_column: int = 0
    force_columns: tuple | None = None
    time_scale: float = 1.0
    force_scale: float = 1.0
    frame_times: tuple | None = None
    window: float = 30.0


@dataclass(frozen=True, kw_only=True)
class LawsConfig:
    """Material and model constants of the letter's compaction law (eq. 1, :mod:`metrics.laws`).

    Parameters
    ----------
    E0 : float
        Young modulus of the soft grains, Pa.
    nu : float
        Poisson ratio of the soft grains.
    mu_M : float
        Macroscopic friction of eq. (1).
    Gamma : float
        Geometrical parameter of eq. (1).
    alpha : float
        Exponent of Z - Z_J = k (phi - phi_J)^alpha (fixed in eq. 1).
    """

    E0: float = 0.45e6
    nu: float = 0.5
    mu_M: float = 0.25
    Gamma: float = 1.0
    alpha: float = 0.7


SECTIONS = {
    "dic": Settings,
    "sequence": SequenceConfig,
    "grid": GridConfig,
    "segmentation": SegmentationConfig,
    "tracking": TrackSettings,
    "metrics": MetricsSettings,
    "force": ForceConfig,
    "laws": LawsConfig,
}

@dataclass(frozen=True)
class RunConfig:
    dic: Settings = field(default_factory=Settings)
    sequence: SequenceConfig = field(default_factory=SequenceConfig)
    grid: GridConfig = field(default_factory=GridConfig)
    segmentation: SegmentationConfig = field(default_factory=SegmentationConfig)
    tracking: TrackSettings = field(default_factory=TrackSettings)
    metrics: MetricsSettings = field(default_factory=MetricsSettings)
    force: ForceConfig = field(default_factory=ForceConfig)
    laws: LawsConfig = field(default_factory=LawsConfig)

    def __post_init__(self) -> None:
        for key in ("soft_reference", "rigid_reference"):
            if getattr(self.sequence, key) not in ("auto", "incremental", "fixed"):
                raise ValueError(f"sequence.{key}={getattr(self.sequence, key)!r}: must be auto, incremental or fixed")
        if self.grid.step < 1:
            raise ValueError(f"grid.step={self.grid.step!r}: must be >= 1")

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


def option_docs(cls) -> dict[str, str]:
    """``{name: description}`` from the numpydoc ``Parameters`` section of ``cls``'s docstring (a line
    ``a, b : type`` documents both ``a`` and ``b``); the one source of every option's meaning."""
    lines = inspect.cleandoc(cls.__doc__ or "").splitlines()
    try:
        start = next(i for i, ln in enumerate(lines[:-1]) if ln.strip() == "Parameters" and set(lines[i + 1].strip()) == {"-"})
    except StopIteration:
        return {}
    docs: dict[str, str] = {}
    names: list[str] = []
    for ln in lines[start + 2 :]:
        if not ln.strip():
            continue
        if not ln.startswith(" "):
            if set(ln.strip()) == {"-"}:  # the underline of the next section: its title was taken as a name
                for n in names:
                    docs.pop(n, None)
                break
            names = [n.strip() for n in ln.split(" : ")[0].split(",")]
            for n in names:
                docs[n] = ""
        else:
            for n in names:
                docs[n] = f"{docs[n]} {ln.strip()}".strip()
    return docs


def describe(width: int = 100) -> str:
    """Every setting with its default and meaning, for ``dic-run --help``: the meanings are the docstrings of
    the settings classes (``dic.Settings``, ``tracking.TrackSettings``, ``metrics.MetricsSettings``, ...)."""
    lines = ["settings (TOML [section] key = value, or --set section.key=value):"]
    for sec, cls in SECTIONS.items():
        docs = option_docs(cls)
        lines.append(f"  [{sec}]  ({cls.__module__}.{cls.__qualname__})")
        base = cls()
        for f in fields(cls):
            lines.append(f"    {f.name} = {getattr(base, f.name)!r}")
            lines += textwrap.wrap(docs.get(f.name, ""), width, initial_indent=" " * 8, subsequent_indent=" " * 8)
    return "\n".join(lines)


def settings_table(cls=Settings) -> str:
    """The README's table of ``cls``'s options (section ``dic-settings``, :mod:`pipeline.readme`): name,
    default and the meaning its docstring gives."""
    docs = option_docs(cls)
    base = cls()
    rows = ["| name | default | meaning |", "|---|---|---|"]
    for f in fields(cls):
        text = re.sub(r":\w+:`~?([^`]+)`", r"`\1`", docs[f.name]).replace("``", "`")  # reST roles -> code
        rows.append(f"| `{f.name}` | `{getattr(base, f.name)!r}` | {text} |")
    return "\n".join(rows)
