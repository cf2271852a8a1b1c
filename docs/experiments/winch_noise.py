"""The scripted climber with Gaussian noise on chosen action dimensions (policies/base/README.md).

python docs/experiments/winch_noise.py III 200 0.05
prints primitive-III success with noise on the legs of each robot, the winch, the magnets.
"""

import sys

import numpy as np

from roach_design.core.design import Design
from roach_design.core.seeding import ACTOR_STREAM, stream_rng
from roach_design.evaluation.evaluate import evaluate
from roach_design.sim.scripted import ScriptedClimber

MASKS = {"front legs": [1, 1, 0, 0, 0, 0, 0], "back legs": [0, 0, 1, 1, 0, 0, 0],
         "winch": [0, 0, 0, 0, 1, 0, 0], "magnets": [0, 0, 0, 0, 0, 1, 1], "none": [0] * 7}


class Noisy:
    def __init__(self, std: float, mask: list[int]) -> None:
        self.std, self.mask, self.climber = std, np.array(mask, np.float32), ScriptedClimber()

    def start_path(self, seed: int) -> None:
        self.rng = stream_rng(seed, ACTOR_STREAM)

    def act(self, obs: np.ndarray) -> np.ndarray:
        a = self.climber.act(obs) + self.mask * self.std * self.rng.standard_normal(7)
        return np.clip(a, -1, 1).astype(np.float32)


if __name__ == "__main__":
    scenario, episodes, std = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
    for name, mask in MASKS.items():
        r = evaluate(Noisy(std, mask), Design(), scenario=scenario, episodes=episodes, seed=0)
        print(f"noise on {name:<10} {r.summary['success_rate']:.1%}", flush=True)
