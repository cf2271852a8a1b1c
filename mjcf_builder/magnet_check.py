"""The magnet pair of a design: magnetostatics beside the force the compiled scene applies."""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

from mjcf_builder.magnetics import force_curve, smallest_gap_for_force
from mjcf_builder.runtime import SceneIndex
from mjcf_builder.scene import compile_model, magnet_spec
from roach_design.core.design import Design

PULL_LOSSES = (0.1, 0.2)  # the pull changes priced in millimetres of gap (build sheet, `roach-design magnets`)
REPORT_GAPS_M = tuple(round(0.001 * g, 4) for g in (0, 0.5, 1, 1.5, 2, 3, 4, 5, 6, 8, 10, 12, 15, 20, 25, 30, 40))


def magnetostatic_pull(design: Design, gaps_m: tuple[float, ...]) -> np.ndarray:
    """Pull of one pair at face-plate gaps: magpylib for the physical model, the step for the paper's."""
    mg = design.magnets
    if mg.model == "paper":
        return np.where(np.asarray(gaps_m) <= mg.paper_range_m, mg.paper_pull_force_n, 0.0)
    return force_curve(magnet_spec(mg), [g + 2 * mg.cover_m for g in gaps_m])


def gap_for_pull_loss(design: Design, loss: float, contact_n: float | None = None) -> float:
    """Extra face-plate gap (m) that costs ``loss`` (a fraction) of the contact pull, by magnetostatics:
    what a builder's thicker plate or set-back face does to the pull the climbs depend on.
    ``contact_n``: that pull, if the caller has it already (it is computed otherwise)."""
    mg = design.magnets
    if mg.model == "paper":
        raise ValueError("the paper's idealised connection has a constant pull: no gap loses a fraction of it")
    if not 0.0 < loss < 1.0:
        raise ValueError(f"loss must be a fraction between 0 and 1 (exclusive), got {loss!r}")
    contact = float(magnetostatic_pull(design, (0.0,))[0]) if contact_n is None else contact_n
    return smallest_gap_for_force(magnet_spec(mg), (1.0 - loss) * contact) - 2 * mg.cover_m


def simulated_pull(design: Design, gaps_m: tuple[float, ...]) -> np.ndarray:
    """The force one switched-on pair exerts in the compiled scene with the robots ``gap`` apart."""
    model = compile_model(design)
    data = mujoco.MjData(model)
    ix = SceneIndex(model)
    z = design.robot.leg_length_m + 0.03  # afloat: nothing but the magnets touches
    out = []
    for gap in gaps_m:
        mujoco.mj_resetData(model, data)
        ix.place(data, "front", 0.0, 0.0, z)
        ix.place(data, "back", -0.3, 0.0, z)
        mujoco.mj_forward(model, data)
        ix.place(data, "back", -0.3 + ix.magnet_gap(data, 0) - gap, 0.0, z)
        ix.set_magnet(data, 0, True)
        mujoco.mj_forward(model, data)
        out.append(-float(data.actuator_force[ix.magnets[0]].sum()))
    return np.array(out)


def magnet_report(design: Design, gaps_m: tuple[float, ...] = REPORT_GAPS_M) -> dict[str, Any]:
    mg = design.magnets
    statics = magnetostatic_pull(design, gaps_m)

    def pull(gap_m: float) -> float:  # from the curve where it holds the gap: each force is solved once
        return float(statics[gaps_m.index(gap_m)] if gap_m in gaps_m else magnetostatic_pull(design, (gap_m,))[0])

    contact = pull(0.0)
    return {
        "model": mg.model,
        "magnet": {"shape": mg.shape, "diameter_m": mg.diameter_m, "thickness_m": mg.thickness_m, "grade": mg.grade,
                   "cover_m": mg.cover_m, "mass_kg": mg.magnet_mass_kg},
        "gaps_m": list(gaps_m),
        "magnetostatic_n": [float(f) for f in statics],
        "simulated_n": [float(f) for f in simulated_pull(design, gaps_m)],
        "contact_pull_n": contact,
        "pull_at_2mm_n": pull(0.002),
        # both pairs face to face: what a straight pull must exceed to part the robots
        "break_away_n": 2 * contact,
        # a thicker plate or a face set back by this much costs that share of the pull
        "extra_gap_for_pull_loss_m": ({} if mg.model == "paper"
                                      else {f"{f:g}": gap_for_pull_loss(design, f, contact) for f in PULL_LOSSES}),
    }
