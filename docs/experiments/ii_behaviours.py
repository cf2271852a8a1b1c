"""Primitive II: behaviours of the scripted climber against the one with its magnets always on.

python docs/experiments/ii_behaviours.py 200 II
prints each variant's success and its paired difference to the climber whose magnets stay
on (200 episodes, seed 0, default design; a second scenario name, e.g. full, runs that too).
With the magnets always on, the docked front robot's nose mostly does not rise off the step
face under the winch's full pull. The variants ask whether it rises with less push, slower
legs, a winch pulsed with the crank, a back-off-and-ram retry, or the magnets off while
docked (the shipped climber: ``ScriptedClimber()``).
"""

import math
import sys
from dataclasses import dataclass

import numpy as np

from roach_design.core.design import Design
from roach_design.evaluation.evaluate import evaluate, paired
from roach_design.sim.obs import INDEX
from roach_design.sim.sampling import Sampler
from roach_design.sim.scripted import PITCH1, TETHER_ATTACHED, Y1, Y2, YAW1, YAW2, ScriptedClimber
from roach_design.sim.tasks import env_config_for

CRANK = INDEX["front.crank_left"]


MAGNETS_ON = float("-inf")  # magnets_off_below_rad that never switches them off


@dataclass(frozen=True)
class Docked(ScriptedClimber):
    """Once clipped on: leg speeds until the nose is up ``pitch_switch`` rad, winch pulsed with the crank."""

    magnets_off_below_rad: float = MAGNETS_ON
    pitch_switch: float = 0.3
    front_docked: float = 1.0
    back_docked: float = 1.0
    crank_amp: float = 0.0

    def act(self, obs: np.ndarray) -> np.ndarray:
        a = super().act(obs)
        if obs[TETHER_ATTACHED] > 0.5 and -float(obs[PITCH1]) < self.pitch_switch:
            front = self._drive(obs[YAW1], obs[Y1], self.front_docked)
            a[:4] = [*front, *self._drive(obs[YAW2], obs[Y2], self.back_docked)]
        if obs[TETHER_ATTACHED] > 0.5:
            a[4] *= 1.0 - self.crank_amp * 0.5 * (1 + math.cos(float(obs[CRANK])))
        return a


class Retry(ScriptedClimber):
    """Stateful: nose below 0.15 rad for ``stuck_s`` -> both robots reverse for ``back_s``, winch slack."""

    def __init__(self, stuck_s: float, back_s: float) -> None:
        super().__init__(magnets_off_below_rad=MAGNETS_ON)
        object.__setattr__(self, "limits", (round(stuck_s * 10), round(back_s * 10)))

    def start_path(self, seed: int) -> None:
        object.__setattr__(self, "count", [0, 0])  # steps stuck, steps of reversing left

    def act(self, obs: np.ndarray) -> np.ndarray:
        a = super().act(obs)
        if obs[TETHER_ATTACHED] <= 0.5:
            return a
        if self.count[1] > 0:
            self.count[1] -= 1
            a[:4] = [*self._drive(obs[YAW1], obs[Y1], -1.0), *self._drive(obs[YAW2], obs[Y2], -1.0)]
            a[4] = 0.0
            return a
        self.count[0] = self.count[0] + 1 if -float(obs[PITCH1]) < 0.15 else 0
        if self.count[0] >= self.limits[0]:
            self.count[:] = [0, self.limits[1]]
        return a


VARIANTS = {
    "magnets off while docked, nose below 0.15 rad (shipped)": ScriptedClimber(),
    "magnets off while docked, nose below 0.3 rad": ScriptedClimber(magnets_off_below_rad=0.3),
    "magnets off whenever clipped on": ScriptedClimber(magnets_off_below_rad=4.0),
    "back robot at half speed while docked": Docked(back_docked=0.5),
    "back robot stopped while docked": Docked(back_docked=0.0),
    "front legs at half speed while docked": Docked(front_docked=0.5),
    "front legs reversed while docked": Docked(front_docked=-1.0),
    "winch pulsed with the crank (amplitude 0.5)": Docked(crank_amp=0.5),
    "retry: stuck 2 s -> reverse 0.5 s": Retry(2.0, 0.5),
    "retry: stuck 3 s -> reverse 0.3 s": Retry(3.0, 0.3),
}

if __name__ == "__main__":
    episodes = int(sys.argv[1])
    design = Design()
    for scenario in sys.argv[2:]:
        with Sampler(design, env_config_for(scenario), n_workers=2) as sampler:
            base = evaluate(Docked(), design, scenario=scenario, episodes=episodes, seed=0, sampler=sampler)
            print(f"{scenario}, magnets always on: {base.summary['success_rate']:.1%}", flush=True)
            for name, climber in VARIANTS.items():
                r = evaluate(climber, design, scenario=scenario, episodes=episodes, seed=0, sampler=sampler)
                d = paired(r, base)
                lo, hi = d["paired_ci95"]
                ends = ", ".join(f"{k} {v:.1%}" for k, v in r.summary["outcome_fractions"].items() if v)
                print(f"{scenario}, {name}: {d['a_success']:.1%}, difference {d['difference']:+.1%} "
                      f"[{lo:+.1%}, {hi:+.1%}], McNemar p = {d['mcnemar_p']:.2g} ({ends})", flush=True)
