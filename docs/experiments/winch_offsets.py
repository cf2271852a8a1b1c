"""Does a panel design want a different winch than the base policy commands? The policy's
tension action changed by a fixed law, on the same seeded full-task episodes.

python docs/experiments/winch_offsets.py POLICY DESIGN EPISODES SEED
DESIGN is a name in studies/panel.toml. Each variant maps the (clipped) tension action a to
a * scale + offset (the winch pulls max(a, 0) x the design's max tension); the other six
actions are the policy's. Prints each variant's success, outcome fractions and its paired
difference to the policy as it is. If one number of this kind lifted a design, a fine-tune
with few samples could find it; if none does, the design asks for more than the winch.
"""

import sys
from dataclasses import dataclass

import numpy as np

from policies import checkpoint
from roach_design.bench import load_panel
from roach_design.evaluation.evaluate import evaluate, sweep_line
from roach_design.sim.sampling import Sampler
from roach_design.sim.tasks import env_config_for

TENSION = 4  # the tension's index in the 7 actions
VARIANTS = ((1.0, 0.0), (0.5, 0.0), (1.0, -0.3), (1.0, 0.3))  # (scale, offset); the first is the policy as it is


@dataclass
class WinchLaw:
    actor: object
    scale: float
    offset: float

    def start_path(self, seed: int) -> None:
        self.actor.start_path(seed)

    def act(self, obs: np.ndarray) -> np.ndarray:
        a = np.array(self.actor.act(obs), np.float32)
        a[TENSION] = np.clip(a[TENSION], -1.0, 1.0) * self.scale + self.offset
        return a


def main() -> None:
    policy, name, episodes, seed = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
    designs = dict(load_panel("studies/panel.toml"))
    if name not in designs:
        raise SystemExit(f"design {name!r} is not in studies/panel.toml; allowed: {', '.join(designs)}")
    design, actor = designs[name], checkpoint.load_actor(policy)
    ref = None
    with Sampler(design, env_config_for("full", 30.0)) as sampler:
        for scale, offset in VARIANTS:
            res = evaluate(WinchLaw(actor, scale, offset), design, "full", episodes, seed, 30.0, sampler=sampler)
            print(sweep_line(f"scale {scale} offset {offset:+}", res, ref), flush=True)
            ref = res if ref is None else ref


if __name__ == "__main__":
    main()
