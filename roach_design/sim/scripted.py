"""A hand-written climber of the three primitives, in the spirit of Casarez & Fearing 2016.

It reads only the environment's observation, so it plugs in wherever a policy does:

* I, align: both robots run forward, each steering its heading towards the channel's
  centre line; the front robot walks slowly and the back robot runs, slowing for the last
  10 cm, until the magnets engage; magnets always asked on.
* II, pitch up: once the tether is clipped on (front robot touched the step) the winch
  pulls with a tension that falls as the front robot's nose-up pitch nears a target (and
  stops past it), so the pull raises the nose without flipping the robot over backwards.
  Until the nose is up a little, both magnets are off: held flush, the real magnets
  resist the rotation, and with them on the pair mostly sits docked at the step face.
* III, push: the back robot keeps running into the front robot's rear; after the
  environment releases every connection the front robot runs on along the top.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from roach_design.sim.obs import INDEX, MAGNETS

X1, Y1, PITCH1, YAW1 = (INDEX[f"front.{f}"] for f in ("x", "y", "pitch", "yaw"))
X2, Y2, YAW2 = (INDEX[f"back.{f}"] for f in ("x", "y", "yaw"))
TETHER_ATTACHED = INDEX["connections.tether_attached"]


@dataclass(frozen=True)
class ScriptedClimber:
    speed: float = 1.0
    wait_speed: float = 0.3  # the front robot's speed while the back robot catches up
    approach_speed: float = 0.6  # the back robot's speed in the last 10 cm before docking
    steer_gain: float = 1.5  # wheel-speed difference per radian of heading error
    centre_gain: float = 4.0  # heading error per metre off the centre line
    pitch_target_rad: float = 0.75  # nose-up pitch where the winch stops pulling
    tension_gain: float = 3.0
    max_tension: float = 1.0  # the winch command's cap, a fraction of the design's maximum tension
    climb_front_speed: float = 1.0  # leg speeds once the tether is clipped on (pitching up, pushing)
    climb_back_speed: float = 1.0
    # magnets off while clipped on and the nose is up less than this (docked at the face):
    # primitive II 20.5% -> 45.5% (policies/base/README.md, docs/experiments/ii_behaviours.py)
    magnets_off_below_rad: float = 0.15

    def start_path(self, seed: int) -> None:
        """Deterministic: nothing to seed."""

    def act(self, obs: np.ndarray) -> np.ndarray:
        aligned = obs[MAGNETS[0]] > 0.5 or obs[MAGNETS[1]] > 0.5
        clipped = obs[TETHER_ATTACHED] > 0.5
        near = float(obs[X1] - obs[X2]) < 0.2  # centres 20 cm apart: 10 cm between shells
        front_speed = self.climb_front_speed if clipped else self.speed if aligned else self.wait_speed
        back_speed = self.climb_back_speed if clipped else self.speed if aligned or not near else self.approach_speed
        front = self._drive(obs[YAW1], obs[Y1], front_speed)
        back = self._drive(obs[YAW2], obs[Y2], back_speed)
        # The winch law, one smooth function of the pitch and written without a floor at zero:
        # the environment pulls max(command, 0) and only while clipped on, so "no pull" past
        # the target pitch has a margin for a clone's regression errors, and the clone need
        # not learn a switch on the clip-on bit. It pulls from the step that clips the tether
        # on (the environment applies that step's command), one step earlier than the law
        # that was 0 until clipped on (policies/base/README.md: the two climbers, paired).
        nose_up = -float(obs[PITCH1])
        tension = min(max(self.tension_gain * (self.pitch_target_rad - nose_up), -1.0), self.max_tension)
        magnets = -1.0 if clipped and nose_up < self.magnets_off_below_rad else 1.0
        return np.array([*front, *back, tension, magnets, magnets], dtype=np.float32)

    __call__ = act

    def _drive(self, yaw: float, y: float, speed: float) -> tuple[float, float]:
        error = float(yaw) + self.centre_gain * float(y)  # want yaw = -centre_gain * y
        turn = self.steer_gain * error
        return min(max(speed + turn, -1.0), 1.0), min(max(speed - turn, -1.0), 1.0)


@dataclass(frozen=True)
class LoneRunner:
    """The front robot alone: it steers for the centre line at full speed and winches when
    clipped on; the back robot stays parked and every magnet stays off. The premise check:
    one robot does not climb the step (README "Scripted climber")."""

    climber: ScriptedClimber = ScriptedClimber()

    def start_path(self, seed: int) -> None:
        """Deterministic: nothing to seed."""

    def act(self, obs: np.ndarray) -> np.ndarray:
        tension = self.climber.act(obs)[4]
        front = self.climber._drive(obs[YAW1], obs[Y1], self.climber.speed)
        return np.array([*front, 0.0, 0.0, tension, -1.0, -1.0], dtype=np.float32)
