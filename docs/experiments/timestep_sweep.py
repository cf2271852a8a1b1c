"""Why the physics step is 1 ms: does a docked magnet pair stay shut at a larger step?

python docs/experiments/timestep_sweep.py 5
builds each design below on flat ground, puts the pair docked (primitive II's start, both
magnets switched on and pulled together for 50 ms), then drives all four motors at full
speed for 1 s with the magnets on, at each physics step below (the model's own timestep is
replaced; MuJoCo keeps every contact's time constant at two steps or more), on seeds 0..N-1.
It prints, per step, the largest face gap after the 50 ms settle and over the second of
walking (mm, both pairs, every seed), how many seeds came apart (a gap above 10 mm at the
end of the second) and any that went unstable (a MuJoCo warning or a non-finite state).
The README's "Modelling choices" quotes this.
"""

from __future__ import annotations

import sys

import mujoco
import numpy as np
from docked_walk import design_for  # this folder's: a catalogue magnet as a design

from roach_design.core.task import apply_obstacle
from roach_design.sim.env import ClimbEnv
from roach_design.sim.tasks import env_config_for

STEPS_S = (0.005, 0.0025, 0.002, 0.00125, 0.001)
APART_M = 0.010
MAGNETS = {  # the default magnet, and the search space's strongest (the panel's corner), as docked_walk.py's
    "default (10 x 2 mm N42, 2 mm cover)": None,
    "10 x 3 mm N52, no cover": (0.010, 0.003, "N52", 0.0),
}


def docked_walk(env: ClimbEnv, dt: float, seed: int) -> tuple[float, float, float, bool]:
    """Face gaps (m) after the settle, the largest over 1 s of docked walking and at its end; stable."""
    env.model.opt.timestep = dt
    env.reset(seed=seed)  # the 50 ms settle runs at dt too: the snap shut is part of the test
    m, d, ix = env.model, env.data, env.ix
    settled = max(ix.magnet_gap(d, 0), ix.magnet_gap(d, 1))
    speed = env.design.robot.motor_speed_max_rad_s
    d.ctrl[:] = 0.0
    for robot in ix.robots.values():
        d.ctrl[list(robot.motors)] = speed
    for k in range(2):
        ix.set_magnet(d, k, True)
    worst = gap = settled
    for _ in range(round(1.0 / dt)):
        mujoco.mj_step(m, d)
        if not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))):
            return settled, np.inf, np.inf, False
        gap = max(ix.magnet_gap(d, 0), ix.magnet_gap(d, 1))
        worst = max(worst, gap)
    return settled, worst, gap, not any(w.number for w in d.warning)


def main(seeds: int) -> None:
    print(f"flat ground, the docked pair walking 1 s at full speed, seeds 0..{seeds - 1}; gaps in mm")
    for name, magnet in MAGNETS.items():
        env = ClimbEnv(apply_obstacle(design_for(magnet), "flat"), env_config_for("II"))
        print(f"\n{name}\n{'step (ms)':>10} {'settled':>8} {'largest':>8}  apart at 1 s  unstable")
        for dt in STEPS_S:
            runs = [docked_walk(env, dt, seed) for seed in range(seeds)]
            apart = sum(end > APART_M for _, _, end, _ in runs)
            unstable = [seed for seed, run in enumerate(runs) if not run[3]]
            print(f"{dt * 1e3:>10.2f} {max(r[0] for r in runs) * 1e3:>8.2f} {max(r[1] for r in runs) * 1e3:>8.1f}"
                  f"  {apart} of {seeds}{'':>6}  {unstable or 'none'}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 5)
