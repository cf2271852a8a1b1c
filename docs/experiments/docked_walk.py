"""Does a magnet-docked pair still walk? Why the panel's largest-magnets corner never climbs.

python docs/experiments/docked_walk.py 6
runs the scripted climber from the full task's start on each magnet below (the rest is the
default design) for 8 s, on seeds 0..N-1, and prints, over the 5 s after docking (3-8 s):
the front robot's mean forward speed, the fraction of that time the four motors sit at
their stall torque, and the mean normal force of the legs pressing on the other robot's
shell. The C legs reach 35% of their length past the shell (the step needs it), the magnet
faces stand 1 mm proud of it: docked, the front robot's rear legs and the back robot's
front legs sweep through the partner's shell, and a strong pull holds them there.
"""

import sys

import mujoco
import numpy as np

from mjcf_builder.magnetics import MagnetSpec, cached_force_curve
from roach_design.core.design import Design
from roach_design.sim.env import ClimbEnv
from roach_design.sim.obs import INDEX
from roach_design.sim.scripted import ScriptedClimber
from roach_design.sim.tasks import env_config_for

MAGNETS = {  # name: (diameter, thickness, grade, cover)
    "default (10 x 2 N42, 2 mm cover)": None,
    "4 x 2 N42, 2 mm cover": (0.004, 0.002, "N42", 0.002),
    "8 x 2 N42, 2 mm cover": (0.008, 0.002, "N42", 0.002),
    "4 x 3 N52, no cover": (0.004, 0.003, "N52", 0.0),
    "6 x 3 N52, no cover": (0.006, 0.003, "N52", 0.0),
    "8 x 3 N52, no cover": (0.008, 0.003, "N52", 0.0),
    "10 x 3 N52, no cover (panel corner)": (0.010, 0.003, "N52", 0.0),
}
DOCKED = range(30, 80)  # actions 3-8 s: docked by 1-2 s from the paper's start


def design_for(spec: tuple | None) -> Design:
    if spec is None:
        return Design()
    dia, th, grade, cover = spec
    return Design().replace(**{"magnets.diameter_m": dia, "magnets.thickness_m": th,
                               "magnets.grade": grade, "magnets.cover_m": cover})


def leg_on_partner_n(env: ClimbEnv) -> float:
    m, d, f6, total = env.model, env.data, np.zeros(6), 0.0
    for i in range(d.ncon):
        c = d.contact[i]
        n1 = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, c.geom1) or ""
        n2 = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, c.geom2) or ""
        for a, b in ((n1, n2), (n2, n1)):
            if "/leg_" in a and b.endswith("/shell") and a.split("/")[0] != b.split("/")[0]:
                mujoco.mj_contactForce(m, d, i, f6)
                total += abs(f6[0])
    return total


if __name__ == "__main__":
    n_seeds = int(sys.argv[1]) if len(sys.argv) > 1 else 6
    x_front = INDEX["front.x"]
    for name, spec in MAGNETS.items():
        design = design_for(spec)
        mag = design.magnets
        pull = float(cached_force_curve(MagnetSpec(mag.shape, mag.diameter_m, mag.thickness_m, mag.grade),
                                        (2 * mag.cover_m,))[0])
        env = ClimbEnv(design, env_config_for("full"))
        motors = [k for k in range(env.model.nu) if "motor" in (mujoco.mj_id2name(
            env.model, mujoco.mjtObj.mjOBJ_ACTUATOR, k) or "")]
        stall = design.robot.motor_torque_max_nm
        speeds, stalled, pressing = [], [], []
        for seed in range(n_seeds):
            obs, _ = env.reset(seed=seed)
            climber, xs = ScriptedClimber(), []
            for t in range(DOCKED.stop):
                obs, *_ = env.step(climber.act(obs))
                xs.append(float(obs[x_front]))
                if t in DOCKED:
                    torque = np.abs(env.data.actuator_force[motors])
                    stalled.append(float(np.mean(torque >= 0.99 * stall)))
                    pressing.append(leg_on_partner_n(env))
            speeds.append((xs[-1] - xs[DOCKED.start - 1]) / (len(DOCKED) * 0.1))
        print(f"{name:38s} pull at contact {pull:6.2f} N | front speed {np.mean(speeds) * 100:5.2f} cm/s "
              f"(min {min(speeds) * 100:.2f}) | motors at stall {np.mean(stalled):4.0%} | "
              f"legs on the partner's shell {np.mean(pressing):5.2f} N", flush=True)
