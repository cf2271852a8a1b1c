"""Could a policy walk the largest-magnets corner by switching its magnets off? Tested on one family.

python docs/experiments/magnet_switching.py 20 policies/base

The panel's largest magnets (10 x 3 mm N52, no plate, 29.6 N a pair) hold the docked pair's
legs pressed on the partner's shell until the motors stall (docked_walk.py), and the
magnets are switchable (an action above 0 switches a pair on). So the question is whether
a controller that keeps them off while the docked pair walks, and on only once the front
robot's nose is up by a chosen pitch (or never), gets that corner over the step. The
controller is the scripted climber with its magnet command replaced and its speeds keyed to
the shells touching (geometry) instead of the engaged-magnet bit, which stays 0 while off.
Prints the outcome counts over the full task's episodes of seeds 0..N-1, for the largest
corner and the default design; given a policy, then its mean action's magnet command over
the first 3 of those episodes on the largest corner (what a fine-tune samples around), and
the policy with only its magnet command replaced by each schedule, on both designs.
"""

import sys
from collections import Counter
from dataclasses import dataclass

import numpy as np

from roach_design.core.design import MAGNET_PROUD_M, Design
from roach_design.sim.env import ClimbEnv
from roach_design.sim.obs import INDEX, MAGNETS
from roach_design.sim.sampling import run_path
from roach_design.sim.scripted import ScriptedClimber
from roach_design.sim.tasks import env_config_for

CLIPPED, PITCH = INDEX["connections.tether_attached"], INDEX["front.pitch"]
X1, X2 = INDEX["front.x"], INDEX["back.x"]
LARGEST = {"magnets.diameter_m": 0.010, "magnets.thickness_m": 0.003, "magnets.grade": "N52",
           "magnets.cover_m": 0.0}
ON_ABOVE_RAD = (None, 0.15, 0.3, 0.5, 0.7, float("inf"))  # None: the scripted climber as it is


def magnets_on(obs: np.ndarray, on_above_rad: float) -> float:
    """The schedule: on only while clipped on with the nose up at least ``on_above_rad``."""
    return 1.0 if obs[CLIPPED] > 0.5 and -float(obs[PITCH]) >= on_above_rad else -1.0


@dataclass(frozen=True)
class OffWhileWalking(ScriptedClimber):
    on_above_rad: float = 0.15  # magnets on only while clipped on with the nose up at least this
    touching_m: float = 0.0  # centre distance below which the shells count as touching

    def act(self, obs: np.ndarray) -> np.ndarray:
        seen = obs.copy()
        if float(obs[X1] - obs[X2]) < self.touching_m:
            seen[MAGNETS[0]] = 1.0  # drive as the climber does once docked
        a = super().act(seen)
        a[-2:] = magnets_on(obs, self.on_above_rad)
        return a

    __call__ = act


@dataclass
class PolicyOffWhileWalking:
    """A policy's actions with the magnet command of ``OffWhileWalking`` (None: the policy's own)."""

    policy: object
    on_above_rad: float | None

    def start_path(self, seed: int) -> None:
        self.policy.start_path(seed)

    def act(self, obs: np.ndarray) -> np.ndarray:
        a = np.array(self.policy.act(obs), dtype=np.float32)
        if self.on_above_rad is not None:
            a[-2:] = magnets_on(obs, self.on_above_rad)
        return a


def outcomes(env: ClimbEnv, actor: object, n: int) -> Counter:
    return Counter(str(run_path(env, actor, s, keep_arrays=False).info["outcome"]) for s in range(n))


def magnet_command(algo: object, label: str, env: ClimbEnv, seeds: range) -> None:
    actor = algo.actor(deterministic=True)
    for seed in seeds:
        actor.start_path(seed)
        obs, _ = env.reset(seed=seed)
        commands, xs, done = [], [], False
        while not done:
            a = actor.act(obs)
            commands.append(float(np.clip(a[-2], -1, 1)))
            xs.append(float(obs[X1]))
            obs, _, terminated, truncated, info = env.step(a)
            done = terminated or truncated
        c = np.array(commands)
        print(f"{label} on the largest magnets, seed {seed}: {info['outcome']}, magnet command "
              f"min {c.min():+.2f}, mean {c.mean():+.2f}, below 0 in {np.mean(c < 0):.0%} of "
              f"{len(c)} actions; front robot's x at the end {xs[-1]:.2f} m", flush=True)


if __name__ == "__main__":
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 20
    envs = {"largest magnets": ClimbEnv(Design().replace(**LARGEST), env_config_for("full")),
            "default": ClimbEnv(Design(), env_config_for("full"))}
    for name, env in envs.items():
        touching = env.design.robot.body_length_m + 2 * MAGNET_PROUD_M + 0.004
        for on_above in ON_ABOVE_RAD:
            actor = (ScriptedClimber() if on_above is None
                     else OffWhileWalking(on_above_rad=on_above, touching_m=touching))
            outs = outcomes(env, actor, n)
            how = "as it is" if on_above is None else f"off while walking, on above {on_above} rad"
            print(f"{name:16s} {how:38s} success {outs['Success']:2d}/{n}  {dict(outs)}", flush=True)
    if len(sys.argv) > 2:
        from policies import checkpoint

        algo, _ = checkpoint.load(sys.argv[2])
        magnet_command(algo, sys.argv[2], envs["largest magnets"], range(3))
        for name, env in envs.items():
            for on_above in ON_ABOVE_RAD[:-1]:
                outs = outcomes(env, PolicyOffWhileWalking(algo.actor(deterministic=True), on_above), n)
                how = "its own" if on_above is None else f"off while walking, on above {on_above} rad"
                print(f"{sys.argv[2]}, magnet command {how}, {name}: success {outs['Success']:2d}/{n}  "
                      f"{dict(outs)}", flush=True)
