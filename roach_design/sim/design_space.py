"""The mechanism space a design-aware policy sees and is trained over.

A policy that is to act well on every design of a search must know which design it drives:
its observation ends with these fields, each scaled to [-1, 1] over the range below, and
the base policy's design stage draws its training designs from the same ranges. The ranges
are those of ``studies/magnets-and-tether.toml`` (a test keeps the two equal). The grade
enters as its remanence, so N35 < N42 < N52 is an order the network can use.

The scaling is fixed, never a running statistic: a normaliser fitted to one design's
episodes would see zero spread and blow any other design up to its clip value.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from roach_design.core.design import Design
from roach_design.core.materials import GRADES
from roach_design.core.task import apply_obstacle


@dataclass(frozen=True)
class DesignAxis:
    field: str  # flat Design field
    low: float
    high: float


GRADE_CHOICES = ("N35", "N42", "N52")  # the catalogue grades a study picks from
DESIGN_AXES: tuple[DesignAxis, ...] = (
    DesignAxis("magnets.diameter_m", 0.004, 0.010),
    DesignAxis("magnets.thickness_m", 0.001, 0.003),
    DesignAxis("magnets.grade", GRADES[GRADE_CHOICES[0]], GRADES[GRADE_CHOICES[-1]]),  # remanence, T
    DesignAxis("magnets.cover_m", 0.0, 0.003),
    DesignAxis("magnets.lateral_offset_m", 0.0, 0.025),
    DesignAxis("magnets.height_m", -0.004, 0.0175),
    DesignAxis("tether.front_anchor_x_m", -0.04, 0.05),
    DesignAxis("tether.front_anchor_z_m", 0.0, 0.0225),
    DesignAxis("tether.back_anchor_x_m", -0.04, 0.05),
    DesignAxis("tether.max_tension_n", 0.1, 1.5),
    DesignAxis("arena.channel_width_m", 0.12, 0.30),
)
DESIGN_FEATURES = tuple(a.field for a in DESIGN_AXES)


def design_features(design: Design) -> np.ndarray:
    """The design block of the observation: each axis scaled so its range maps to [-1, 1]."""
    values = design.to_dict()
    out = np.empty(len(DESIGN_AXES), np.float32)
    for i, a in enumerate(DESIGN_AXES):
        v = values[a.field]
        x = GRADES[v] if a.field == "magnets.grade" else float(v)
        out[i] = 2.0 * (x - a.low) / (a.high - a.low) - 1.0
    return out


def draw_design(base: Design, rng: np.random.Generator, obstacles: tuple[str, ...] = (),
                max_tries: int = 100) -> Design:
    """A design on the segment from ``base`` to a point uniform over the axes, at a uniform
    fraction of the way, on one of ``obstacles``.

    So the draws run from the base design out to the corners, denser near the base: most
    uniform draws fail for every policy (4 random mechanisms, 15 episodes each: 0, 0, 0 and
    33% for policies/base/climb-mix-77 against its 67% on the default), and a batch of failures
    teaches nothing about designs a search would keep. The grade is the base's, or with the
    same fraction as probability one drawn from the catalogue. Draws the builder refuses are
    drawn again, so the result is always buildable.
    """
    start = base.to_dict()
    last: Exception | None = None
    for _ in range(max_tries):
        frac = float(rng.uniform())
        values: dict[str, object] = {}
        for a in DESIGN_AXES:
            if a.field == "magnets.grade":
                pick = GRADE_CHOICES[int(rng.integers(len(GRADE_CHOICES)))]
                values[a.field] = pick if rng.uniform() < frac else start[a.field]
            else:
                values[a.field] = float(start[a.field] + frac * (rng.uniform(a.low, a.high) - start[a.field]))
        obstacle = obstacles[int(rng.integers(len(obstacles)))] if obstacles else None
        try:
            return apply_obstacle(base.with_values(values), obstacle)
        except ValueError as exc:  # DesignError: redraw
            last = exc
    raise RuntimeError(f"no buildable design in {max_tries} draws (last: {last})")
