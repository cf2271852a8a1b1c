"""How much do the shipped policy's climbs rest on the contact values without a measured source?

python docs/experiments/contact_sensitivity.py POLICY EPISODES SEED

The shell-shell friction (0.3) and the glass walls' (0.1) are assumptions (README, "Arena and
contacts"), and a builder's magnets pull within a grade's tolerance of the magnetostatic value.
Each variant sets one of them to another value on the default design, full task, and is compared
with the nominal values (the reference) on the same seeded episodes (paired, McNemar). Every run, the nominal one
too, goes through the environment's per-episode physics draw with a zero-width range, so every
run draws the same random numbers and meets the same starts.
"""

import sys
from dataclasses import replace

from policies import checkpoint
from roach_design.core.design import Design
from roach_design.evaluation.evaluate import evaluate, sweep_line
from roach_design.sim.sampling import Sampler
from roach_design.sim.tasks import env_config_for

NOMINAL = {"shell_friction": 0.3, "magnet_strength": 1.0}
VARIANTS = (  # (label, physics drawn per episode, glass wall friction)
    ("nominal", {}, 0.1),
    ("shell friction 0.15", {"shell_friction": 0.15}, 0.1),
    ("shell friction 0.4", {"shell_friction": 0.4}, 0.1),
    ("shell friction 0.5", {"shell_friction": 0.5}, 0.1),
    ("shell friction 0.6", {"shell_friction": 0.6}, 0.1),
    ("glass wall friction 0.3", {}, 0.3),
    ("magnet pull x 0.8", {"magnet_strength": 0.8}, 0.1),
    ("magnet pull x 0.9", {"magnet_strength": 0.9}, 0.1),
    ("magnet pull x 1.1", {"magnet_strength": 1.1}, 0.1),
    ("magnet pull x 1.2", {"magnet_strength": 1.2}, 0.1),
)


def main() -> None:
    policy, episodes, seed = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    actor, base = checkpoint.load_actor(policy), Design()
    ref = None
    with Sampler(base, env_config_for("full", 30.0)) as sampler:
        for label, physics, wall in VARIANTS:
            values = {**NOMINAL, **physics}
            randomize = tuple((k, v, v) for k, v in values.items())
            design = replace(base, arena=replace(base.arena, wall_friction=wall))
            res = evaluate(actor, design, "full", episodes, seed, 30.0, sampler=sampler, randomize=randomize)
            print(sweep_line(label, res, ref), flush=True)
            ref = res if ref is None else ref


if __name__ == "__main__":
    main()
