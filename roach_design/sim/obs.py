"""The observation layout, named once: every reader indexes the vector through these names.

Per robot (front, then back): position, velocity, Euler angles and the two crank angles
(the paper's s = [x, y, z, vx, vy, vz, roll, pitch, yaw, alpha_L, alpha_R]); then the
obstacle and the connections; last the design block (``sim.design_space``): the searched
mechanism fields, fixed for an episode, so one policy can act on the design it drives.
"""

from __future__ import annotations

from roach_design.sim.design_space import DESIGN_FEATURES

ROBOT_FIELDS = ("x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw", "crank_left", "crank_right")
OBSTACLE_FIELDS = ("kind", "size", "foot_x")  # kind 0 flat, 1 step, 2 slope; height m or angle rad
CONNECTION_FIELDS = ("magnet_left", "magnet_right", "tether_attached", "tension")

NAMES: tuple[str, ...] = (
    tuple(f"{robot}.{f}" for robot in ("front", "back") for f in ROBOT_FIELDS)
    + tuple(f"obstacle.{f}" for f in OBSTACLE_FIELDS)
    + tuple(f"connections.{f}" for f in CONNECTION_FIELDS)
    + tuple(f"design.{f}" for f in DESIGN_FEATURES)
)
OBS_DIM = len(NAMES)
INDEX: dict[str, int] = {name: i for i, name in enumerate(NAMES)}


def _span(prefix: str) -> slice:
    ids = [i for n, i in INDEX.items() if n.startswith(prefix + ".")]
    return slice(ids[0], ids[-1] + 1)


ROBOT_SLICES = {"front": _span("front"), "back": _span("back")}
OBSTACLE = _span("obstacle")
CONNECTIONS = _span("connections")
DESIGN = _span("design")
# Checkpoints written before the design block had the first 29 inputs only; they load with
# zero weights on the design block (policies.checkpoint), the same function as before.
LEGACY_OBS_DIM = DESIGN.start
MAGNETS = (INDEX["connections.magnet_left"], INDEX["connections.magnet_right"])
