"""Gaussian MLP policy and value network (64 x 64, tanh), float32, plus a numpy snapshot.

The snapshot is what crosses into sampling workers: plain arrays (weights, observation
normaliser statistics, log std), so a worker needs neither torch nor pickled code.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from roach_design.core.seeding import ACTOR_STREAM, stream_rng

HIDDEN = (64, 64)


def mlp(sizes: list[int], out_gain: float = 1.0) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        lin = nn.Linear(sizes[i], sizes[i + 1])
        last = i == len(sizes) - 2
        nn.init.orthogonal_(lin.weight, gain=out_gain if last else np.sqrt(2))
        nn.init.zeros_(lin.bias)
        layers.append(lin)
        if not last:
            layers.append(nn.Tanh())
    return nn.Sequential(*layers)


class RunningNorm:
    """Running mean and variance of observations (Welford, batched), saved in checkpoints.

    ``fixed``: inputs that arrive already scaled (the design block) keep mean 0 and
    variance 1; fitted to one design's episodes they would have zero spread. Inputs are the
    leading ``dim`` entries of what it is given, so a policy built before the observation
    grew reads exactly the entries it was trained on, with the same arithmetic.
    """

    def __init__(self, dim: int, clip: float = 10.0, fixed: slice | None = None) -> None:
        self.mean = np.zeros(dim, np.float64)
        self.var = np.ones(dim, np.float64)
        self.count = 1e-4
        self.clip = clip
        self.fixed = fixed

    def update(self, x: np.ndarray) -> None:
        x = np.asarray(x, np.float64)[..., :self.mean.size].reshape(-1, self.mean.size)
        b_mean, b_var, n = x.mean(0), x.var(0), len(x)
        delta, total = b_mean - self.mean, self.count + n
        self.mean = self.mean + delta * n / total
        self.var = (self.var * self.count + b_var * n + delta**2 * self.count * n / total) / total
        self.count = total
        if self.fixed is not None:
            self.mean[self.fixed], self.var[self.fixed] = 0.0, 1.0

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, np.float32)[..., :self.mean.size]
        z = (x - self.mean.astype(np.float32)) / np.sqrt(self.var + 1e-8).astype(np.float32)
        return np.clip(z, -self.clip, self.clip).astype(np.float32)

    def state_dict(self) -> dict[str, np.ndarray]:
        return {"mean": self.mean.copy(), "var": self.var.copy(), "count": np.array(self.count)}

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        mean, var = np.asarray(state["mean"], np.float64), np.asarray(state["var"], np.float64)
        if mean.shape != self.mean.shape or var.shape != self.var.shape:
            raise ValueError(f"normaliser of shape {mean.shape}, expected {self.mean.shape}")
        self.mean, self.var, self.count = mean, var, float(state["count"])


class GaussianMLPPolicy(nn.Module):
    """Mean from an MLP of the normalised observation; log std a free, state-independent vector."""

    def __init__(self, obs_dim: int, act_dim: int, init_log_std: float) -> None:
        super().__init__()
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.mean_net = mlp([obs_dim, *HIDDEN, act_dim], out_gain=0.01)
        self.log_std = nn.Parameter(torch.full((act_dim,), float(init_log_std)))

    def distribution(self, obs: torch.Tensor) -> torch.distributions.Normal:
        return torch.distributions.Normal(self.mean_net(obs), self.log_std.exp())

    def log_prob(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        return self.distribution(obs).log_prob(act).sum(-1)


class ValueNet(nn.Module):
    """V(s) = scale * MLP(s) + offset; scale and offset are set once from the first returns
    seen, so the MLP fits targets of order 1 (returns here run to hundreds)."""

    def __init__(self, obs_dim: int) -> None:
        super().__init__()
        self.net = mlp([obs_dim, *HIDDEN, 1])
        self.register_buffer("out_scale", torch.ones(()))
        self.register_buffer("out_offset", torch.zeros(()))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs).squeeze(-1) * self.out_scale + self.out_offset

    def load_state_dict(self, state, strict: bool = True, assign: bool = False):  # type: ignore[override]
        """Checkpoints written before the output scale existed load with scale 1, offset 0."""
        state = dict(state)
        state.setdefault("out_scale", torch.ones(()))
        state.setdefault("out_offset", torch.zeros(()))
        return super().load_state_dict(state, strict=strict, assign=assign)


@dataclass
class PolicySnapshot:
    """The policy as numpy arrays: an Actor for roach_design.sim.sampling."""

    weights: list[tuple[np.ndarray, np.ndarray]]
    log_std: np.ndarray
    obs_mean: np.ndarray
    obs_std: np.ndarray
    clip: float = 10.0
    deterministic: bool = False

    @classmethod
    def from_policy(cls, policy: GaussianMLPPolicy, norm: RunningNorm, deterministic: bool = False) -> PolicySnapshot:
        lins = [m for m in policy.mean_net if isinstance(m, nn.Linear)]
        weights = [(lin.weight.detach().numpy().astype(np.float32).copy(),
                    lin.bias.detach().numpy().astype(np.float32).copy()) for lin in lins]
        return cls(weights, policy.log_std.detach().numpy().astype(np.float32).copy(),
                   norm.mean.astype(np.float32), np.sqrt(norm.var + 1e-8).astype(np.float32), norm.clip,
                   deterministic)

    def start_path(self, seed: int) -> None:
        self._rng = stream_rng(seed, ACTOR_STREAM)

    def mean(self, obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, np.float32)[..., :self.obs_mean.size]  # the leading inputs it was built for
        h = np.clip((x - self.obs_mean) / self.obs_std, -self.clip, self.clip)
        for i, (w, b) in enumerate(self.weights):
            h = h @ w.T + b
            if i < len(self.weights) - 1:
                h = np.tanh(h)
        return h

    def act(self, obs: np.ndarray) -> np.ndarray:
        mu = self.mean(obs)
        if self.deterministic:
            return mu
        return mu + np.exp(self.log_std) * self._rng.standard_normal(mu.shape).astype(np.float32)
