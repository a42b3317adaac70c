"""Run configuration of ``dic-run --particles``: every setting, its default and its meaning, in one place.

A configuration is read from a TOML file (tables ``[dic]``, ``[sequence]``, ``[grid]``, ``[segmentation]``,
``[tracking]``, ``[metrics]``, ``[force]``, ``[laws]``) and from ``--set section.key=value`` on the command
line (the command line wins). Unknown sections or keys are errors. The whole configuration is stored in
the output file.
"""

from __future__ import annotations

import inspect
import math
import re
import textwrap
import tomllib
import types
import typing
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from dic.sequence import MODES as SEQUENCE_MODES
from dic.settings import Settings
from dic.strain import MIN_POINTS
from metrics.config import MetricsSettings
from tracking.track import TrackSettings


class _Checked:
    """Base of the pipeline's own sections: every field checked by :func:`checked` on construction (its type and
    :data:`LIMITS` entry, ``_section.name``), so that a RunConfig made in Python is held to the same rules."""

    _section = ""

    def __post_init__(self) -> None:
        hints = typing.get_type_hints(type(self))
        for f in fields(self):
            name = f"{self._section}.{f.name}"
            object.__setattr__(self, f.name, checked(name, getattr(self, f.name), hints[f.name], LIMITS.get(name)))


@dataclass(frozen=True, kw_only=True)
class SequenceConfig(_Checked):
    """How each particle is followed through the frames (:class:`dic.sequence.SequenceCorrelator`).

    Parameters
    ----------
    soft_reference : str
        Reference strategy of soft grains: auto, incremental, fixed or mixed (`dic.sequence`).
    rigid_reference : str
        Reference strategy of rigid grains (fixed: no drift).
    update_zncc : float
        auto: move the reference when the 5th-percentile ZNCC falls below this.
    update_strain : float
        auto: ... or when the 95th-percentile principal strain increment exceeds this.
    adaptive_shape : bool
        Soft grains, with dic.shape affine: the points whose field bends enough within a subset to bias an
        affine centre by 0.04 px (near contacts), or whose affine subset leaves a significant residual, are
        correlated with the quadratic shape (`dic.sequence.SequenceCorrelator`). Off by default: on the
        mechanical benchmark (21 px subsets, 4 px/mm) it lowers the displacement error of the most loaded
        frame from 0.118 to 0.088 px rms at κ 0.5 and from 0.086 to 0.079 at κ 1, light load unchanged,
        but the outlines it moves near contacts raise the κ 0.5 ⟨a⟩ error from 1.2e-3 to 2.2e-3, and
        the quadratic subsets are correlations on top of the affine ones.
    switch_shape : bool
        Soft grains, with dic.shape affine: a grain whose field bends so much that the median of its points'
        affine subsets would be biased by more than 0.04 px (`dic.sequence.SWITCH_BIAS_PX`) is correlated with
        the quadratic shape from that frame on (`dic.sequence.correlate_sequence`); with soft_reference
        "mixed" the points still on frame 0 are then measured from it without the affine bias (the mechanical
        demo's runs: `pipeline.mechanical.DEMO_SEQUENCE`). Off by default. The bias in px goes as 1 / resolution
        for a subset of the same size in px: a grain at 2400 dpi bends ~24 times less than at 4 px/mm.
    """

    _section = "sequence"
    soft_reference: str = "auto"
    rigid_reference: str = "fixed"
    update_zncc: float = 0.95
    update_strain: float = 0.05
    adaptive_shape: bool = False
    switch_shape: bool = False


@dataclass(frozen=True, kw_only=True)
class GridConfig(_Checked):
    """Where the DIC points of a particle go (:func:`tracking.roi.dic_points`) and the strain window.

    Parameters
    ----------
    step : int
        Spacing of the DIC points inside each particle, px.
    rim : float
        Band along the particle edge left out of the DIC mask, px.
    strain_window : float
        Radius of the least-squares strain window, px; at least ``step * sqrt(2)``, so that it holds the
        6 grid points a plane fit needs.
    roi_margin : int
        Margin around a particle's box when its ROI is cut, px.
    """

    _section = "grid"
    step: int = 12
    rim: float = 3.0
    strain_window: float = 30.0
    roi_margin: int = 24


@dataclass(frozen=True, kw_only=True)
class SegmentationConfig(_Checked):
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
    min_plausible_radius : float
        A segmentation whose particles have a median radius below this is refused as implausible (noise or a
        wrong threshold), px.
    max_particles : int
        A segmentation with more particles than this is refused as implausible.
    """

    _section = "segmentation"
    threshold: float | None = None
    dark_particles: bool = False
    min_radius: float | None = None
    max_radius: float | None = None
    kinds: str | None = None
    min_plausible_radius: float = 5.0
    max_particles: int = 100_000


@dataclass(frozen=True, kw_only=True)
class ForceConfig(_Checked):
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

    _section = "force"
    time_column: int = 0
    force_columns: tuple | None = None
    time_scale: float = 1.0
    force_scale: float = 1.0
    frame_times: tuple | None = None
    window: float = 30.0


@dataclass(frozen=True, kw_only=True)
class LawsConfig(_Checked):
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

    _section = "laws"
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
        b = self.metrics.box
        if b is not None and not (b[0] < b[1] and b[2] < b[3]):
            raise ValueError(f"metrics.box={list(b)}: must be [x_min, x_max, y_min, y_max] with x_min < x_max "
                             "and y_min < y_max")
        g = self.grid
        held = _lattice_points(g.step, g.strain_window)
        if held < MIN_POINTS:
            raise ValueError(f"grid.strain_window={g.strain_window:g} px holds {held} DIC point(s) of the grid.step="
                             f"{g.step} px grid, fewer than the {MIN_POINTS} a strain fit needs (no grain would "
                             f"have a strain): make it at least {math.ceil(g.step * 2 ** 0.5 * 10) / 10:g} px, or grid.step smaller")
        sc = self.segmentation
        if sc.min_radius is not None and sc.max_radius is not None and sc.min_radius > sc.max_radius:
            raise ValueError(f"segmentation.min_radius={sc.min_radius!r} is above segmentation.max_radius="
                             f"{sc.max_radius!r}")

    def to_dict(self) -> dict:
        return {name: asdict(getattr(self, name)) for name in SECTIONS}


def _lattice_points(step: float, radius: float) -> int:
    """Points of a square grid of spacing ``step`` within ``radius`` (inclusive) of one of them."""
    k = int(radius // step)
    i = np.arange(-k, k + 1)
    return int(np.sum((i[:, None] ** 2 + i[None, :] ** 2) * float(step) ** 2 <= float(radius) ** 2))


@dataclass(frozen=True)
class Limit:
    """The range of one setting, beyond its declared type (see :data:`LIMITS` and :func:`checked`).

    ``lo``/``hi`` bound a number (or every item of a tuple), open where ``lo_open``/``hi_open``; ``odd``: an
    odd integer; ``choices``: the values a string may take; ``length``: the number of items of a tuple;
    ``item``: the type of a tuple's items where the annotation does not say (``tuple``); ``increasing``: a
    tuple's items strictly increase.
    """

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    odd: bool = False
    choices: tuple[str, ...] = ()
    length: int | None = None
    item: type = float
    increasing: bool = False


#: the largest side of anything in px a setting may give (no frame is this large: 2^20 px = 1 Gpx a side)
_PX = float(2**20)
#: integers a setting may take when no limit says more (what a C int of the kernels holds)
_INT = Limit(lo=-(2**31), hi=2**31 - 1)

#: ranges of the settings (``section.key``); a setting without an entry is checked against its declared type
#: only (integers also against :data:`_INT`, floats finite), then by its class's own ``__post_init__``
LIMITS: dict[str, Limit] = {
    "dic.subset": Limit(lo=7, hi=2001, odd=True),
    "dic.shape": Limit(choices=("affine", "quadratic")),
    "dic.interpolation": Limit(choices=("bicubic", "quintic")),
    "dic.max_iterations": Limit(lo=1, hi=10_000),
    "dic.tolerance": Limit(lo=0, lo_open=True, hi=10),
    "dic.min_zncc": Limit(lo=-1, hi=1),
    "dic.min_valid_fraction": Limit(lo=0, lo_open=True, hi=1),
    "dic.search_radius": Limit(lo=0, hi=4096),
    "dic.seed_spacing": Limit(lo=0, hi=_PX),
    "dic.max_condition": Limit(lo=1, lo_open=True),
    "dic.threads": Limit(lo=1, hi=4096),
    "dic.feature_start": Limit(choices=("auto", "always", "never")),
    "dic.backend": Limit(choices=("cpu", "cuda", "auto")),
    "sequence.soft_reference": Limit(choices=SEQUENCE_MODES),
    "sequence.rigid_reference": Limit(choices=SEQUENCE_MODES),
    "sequence.update_zncc": Limit(lo=-1, hi=1),
    "sequence.update_strain": Limit(lo=0, lo_open=True, hi=10),
    "grid.step": Limit(lo=1, hi=_PX),
    "grid.rim": Limit(lo=0, hi=_PX),
    "grid.strain_window": Limit(lo=0, lo_open=True, hi=_PX),
    "grid.roi_margin": Limit(lo=0, hi=65_536),
    "segmentation.threshold": Limit(lo=-1e12, hi=1e12),
    "segmentation.min_radius": Limit(lo=0, lo_open=True, hi=_PX),
    "segmentation.max_radius": Limit(lo=0, lo_open=True, hi=_PX),
    "segmentation.min_plausible_radius": Limit(lo=0, hi=_PX),
    "segmentation.max_particles": Limit(lo=1, hi=10_000_000),
    "tracking.coarse_max_side": Limit(lo=16, hi=_PX),
    "tracking.max_window": Limit(lo=16, hi=_PX),
    "tracking.min_level_side": Limit(lo=8, hi=_PX),
    "tracking.search_margin": Limit(lo=0, hi=65_536),
    "tracking.erode": Limit(lo=0, hi=1, hi_open=True),
    "tracking.min_zncc": Limit(lo=-1, hi=1),
    "tracking.max_jump": Limit(lo=0, lo_open=True, hi=1e3),
    "tracking.min_inside": Limit(lo=0, lo_open=True, hi=1),
    "tracking.rotation_search_deg": Limit(lo=0, hi=180),
    "tracking.search_below": Limit(lo=-1, hi=1),
    "tracking.max_iterations": Limit(lo=1, hi=10_000),
    "tracking.tolerance": Limit(lo=0, lo_open=True, hi=10),
    "tracking.max_points": Limit(lo=16, hi=2**31 - 1),
    "tracking.gauss_size": Limit(lo=1, hi=255, odd=True),
    "tracking.predicted_zncc": Limit(lo=0, hi=1),
    "tracking.predicted_points": Limit(lo=16, hi=2**31 - 1),
    "tracking.core_erode": Limit(lo=0, hi=1, hi_open=True),
    "tracking.recover_reach": Limit(lo=0, hi=1e3),
    "tracking.recover_zncc": Limit(lo=0, hi=1),
    "tracking.recover_max_side": Limit(lo=64, hi=_PX),
    "tracking.threads": Limit(lo=1, hi=4096),
    "metrics.pixel_size_mm": Limit(lo=0, lo_open=True, hi=1e3),
    "metrics.grain_height_mm": Limit(lo=0, lo_open=True, hi=1e6),
    "metrics.contact_tolerance": Limit(lo=0, hi=_PX),
    "metrics.contact_gap": Limit(lo=0, hi=_PX),
    "metrics.box": Limit(length=4, lo=-_PX, hi=_PX),
    "metrics.piston_wall": Limit(choices=("x_min", "x_max", "y_min", "y_max")),
    "metrics.piston_step": Limit(lo=-_PX, hi=_PX),
    "metrics.piston_length_mm": Limit(lo=0, lo_open=True, hi=1e6),
    "metrics.jamming_pressure": Limit(lo=0, hi=1e12),
    "metrics.unloaded_force": Limit(lo=0, hi=1e12),
    "metrics.contact_friction": Limit(lo=0, hi=1e3),
    "metrics.poisson_ratio": Limit(lo=0, hi=0.5),
    "metrics.balance_support_gap": Limit(lo=0, hi=_PX),
    "force.time_column": Limit(lo=0, hi=10_000),
    "force.force_columns": Limit(item=int, lo=0, hi=10_000),
    "force.time_scale": Limit(lo=0, lo_open=True, hi=1e9),
    "force.force_scale": Limit(lo=0, lo_open=True, hi=1e12),
    "force.frame_times": Limit(lo=0, hi=1e12, increasing=True),
    "force.window": Limit(lo=0, lo_open=True, hi=1e12),
    "laws.E0": Limit(lo=0, lo_open=True, hi=1e15),
    "laws.nu": Limit(lo=-1, hi=0.5),
    "laws.mu_M": Limit(lo=0, hi=1e3),
    "laws.Gamma": Limit(lo=0, lo_open=True, hi=1e6),
    "laws.alpha": Limit(lo=0, lo_open=True, hi=10),
}


def _alternatives(hint) -> tuple:
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        return typing.get_args(hint)
    return (hint,)


def _bound(v: float) -> str:
    return str(int(v)) if float(v).is_integer() else f"{v:g}"


def _number(name: str, value, kind: type, lim: Limit, shown: str | None = None):
    """``value`` as a ``kind`` (int or float) inside ``lim``; ValueError naming ``name`` (or starting with
    ``shown``) otherwise."""
    shown = shown or f"{name}={value!r}"
    what = "an integer" if kind is int else "a number"
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{shown}: expected {what}")
    if kind is int and not isinstance(value, int):
        raise ValueError(f"{shown}: expected an integer (not truncated)")
    if kind is float:
        try:
            value = float(value)
        except OverflowError:
            raise ValueError(f"{shown}: too large") from None
        if not math.isfinite(value):
            raise ValueError(f"{shown}: must be a finite number")
    lo, hi = lim.lo, lim.hi
    if kind is int and lo is None and hi is None:
        lo, hi = _INT.lo, _INT.hi
    if lo is not None and (value < lo or (lim.lo_open and value == lo)):
        raise ValueError(f"{shown}: must be {'>' if lim.lo_open else '>='} {_bound(lo)}")
    if hi is not None and (value > hi or (lim.hi_open and value == hi)):
        raise ValueError(f"{shown}: must be {'<' if lim.hi_open else '<='} {_bound(hi)}")
    if lim.odd and value % 2 == 0:
        raise ValueError(f"{shown}: must be odd")
    return value


def checked(name: str, value, hint, lim: Limit | None = None):
    """``value`` checked against the declared type ``hint`` of setting ``name`` and its :class:`Limit`.

    Integers stay integers (a float given for one is refused, never truncated), an integer given for a float
    becomes a float, floats must be finite, a list becomes a tuple, ``None`` is accepted only where the type
    allows it. Raises ValueError naming the setting and the value.
    """
    lim = lim or Limit()
    alts = _alternatives(hint)
    if value is None:
        if type(None) in alts:
            return None
        raise ValueError(f"{name}: cannot be none")
    base = next(t for t in alts if t is not type(None))
    origin = typing.get_origin(base) or base
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ValueError(f"{name}={value!r}: expected a list, e.g. [1, 2]")
        args = [a for a in typing.get_args(base) if a is not Ellipsis]
        kind = args[0] if args else lim.item
        n = lim.length if lim.length is not None else len(args) if args and Ellipsis not in typing.get_args(base) else None
        if n is not None and len(value) != n:
            raise ValueError(f"{name}={list(value)!r}: expected {n} values, got {len(value)}")
        if not value:
            raise ValueError(f"{name}=[]: expected at least one value")
        out = tuple(_number(name, v, kind, lim, f"{name}={list(value)!r}: value {i} ({v!r})")
                    for i, v in enumerate(value))
        if lim.increasing and any(b <= a for a, b in zip(out, out[1:], strict=False)):
            raise ValueError(f"{name}={list(out)!r}: must increase strictly")
        return out
    if origin is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{name}={value!r}: expected true or false")
        return value
    if origin in (int, float):
        return _number(name, value, origin, lim)
    if origin is str:
        if not isinstance(value, str):
            raise ValueError(f"{name}={value!r}: expected a string")
        if lim.choices and value not in lim.choices:
            raise ValueError(f"{name}={value!r}: must be one of {', '.join(lim.choices)}")
        return value
    raise TypeError(f"{name}: no check for the declared type {hint!r}")  # a new kind of setting: add it here


def check_section(sec: str, cls, values: dict, limits: dict[str, Limit] | None = None):
    """An instance of the settings dataclass ``cls`` (section ``sec``) from ``{key: value}``: unknown keys, and
    values outside their declared type or :data:`LIMITS`, raise ValueError naming ``sec.key`` and the value."""
    limits = LIMITS if limits is None else limits
    hints = typing.get_type_hints(cls)
    names = [f.name for f in fields(cls)]
    for key in values:
        if key not in hints or key not in names:
            raise ValueError(f"unknown config key {sec}.{key} (known: {', '.join(sorted(names))})")
    kw = {k: checked(f"{sec}.{k}", v, hints[k], limits.get(f"{sec}.{k}")) for k, v in values.items()}
    try:
        return replace(cls(), **kw)
    except (TypeError, ValueError) as e:
        raise ValueError(f"config [{sec}]: {e}") from e


def stored_metrics(stored: dict) -> MetricsSettings:
    """The metrics settings of a finished run from its stored configuration (``Store.config``, a
    ``RunConfig.to_dict()``): its ``[metrics]`` values over the defaults, keys of another version ignored."""
    known = {f.name for f in fields(MetricsSettings)}
    return check_section("metrics", MetricsSettings,
                         {k: v for k, v in dict(stored.get("metrics") or {}).items() if k in known})


def build(sections: dict) -> RunConfig:
    """A RunConfig from ``{section: {key: value}}``; unknown names, and values outside their declared type or
    range (:func:`checked`), raise ValueError naming them."""
    kw = {}
    for sec, values in sections.items():
        if sec not in SECTIONS:
            raise ValueError(f"unknown config section [{sec}] (known: {', '.join(SECTIONS)})")
        if not isinstance(values, dict):
            raise ValueError(f"config section [{sec}] must be a table of key = value")
        kw[sec] = check_section(sec, SECTIONS[sec], values)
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
