"""Simulation settings and contact parameters, each with its source, in one place.

Friction of a contact (MuJoCo: the higher-priority geom's value, the larger one between
equal priorities):

| pair | friction | source |
| --- | --- | --- |
| leg - floor, leg - step | 1.0 | the paper: "a step with a coefficient of friction of 1" (floor alike) |
| shell - floor, shell - step | 1.0 | the same surfaces (arena geoms outrank robot geoms) |
| leg or shell - glass wall | ``arena.wall_friction`` (0.1) | the paper's "low-friction glass walls" (no number given) |
| shell - shell | 0.3 | assumption (no shell material in the paper): inside polymers' static friction against |
|  |  | themselves, 0.04-0.67 (Shackelford, CRC Materials Science and Engineering Handbook, 2001, |
|  |  | Table 399: cast nylon 6 0.32, polycarbonate 0.52) |
| leg - the other robot's shell | 0.3 | the shell's (shells outrank legs) |
| magnet face - magnet face | 0.2 | supermagnete FAQ: sliding force "approx. 15-25%" of the pull |

Legs of one robot never touch each other or their own shell; legs of the two robots do not
touch each other either (each leg's shape is a coarse C of ``LEG_SEGMENTS`` capsules; two robots'
legs meet only when their shells overlap, which the shell contacts prevent).
"""

from __future__ import annotations

# 1 ms: NdFeB magnet pairs snapping together and held (a few newtons on 55 g robots, up
# to 7 N/mm of force gradient near contact): the search space's strongest pair stays
# together in MuJoCo at 1 ms and flies apart at 1.25 ms and above
# (docs/experiments/timestep_sweep.py, README "Modelling choices").
TIMESTEP_S = 0.001

# Collision bits: the environment touches legs and shells; shells touch each other and
# the other robot's legs (a robot's own legs are excluded pair by pair).
ENV_BIT, SHELL_BIT, LEG_BIT = 1, 2, 4

# Arena geoms outrank robot geoms, so MuJoCo uses the arena's friction (glass stays
# slippery instead of taking the legs' larger friction: mujoco-facts); shells outrank
# legs, so a leg pushing on the other robot's shell slides at the shell's friction.
ARENA_PRIORITY = 2
SHELL_PRIORITY = 1
LEG_FRICTION = 1.0
SHELL_FRICTION = 0.3
SHELL_FRICTION_SOURCE = ("an assumption, the paper's shell having no material: inside engineering polymers' "
                         "static friction against themselves, 0.04-0.67, e.g. cast nylon 6 0.32 (Shackelford, "
                         "CRC Materials Science and Engineering Handbook, 2001, Table 399)")
# Every geom carries the same solver parameters, so a contact's stiffness does not depend
# on which geoms meet. A time constant of two steps is MuJoCo's stiffest recommended;
# dmin 0.95 / dmax 0.99 over 1 mm of penetration keeps legs from sinking into the floor.
CONTACT_SOLREF = (2 * TIMESTEP_S, 1.0)
CONTACT_SOLIMP = (0.95, 0.99, 0.001, 0.5, 2.0)
