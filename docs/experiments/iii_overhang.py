"""Primitive III from one fixed placement at a time: the scripted climber against the nose's overhang.

python docs/experiments/iii_overhang.py 40 0 0.005 0.01 0.015 0.02 0.025
prints the success at each overhang of the front robot's nose past the edge (m), on the same
seeded episodes (seed 0, default design). The scenario draws the overhang per episode
(``EnvConfig.iii_overhang_m``) because the climb is a knife edge in it.
"""

import sys
from dataclasses import replace

from roach_design.core.design import Design
from roach_design.core.seeding import path_seed
from roach_design.sim.sampling import Sampler
from roach_design.sim.scripted import ScriptedClimber
from roach_design.sim.tasks import env_config_for

if __name__ == "__main__":
    episodes, design = int(sys.argv[1]), Design()
    seeds = [path_seed(0, i) for i in range(episodes)]
    with Sampler(design, env_config_for("III"), n_workers=2) as sampler:
        for over in map(float, sys.argv[2:]):
            config = replace(env_config_for("III"), iii_overhang_m=(over, over))
            paths = sampler.episodes(ScriptedClimber(), seeds, design=design, config=config)
            won = sum(p.info["outcome"] == "Success" for p in paths)
            print(f"overhang {over * 1000:4.1f} mm: {won / episodes:.1%} ({won}/{episodes})", flush=True)
