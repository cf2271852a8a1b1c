"""A small task for the trainer: a point mass that must reach a target."""

from __future__ import annotations

import numpy as np


class PointMass:
    """2-d point, velocity commands in [-1, 1]; reward is minus the distance to (0.8, -0.4)."""

    obs_dim, act_dim = 4, 2
    target = np.array([0.8, -0.4])

    def __init__(self, horizon: int = 40) -> None:
        self.horizon = horizon

    def reset(self, seed: int | None = None):
        self.rng = np.random.default_rng(seed)
        self.pos = self.rng.uniform(-1, 1, 2)
        self.t = 0
        return self._obs(), {}

    def _obs(self) -> np.ndarray:
        return np.concatenate([self.pos, self.target - self.pos]).astype(np.float32)

    def step(self, action):
        self.pos = np.clip(self.pos + 0.1 * np.clip(action, -1, 1), -2, 2)
        self.t += 1
        reward = -float(np.linalg.norm(self.pos - self.target))
        return self._obs(), reward, False, self.t >= self.horizon, {}
