import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from mjcf_builder.runtime import SceneIndex  # noqa: E402
from mjcf_builder.scene import compile_model  # noqa: E402
from roach_design.design import Design  # noqa: E402


class Sim:
    """A compiled scene with its index: the tests' handle on real physics."""

    def __init__(self, design: Design) -> None:
        self.design = design
        self.model = compile_model(design)
        self.data = mujoco.MjData(self.model)
        self.ix = SceneIndex(self.model)

    def step(self, n: int = 1) -> None:
        mujoco.mj_step(self.model, self.data, nstep=n)

    def robot_pos(self, robot: str) -> np.ndarray:
        a = self.ix.robots[robot].qpos
        return self.data.qpos[a:a + 3].copy()

    def robot_vel(self, robot: str) -> np.ndarray:
        """Velocity of the robot's centre of mass (not of its body frame origin)."""
        mujoco.mj_subtreeVel(self.model, self.data)
        return self.data.subtree_linvel[self.ix.robots[robot].body].copy()


@pytest.fixture
def make_sim():
    return Sim
