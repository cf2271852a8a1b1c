"""Where a physics step's time goes, by MuJoCo's own timers, during full-task climbs.

python docs/experiments/step_profile.py 20
runs the scripted climber on the default design's full task (the paper's start, 5 cm step,
30 s) for seeds 0..N-1 in one process and prints, summed over every physics step of them:
MuJoCo's stage timers (microseconds a step), the contacts, constraint rows and solver
iterations a step, and the share of the wall time spent outside mj_step (the environment's
Python: observation, rewards, outcome states). It says why a fine-tune's 60 s buy so few
episodes (README, "Modelling choices": the 1 ms step). The counts are the same on every run
of one seed; the microseconds move with the machine and its load.
"""

from __future__ import annotations

import sys
import time

import mujoco
import numpy as np

from roach_design.core.design import Design
from roach_design.sim.env import FRAME_SKIP, ClimbEnv
from roach_design.sim.scripted import ScriptedClimber
from roach_design.sim.tasks import env_config_for

STAGES = ("STEP", "POS_KINEMATICS", "POS_INERTIA", "POS_COLLISION", "COL_BROAD", "COL_NARROW", "POS_MAKE",
          "POS_PROJECT", "VELOCITY", "ACTUATION", "CONSTRAINT", "ADVANCE")


def main(n: int) -> None:
    env = ClimbEnv(Design(), env_config_for("full"))
    d = env.data
    spent = {s: 0.0 for s in STAGES}
    ncon, nefc, niter, actions = [], [], [], 0
    wall = 0.0
    for seed in range(n):
        obs, _ = env.reset(seed=seed)
        climber = ScriptedClimber()
        climber.start_path(seed)
        t0 = time.perf_counter()
        done = False
        while not done:
            obs, _, term, trunc, _ = env.step(climber.act(obs))
            done = term or trunc
            actions += 1
            ncon.append(d.ncon)
            nefc.append(d.nefc)
            niter.append(int(d.solver_niter[0]))
        wall += time.perf_counter() - t0
        for s in STAGES:  # mj_resetData zeroes the timers: read them before the next reset
            spent[s] += d.timer[getattr(mujoco.mjtTimer, f"mjTIMER_{s}")].duration
    steps = actions * FRAME_SKIP
    print(f"{n} episodes, {actions} actions, {steps} physics steps; {steps / wall:,.0f} steps/s in one process")
    print("contacts, constraint rows and solver iterations a step (sampled at each action's last step):")
    for name, v in (("contacts", ncon), ("constraint rows", nefc), ("solver iterations", niter)):
        print(f"  {name:18s} mean {np.mean(v):5.1f}  p90 {np.percentile(v, 90):5.1f}  max {max(v)}")
    print("microseconds a physics step:")
    for s in STAGES:
        print(f"  {s:15s} {spent[s] / steps * 1e6:7.2f}")
    print(f"outside mj_step (the environment's Python): {1 - spent['STEP'] / wall:.0%} of the wall time")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 20)
