"""Design transforms that set the task (the obstacle) and the paper's start positions.

They sit at the bottom because the builder (where the robots stand in an exported
scene), the environment, the curriculum and the study spec all read them.
"""

from __future__ import annotations

import math

from roach_design.core.design import Design
from roach_design.core.errors import DesignError, OptionError

# Paper, 3.3.1: "we initialize the front robot at the origin, and the back robot at (-0.3, 0)".
PAPER_BACK_START_XY_M = (-0.3, 0.0)


def apply_obstacle(design: Design, obstacle: str | None, option: str = "--obstacle") -> Design:
    """``step:0.05`` (height in m) or ``slope:30`` (degrees) or ``flat`` onto a design."""
    if obstacle is None:  # none given: the design's own (an empty string is a mistake, not "none")
        return design
    kind, colon, value = obstacle.partition(":")
    if kind == "flat" and not colon:
        return design.replace(**{"arena.obstacle": "flat"})
    if kind not in ("step", "slope") or not value:
        raise OptionError(option, obstacle, "flat, step:HEIGHT_M (e.g. step:0.05) or slope:DEG (e.g. slope:30)")
    try:
        number = float(value)
    except ValueError:
        number = math.nan
    if not math.isfinite(number):
        raise OptionError(option, obstacle, "a finite number after the colon")
    field_name = "arena.step_height_m" if kind == "step" else "arena.slope_angle_deg"
    try:
        return design.replace(**{"arena.obstacle": kind, field_name: number})
    except DesignError as exc:  # named as the user wrote it: --obstacle step:0.5, not the design field
        unit = "m" if kind == "step" else "degrees"
        raise OptionError(option, obstacle, f"a {kind} {exc.allowed} {unit} ({field_name})") from None


def condition_name(design: Design) -> str:
    """An arena condition as evaluations and build sheets name it: ``step:0.05 in 0.2 m``."""
    a = design.arena
    return f"{obstacle_name(design)} " + (f"in {a.channel_width_m:g} m" if a.walls else "without walls")


def obstacle_name(design: Design) -> str:
    """The inverse of ``apply_obstacle``: ``flat``, ``step:0.05`` or ``slope:30``."""
    a = design.arena
    if a.obstacle == "step":
        return f"step:{a.step_height_m:g}"
    if a.obstacle == "slope":
        return f"slope:{a.slope_angle_deg:g}"
    return "flat"
