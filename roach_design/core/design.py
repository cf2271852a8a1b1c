"""The one design record that flows from an Optuna trial to the model, trainer and Parquet.

Every physical value is in SI units and the unit is in the field name (``_m``, ``_kg``,
``_n``, ``_nm``, ``_rad_s``; angles the paper gives in degrees keep ``_deg``). The flat
form (``"magnets.pull_force_n"``) is what TOML files, Optuna parameter names and Parquet
columns use, so one name means one thing everywhere.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import tomli_w

from roach_design.core.checks import close_to
from roach_design.core.errors import DesignError, OptionError, UserError, collected, raise_all
from roach_design.core.materials import ALNICO_DENSITY_KG_M3, GRADES, MAGNET_SHAPES, NDFEB_DENSITY_KG_M3

OBSTACLE_KINDS = ("flat", "step", "slope")
Obstacle = Literal["flat", "step", "slope"]


def _num(lo: float, hi: float, doc: str, default: float) -> Any:
    return field(default=default, metadata={"min": lo, "max": hi, "doc": doc})


@dataclass(frozen=True)
class RobotDesign:
    """One VelociRoACH; both robots of the pair share it."""

    body_length_m: float = _num(0.06, 0.16, "overall length (shell)", 0.10)
    body_width_m: float = _num(0.04, 0.10, "overall width (shell, legs inside)", 0.06)
    body_height_m: float = _num(0.035, 0.07, "overall height, foot tip to shell top, standing", 0.045)
    mass_kg: float = _num(0.02, 0.12, "total mass of one robot", 0.0513)
    # Modelling choice: L0 is the hip-to-foot distance of the C leg (its diameter). Half
    # the 4.5 cm height, so a leg pointing up stays inside the envelope as one pointing
    # down does; k_leg follows from k_rel and L0 (about 218 N/m).
    leg_length_m: float = _num(0.015, 0.035, "hip-to-foot length L0 of a C leg", 0.0225)
    k_rel: float = _num(3.0, 30.0, "relative individual leg stiffness k_leg*L0/(m*g)", 9.74)
    leg_damping_ratio: float = _num(0.3, 2.0, "damping of a leg spring, fraction of critical", 1.0)
    motor_torque_max_nm: float = _num(0.002, 0.012, "stall torque of one side's motor at the crank", 0.007)
    motor_speed_max_rad_s: float = _num(10.0, 120.0, "no-load crank speed of one motor", 80.0)

    @property
    def leg_stiffness_n_m(self) -> float:
        """k_leg = k_rel * m * g / L0 (Blickhan & Full 1993), per individual leg."""
        return self.k_rel * self.mass_kg * 9.81 / self.leg_length_m


MAGNET_MODELS = ("physical", "paper")


def _choice(choices: tuple[str, ...], doc: str, default: str) -> Any:
    return field(default=default, metadata={"choices": choices, "doc": doc})


@dataclass(frozen=True)
class MagnetDesign:
    """Two magnet pairs, front robot's rear face to back robot's front face, at +-offset.

    ``physical``: each magnet is a purchasable NdFeB disc or block in an electro-permanent
    (EPM) switch (an AlNiCo slug of the same size, flipped by a current pulse, cancels or adds
    to its field: no holding current); the pull against the partner follows the
    magnetostatic force-gap curve of the pair. ``paper``: the paper's idealised, massless
    connection, a constant pull inside a range and none beyond it.
    """

    model: str = _choice(MAGNET_MODELS, "force law: physical (magnetostatics) or paper (constant inside a range)",
                         "physical")
    shape: str = _choice(MAGNET_SHAPES, "disc (cylinder) or block (square face), magnetised through its thickness",
                         "disc")
    diameter_m: float = _num(0.002, 0.02, "disc diameter, or block face side", 0.010)
    thickness_m: float = _num(0.001, 0.01, "magnet length along the magnetisation (and the pull)", 0.002)
    grade: str = _choice(tuple(GRADES), "sintered NdFeB grade (sets the remanence)", "N42")
    cover_m: float = _num(0.0, 0.005, "non-magnetic face plate over each magnet (two plates apart at contact)", 0.002)
    holder_mass_kg: float = _num(0.0, 0.005, "per magnet: EPM coil, pole pieces and mount (builder's estimate)", 0.0005)
    lateral_offset_m: float = _num(0.0, 0.045, "|y| of each magnet from the body's midline (at least its radius)",
                                   0.013)
    height_m: float = _num(-0.02, 0.03, "z of the magnets above the hip axis", 0.014)
    paper_pull_force_n: float = _num(0.0, 3.0, "model = paper: pull (and break-away) force of one pair", 0.5)
    paper_range_m: float = _num(0.002, 0.08, "model = paper: face gap below which a pair pulls", 0.03)

    @property
    def volume_m3(self) -> float:
        face = math.pi * self.diameter_m**2 / 4 if self.shape == "disc" else self.diameter_m**2
        return face * self.thickness_m

    @property
    def magnet_mass_kg(self) -> float:
        """One switchable magnet on the robot: NdFeB, its AlNiCo switching slug and the holder."""
        if self.model == "paper":
            return 0.0  # the paper's connection is idealised and weightless
        return self.volume_m3 * (NDFEB_DENSITY_KG_M3 + ALNICO_DENSITY_KG_M3) + self.holder_mass_kg


# The default mechanism (magnets, anchors, winch) is the best of a 114-trial TPE search with
# the scripted climber (16 screening episodes each), confirmed on 200 fresh seeds against the
# earlier default: 27% vs 7%, paired difference +20 points [12.5, 27.5] (README "Scripted climber").
@dataclass(frozen=True)
class TetherDesign:
    """A rope from the back robot's anchor to the front robot's anchor (body frames)."""

    front_anchor_x_m: float = _num(-0.08, 0.08, "x of the anchor on the front robot", -0.035)
    front_anchor_z_m: float = _num(-0.02, 0.05, "z of the anchor on the front robot", 0.017)
    back_anchor_x_m: float = _num(-0.08, 0.08, "x of the anchor on the back robot", 0.045)
    back_anchor_z_m: float = _num(-0.02, 0.05, "z of the anchor on the back robot", 0.018)
    max_tension_n: float = _num(0.0, 3.0, "largest tension the winch can apply", 1.35)
    length_m: float = _num(0.05, 1.0, "rope length (slack below, taut at this length)", 0.4)


@dataclass(frozen=True)
class ArenaDesign:
    """Floor, obstacle and the glass channel."""

    obstacle: Obstacle = field(default="step", metadata={"choices": OBSTACLE_KINDS, "doc": "obstacle kind"})
    step_height_m: float = _num(0.005, 0.08, "height of the step", 0.05)
    slope_angle_deg: float = _num(5.0, 60.0, "angle of the slope", 30.0)
    slope_height_m: float = _num(0.01, 0.08, "height of the slope's flat top", 0.05)
    obstacle_distance_m: float = _num(0.15, 2.0, "x of the obstacle's foot, front robot starts at 0", 0.5)
    friction: float = _num(0.2, 2.0, "sliding friction of floor and obstacle", 1.0)
    walls: bool = field(default=True, metadata={"doc": "glass channel walls on both sides"})
    channel_width_m: float = _num(0.04, 1.0, "clear width between the glass walls", 0.20)
    wall_friction: float = _num(0.0, 0.5, "sliding friction of the glass walls", 0.1)


SECTIONS: dict[str, type] = {
    "robot": RobotDesign,
    "magnets": MagnetDesign,
    "tether": TetherDesign,
    "arena": ArenaDesign,
}

# Geometry the builder uses that the bounds below depend on.
SHELL_BELOW_HIP_FRACTION = 0.4  # shell bottom sits 0.4 L0 under the hip axis
MAGNET_PROUD_M = 0.001  # a magnet's face stands this far proud of the shell, so magnets touch first


@dataclass(frozen=True)
class Design:
    """A whole two-robot variant; validated on construction, so any Design is buildable."""

    robot: RobotDesign = field(default_factory=RobotDesign)
    magnets: MagnetDesign = field(default_factory=MagnetDesign)
    tether: TetherDesign = field(default_factory=TetherDesign)
    arena: ArenaDesign = field(default_factory=ArenaDesign)

    def __post_init__(self) -> None:
        raise_all(_range_errors(self.to_dict()))

    # --- flat form ---------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {p: getattr(getattr(self, p.split(".")[0]), p.split(".")[1]) for p in FIELD_PATHS}

    @classmethod
    def from_dict(cls, flat: dict[str, Any], base: Design | None = None) -> Design:
        """Build from flat ``section.field`` keys (or nested tables); unknown keys are refused."""
        foreign = {k: v for k, v in flat.items() if k not in SECTIONS and "." not in k}  # one mistake each
        flat, errors = flatten({k: v for k, v in flat.items() if k not in foreign})
        errors += [DesignError(k, v, _not_a_section(k, v)) for k, v in sorted(foreign.items())]
        errors += [DesignError(k, flat[k], f"unknown field; {close_to(k, FIELD_PATHS)}"
                               + (f"known fields: {', '.join(FIELD_PATHS)}" if i == 0 else "known fields as above"))
                   for i, k in enumerate(sorted(set(flat) - set(FIELD_PATHS)))]
        values = (base or Design()).to_dict() | flat
        sections = {}
        for name, section_cls in SECTIONS.items():
            kwargs = {}
            for f in dataclasses.fields(section_cls):
                path = f"{name}.{f.name}"
                with collected(errors):
                    kwargs[f.name] = values[path] = _coerce(path, f, values[path])
            sections[name] = section_cls(**kwargs)
        if errors:  # with the ranges of the fields that could be read
            raise_all(errors + _range_errors(values, {e.path for e in errors}))
        return cls(**sections)

    def replace(self, **flat: Any) -> Design:
        """A copy with flat fields changed, e.g. ``replace(**{"arena.step_height_m": 0.03})``."""
        return Design.from_dict(flat, base=self)

    def with_values(self, values: dict[str, Any]) -> Design:
        return Design.from_dict(values, base=self)

    def to_toml(self) -> str:
        nested: dict[str, dict[str, Any]] = {}
        for path, value in self.to_dict().items():
            section, name = path.split(".")
            nested.setdefault(section, {})[name] = value
        return tomli_w.dumps(nested)

    def save(self, path: str | Path) -> None:
        Path(path).write_text(self.to_toml())

    @classmethod
    def load(cls, path: str | Path) -> Design:
        return cls.from_dict(read_toml(path, "--design"))

    def digest(self) -> str:
        """Short stable hash of every value, for Parquet rows and artifact names."""
        blob = json.dumps(self.to_dict(), sort_keys=True, default=float).encode()
        return hashlib.sha256(blob).hexdigest()[:12]


def _not_a_section(key: str, value: Any) -> str:
    """What a top-level key of no section (a spec's [budget], ``wings = 2``) may be instead; a list of
    ``[[design]]`` tables is a panel file given where a design belongs."""
    sections = ", ".join(f"[{name}]" for name in SECTIONS)
    panel = key == "design" and isinstance(value, list)
    return (f"a section of a design file ({sections}) or a 'section.field' key"
            + ("; [[design]] tables make a panel file, read by 'bench finetune --panel'" if panel else ""))


def relative_note(path: str | Path) -> str:
    """Where a missing relative path was looked for: a default such as studies/panel.toml or
    policies/base is relative, so run from another folder it names that folder."""
    return "" if Path(path).is_absolute() else f" (a relative path is read from the current folder, {Path.cwd()})"


def read_text(path: str | Path, option: str, error: type[UserError] = OptionError) -> str:
    """A UTF-8 text file; missing, unreadable or binary is an ``error`` naming ``option``."""
    p = Path(path)
    try:
        return p.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise error(option, str(p), f"an existing file{relative_note(p)}") from None
    except OSError as exc:  # a folder, no permission, an I/O error
        raise error(option, str(p), f"a readable file ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise error(option, str(p), "a UTF-8 text file (this one holds binary data)") from None


def parse_toml(text: str, option: str, where: str, error: type[UserError] = OptionError) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(option, where, f"valid TOML ({exc})") from None


def read_toml(path: str | Path, option: str, error: type[UserError] = OptionError) -> dict[str, Any]:
    """A TOML file's tables; a missing or malformed file is an ``error`` naming ``option``."""
    return parse_toml(read_text(path, option, error), option, str(path), error)


def flatten(data: Mapping[str, Any], kind: type[UserError] = DesignError, prefix: str = "",
            leaf: Any = lambda v: not isinstance(v, dict)) -> tuple[dict[str, Any], list[UserError]]:
    """Flat ``section.field`` keys from TOML's tables (``[magnets] cover_m``) or quoted dotted keys
    (``"magnets.cover_m"``), and the fields written both ways: TOML keeps both, and one would
    silently win. ``leaf``: which values are a field's own (a spec's ``{low, high}`` is one)."""
    flat: dict[str, Any] = {}
    errors: list[UserError] = []
    for key, value in data.items():
        for path, v in [(key, value)] if leaf(value) else [(f"{key}.{sub}", v) for sub, v in value.items()]:
            if path in flat:
                errors.append(kind(prefix + path, v, f"one value: it is written twice, as \"{path}\" and in "
                                                     f"[{prefix}{path.split('.')[0]}]"))
            else:
                flat[path] = v
    return flat, errors


def _coerce(path: str, f: dataclasses.Field, value: Any) -> Any:
    if "choices" in f.metadata:
        if value not in f.metadata["choices"]:
            raise DesignError(path, value, f"one of {', '.join(f.metadata['choices'])}")
        return value
    if f.type in ("bool", bool):
        if not isinstance(value, bool):
            raise DesignError(path, value, "true or false")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise DesignError(path, value, "a number")
    try:
        return float(value)
    except OverflowError:  # an integer with hundreds of digits
        raise DesignError(path, value, "a number within the field's bounds") from None


FIELD_PATHS: tuple[str, ...] = tuple(
    f"{name}.{f.name}" for name, cls in SECTIONS.items() for f in dataclasses.fields(cls)
)


def field_info(path: str) -> dataclasses.Field:
    section, name = path.split(".")
    for f in dataclasses.fields(SECTIONS[section]):
        if f.name == name:
            return f
    raise KeyError(path)


# The fields whose values other fields' ranges read (``bounds``), each after those it reads.
BOUND_SOURCES = ("robot.body_length_m", "robot.body_width_m", "robot.body_height_m", "robot.leg_length_m",
                 "magnets.diameter_m")


def bounds(design: Design | dict[str, Any], path: str) -> tuple[float, float]:
    """Allowed [min, max] of a numeric field, given the other fields (a Design or flat dict).

    Static bounds come from the field; some are tightened by geometry so that, e.g.,
    a magnet always sits on the body and a channel is never narrower than a robot.
    """
    return _bounds(design.to_dict() if isinstance(design, Design) else {**Design().to_dict(), **design}, path)


def _bounds(v: Mapping[str, Any], path: str) -> tuple[float, float]:
    """``bounds`` over every field's value (a Design's own check, which must not build one).

    Each branch reads only the fields its range depends on, so ``range_inputs`` can tell which."""
    f = field_info(path)
    lo, hi = float(f.metadata["min"]), float(f.metadata["max"])
    if path == "magnets.lateral_offset_m":
        # the two discs of a face side by side, at most touching at the midline: nearer, they
        # would overlap, and the model would count two full pairs in one place
        lo = max(lo, v["magnets.diameter_m"] / 2)
        hi = min(hi, v["robot.body_width_m"] / 2 - v["magnets.diameter_m"] / 2)
    elif path == "magnets.height_m":
        leg, half = v["robot.leg_length_m"], v["magnets.diameter_m"] / 2
        lo = max(lo, -SHELL_BELOW_HIP_FRACTION * leg + half)
        hi = min(hi, v["robot.body_height_m"] - leg - half)
    elif path == "magnets.diameter_m":
        # the magnet fits on the face: within the shell's height and half its width
        leg = v["robot.leg_length_m"]
        hi = min(hi, v["robot.body_width_m"] / 2, v["robot.body_height_m"] - leg + SHELL_BELOW_HIP_FRACTION * leg)
    elif path == "magnets.thickness_m":
        hi = min(hi, v["robot.body_length_m"] / 4)
    elif path in ("tether.front_anchor_x_m", "tether.back_anchor_x_m"):
        length = v["robot.body_length_m"]
        lo, hi = max(lo, -length / 2), min(hi, length / 2)
    elif path in ("tether.front_anchor_z_m", "tether.back_anchor_z_m"):
        leg = v["robot.leg_length_m"]
        lo = max(lo, -SHELL_BELOW_HIP_FRACTION * leg)
        hi = min(hi, v["robot.body_height_m"] - leg)
    elif path == "robot.leg_length_m":
        # the shell keeps at least 1 cm above the hip axis for the chassis and motors
        hi = min(hi, v["robot.body_height_m"] - 0.01)
    elif path == "arena.channel_width_m":
        lo = max(lo, v["robot.body_width_m"] * 1.05)
    return lo, hi


class _Recorder(dict):
    """Any field reads as 1.0 (the values do not matter), noting which a range reads."""

    def __missing__(self, key: str) -> float:
        self[key] = 1.0
        return 1.0


@functools.cache
def range_inputs(path: str) -> frozenset[str]:
    """The fields whose values ``path``'s range reads (from ``_bounds`` itself, not a list)."""
    if "min" not in field_info(path).metadata:  # a choice or a switch: no range
        return frozenset()
    rec = _Recorder()
    _bounds(rec, path)
    return frozenset(rec)


def clamp_to_bounds(values: dict[str, Any]) -> dict[str, Any]:
    """Move dependent fields inside the range the others allow (corners, sweeps).

    Bounds read only ``BOUND_SOURCES``, each settled after those it reads, so one pass in
    that order, then the rest, settles every value.
    """
    out = {**Design().to_dict(), **values}
    order = list(BOUND_SOURCES) + [p for p in numeric_paths() if p not in BOUND_SOURCES]
    for path in order:
        lo, hi = bounds(out, path)
        out[path] = min(max(float(out[path]), lo), hi)
    return out


def _range_errors(values: dict[str, Any], unknown: set[str] | frozenset[str] = frozenset()) -> list[DesignError]:
    """Every field's mistake at once. The ranges other fields tighten (``bounds``) are
    checked once the fields they read are well-formed and inside their own fixed ranges;
    before that, each field against its own, so one wrong body size is not five errors.
    A field outside the range its own sources allow (a leg too long for the body) leaves
    the ranges that read it unchecked too: they would be computed from a wrong value.
    ``unknown``: fields refused already, whose values nothing may be checked against."""
    errors = [e for p in FIELD_PATHS if p not in unknown and (e := _check(values, p, geometric=False))]
    if ({e.path for e in errors} | unknown) & set(BOUND_SOURCES):
        return errors
    errors, wrong = [], set[str]()
    for p in [*BOUND_SOURCES, *(p for p in FIELD_PATHS if p not in BOUND_SOURCES)]:  # sources first
        if p in unknown or range_inputs(p) & wrong or not (e := _check(values, p, geometric=True)):
            continue
        errors.append(e)
        wrong.add(p)
    return sorted(errors, key=lambda e: FIELD_PATHS.index(e.path))


def _check(values: dict[str, Any], path: str, geometric: bool) -> DesignError | None:
    """A field's mistake, if any: its kind, then its range, fixed or (``geometric``) as the
    other fields allow."""
    f, value = field_info(path), values[path]
    if "choices" in f.metadata:
        ok = value in f.metadata["choices"]
        return None if ok else DesignError(path, value, f"one of {', '.join(f.metadata['choices'])}")
    if "min" not in f.metadata:  # a switch
        return None if isinstance(value, bool) else DesignError(path, value, "true or false")
    if isinstance(value, bool):  # an int to Python, but no one means true for 1 kg
        return DesignError(path, value, "a number, not true or false")
    if not isinstance(value, (int, float)) or not math.isfinite(value):
        return DesignError(path, value, "a finite number")
    lo, hi = _bounds(values, path) if geometric else (float(f.metadata["min"]), float(f.metadata["max"]))
    tol = 1e-9 * max(1.0, abs(lo), abs(hi))
    return None if lo - tol <= value <= hi + tol else DesignError(path, value, f"between {lo:g} and {hi:g}")


def numeric_paths() -> tuple[str, ...]:
    return tuple(p for p in FIELD_PATHS if "min" in field_info(p).metadata)
