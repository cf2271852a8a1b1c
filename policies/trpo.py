"""Trust Region Policy Optimization (Schulman et al. 2015), written to be read.

One iteration: sample whole paths with the current policy; estimate advantages with GAE
under a learned value function; compute the policy gradient g of the surrogate
L(theta) = E[pi_theta(a|s) / pi_old(a|s) * A]; solve F x = g by conjugate gradient, F
the Fisher matrix (the Hessian of the mean KL, applied as a Hessian-vector product, plus
damping); scale the step to the KL limit, sqrt(2 delta / x^T F x) x; backtrack until the
surrogate improves and the mean KL is within delta; fit the value function.

Environments: anything with ``reset(seed) -> (obs, info)`` and ``step(action) -> (obs,
reward, terminated, truncated, info)``, actions in [-1, 1]. ``LocalSampler`` runs such an
environment in this process; ``roach_design.sim.sampling.Sampler`` runs ours on both cores.
Both return paths with ``obs`` (T + 1 rows), ``actions``, ``rewards`` and ``terminated``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import numpy as np
import torch

from policies.networks import GaussianMLPPolicy, PolicySnapshot, RunningNorm, ValueNet
from roach_design.core.seeding import path_seed


@dataclass(frozen=True)
class TRPOConfig:
    """Every hyperparameter; defaults are the paper's (batch, discount, KL step size)."""

    batch_actions: int = 5000
    discount: float = 0.995
    gae_lambda: float = 0.97
    max_kl: float = 0.05
    cg_iters: int = 10
    cg_damping: float = 0.1
    backtrack_iters: int = 10
    backtrack_ratio: float = 0.8
    value_lr: float = 1e-3
    value_epochs: int = 20  # about 400 Adam steps on a 5,000-action batch (sb3-contrib's critic gets as many)
    value_minibatch: int = 256
    critic_warmup_epochs: int = 100  # a critic never fitted (a clone's) is fitted this long before the first step
    init_log_std: float = -1.0  # std 0.37 of an action in [-1, 1]; what the shipped base policy started with
    fisher_subsample: int = 5  # Fisher-vector products on every 5th sample: update under 10% of an iteration
    seed: int = 0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class PathLike(Protocol):
    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminated: bool


@dataclass
class SimplePath:
    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminated: bool
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def length(self) -> int:
        return len(self.rewards)


class LocalSampler:
    """Whole paths from any reset/step environment, in this process."""

    def __init__(self, env: Any) -> None:
        self.env = env

    def collect(self, actor: Any, n_actions: int, seed: int, iteration: int = 0) -> list[SimplePath]:
        paths, count, k = [], 0, 0
        while count < n_actions:
            s = path_seed(seed, iteration, 0, k)
            obs, _ = self.env.reset(seed=s)
            actor.start_path(s)
            observations, actions, rewards = [obs], [], []
            while True:
                a = np.asarray(actor.act(obs), np.float32)
                obs, r, term, trunc, info = self.env.step(a)
                observations.append(obs)
                actions.append(a)
                rewards.append(r)
                if term or trunc:
                    break
            paths.append(SimplePath(np.asarray(observations, np.float32), np.asarray(actions, np.float32),
                                    np.asarray(rewards, np.float32), bool(term), dict(info)))
            count += len(rewards)
            k += 1
        return paths

    def close(self) -> None:
        pass


def flat_params(module: torch.nn.Module) -> torch.Tensor:
    return torch.cat([p.data.view(-1) for p in module.parameters()])


def set_flat_params(module: torch.nn.Module, flat: torch.Tensor) -> None:
    i = 0
    for p in module.parameters():
        n = p.numel()
        p.data.copy_(flat[i:i + n].view_as(p))
        i += n


def conjugate_gradient(fvp: Callable[[torch.Tensor], torch.Tensor], b: torch.Tensor, iters: int) -> torch.Tensor:
    """Solve F x = b for symmetric positive definite F given only x -> F x."""
    x = torch.zeros_like(b)
    r, p = b.clone(), b.clone()
    rr = r @ r
    for _ in range(iters):
        fp = fvp(p)
        alpha = rr / (p @ fp + 1e-10)
        x += alpha * p
        r -= alpha * fp
        rr_new = r @ r
        if rr_new < 1e-10:
            break
        p = r + (rr_new / rr) * p
        rr = rr_new
    return x


def explained_variance(algo: TRPO, obs_norm: np.ndarray, returns: np.ndarray) -> float:
    """1 - Var(returns - V) / Var(returns) of the critic on normalised observations; 1 is perfect."""
    with torch.no_grad():
        v = algo.value(torch.as_tensor(obs_norm)).numpy()
    var = float(np.var(returns))
    return float(1.0 - np.var(returns - v) / var) if var > 1e-12 else 0.0


def gaussian_kl(mu_old: torch.Tensor, log_std_old: torch.Tensor, mu: torch.Tensor,
                log_std: torch.Tensor) -> torch.Tensor:
    """Mean over samples of KL(old || new), diagonal Gaussians, summed over action dims."""
    var_old, var = (2 * log_std_old).exp(), (2 * log_std).exp()
    kl = log_std - log_std_old + (var_old + (mu_old - mu) ** 2) / (2 * var) - 0.5
    return kl.sum(-1).mean()


class TRPO:
    """Policy, value function, observation normaliser and their update."""

    def __init__(self, obs_dim: int, act_dim: int, config: TRPOConfig | None = None,
                 prescaled: slice | None = None) -> None:
        """``prescaled``: observation entries the normaliser leaves as they are (RunningNorm.fixed)."""
        self.config = config or TRPOConfig()
        torch.manual_seed(self.config.seed)
        self.policy = GaussianMLPPolicy(obs_dim, act_dim, self.config.init_log_std)
        self.value = ValueNet(obs_dim)
        self.value_opt = torch.optim.Adam(self.value.parameters(), lr=self.config.value_lr)
        self.norm = RunningNorm(obs_dim, fixed=prescaled)
        self.iteration = 0
        # Frozen after behaviour cloning: the normaliser is part of the policy's function, and
        # moving it under a policy that was not trained with it degrades that policy.
        self.norm_frozen = False
        self.critic_trained = False  # False: fit the value function on the first batch before a policy step

    def actor(self, deterministic: bool = False) -> PolicySnapshot:
        return PolicySnapshot.from_policy(self.policy, self.norm, deterministic)

    # --- advantages ---------------------------------------------------------------
    def _advantages(self, paths: list[PathLike]) -> tuple[np.ndarray, ...]:
        c = self.config
        obs, acts, advs, rets = [], [], [], []
        with torch.no_grad():
            for p in paths:
                o = torch.as_tensor(self.norm(p.obs))
                v = self.value(o).numpy()
                if p.terminated:
                    v[-1] = 0.0  # no future after a terminal state; truncation bootstraps
                r = np.asarray(p.rewards, np.float32)
                deltas = r + c.discount * v[1:] - v[:-1]
                adv = np.zeros_like(r)
                running = 0.0
                for t in range(len(r) - 1, -1, -1):
                    running = deltas[t] + c.discount * c.gae_lambda * running
                    adv[t] = running
                obs.append(self.norm(p.obs[:-1]))
                acts.append(p.actions)
                advs.append(adv)
                rets.append(adv + v[:-1])
        return (np.concatenate(obs), np.concatenate(acts), np.concatenate(advs), np.concatenate(rets))

    # --- one update ---------------------------------------------------------------
    def _fit_value(self, obs: torch.Tensor, ret: torch.Tensor, epochs: int, salt: int = 0) -> float:
        """Regression of the value function on returns, minibatch Adam; the last epoch's mean loss."""
        c, n = self.config, len(ret)
        perm_gen = torch.Generator().manual_seed(c.seed * 100_003 + self.iteration * 7 + salt)
        losses: list[float] = []
        for _ in range(epochs):
            perm = torch.randperm(n, generator=perm_gen)
            losses = []
            for i in range(0, n, c.value_minibatch):
                idx = perm[i:i + c.value_minibatch]
                loss = ((self.value(obs[idx]) - ret[idx]) ** 2).mean()
                self.value_opt.zero_grad()
                loss.backward()
                self.value_opt.step()
                losses.append(float(loss.detach()))
        return float(np.mean(losses)) if losses else 0.0

    def warm_up_critic(self, paths: list[PathLike]) -> dict[str, float]:
        """Fit a never-trained critic on this batch before the policy moves.

        Targets are GAE(lambda) returns recomputed a few times as the critic improves (the
        lambda-return of a critic that knows nothing is the Monte Carlo return, bootstrapped
        at truncation), so the first advantages are not those of a random critic.
        """
        c = self.config
        rounds = 4
        _, _, _, ret0 = self._advantages(paths)
        with torch.no_grad():  # the targets' own scale, so the MLP fits numbers of order 1
            self.value.out_offset.fill_(float(np.mean(ret0)))
            self.value.out_scale.fill_(float(np.std(ret0)) + 1e-3)
            self.value.net[-1].weight.zero_()
            self.value.net[-1].bias.zero_()
        for k in range(rounds):
            obs_np, _, _, ret_np = self._advantages(paths)
            self._fit_value(torch.as_tensor(obs_np), torch.as_tensor(ret_np), max(1, c.critic_warmup_epochs // rounds),
                            salt=1 + k)
        obs_np, _, _, ret_np = self._advantages(paths)
        self.critic_trained = True
        return {"critic_warmup_ev": explained_variance(self, obs_np, ret_np)}

    def update(self, paths: list[PathLike]) -> dict[str, float]:
        c = self.config
        t0 = time.perf_counter()
        warm = self.warm_up_critic(paths) if not self.critic_trained else {}
        obs_np, act_np, adv_np, ret_np = self._advantages(paths)
        ev_before = explained_variance(self, obs_np, ret_np)
        obs, act = torch.as_tensor(obs_np), torch.as_tensor(act_np)
        adv = torch.as_tensor((adv_np - adv_np.mean()) / (adv_np.std() + 1e-8))
        with torch.no_grad():
            mu_old = self.policy.mean_net(obs)
            log_std_old = self.policy.log_std.detach().clone()
            logp_old = self.policy.log_prob(obs, act)
        params = list(self.policy.parameters())
        fisher_obs = obs[:: max(1, c.fisher_subsample)]
        mu_old_f = mu_old[:: max(1, c.fisher_subsample)]

        def surrogate() -> torch.Tensor:
            return (torch.exp(self.policy.log_prob(obs, act) - logp_old) * adv).mean()

        def mean_kl(o: torch.Tensor, m_old: torch.Tensor) -> torch.Tensor:
            return gaussian_kl(m_old, log_std_old, self.policy.mean_net(o), self.policy.log_std)

        def fvp(v: torch.Tensor) -> torch.Tensor:
            kl = mean_kl(fisher_obs, mu_old_f)
            grads = torch.autograd.grad(kl, params, create_graph=True)
            flat = torch.cat([g.reshape(-1) for g in grads])
            hv = torch.autograd.grad(flat @ v, params)
            return torch.cat([h.reshape(-1) for h in hv]) + c.cg_damping * v

        loss_old = surrogate()
        loss_old_value = float(loss_old.detach())
        grads = torch.autograd.grad(loss_old, params)
        g = torch.cat([x.reshape(-1) for x in grads])
        step_dir = conjugate_gradient(fvp, g, c.cg_iters)
        shs = 0.5 * (step_dir @ fvp(step_dir))
        full_step = step_dir * torch.sqrt(c.max_kl / (shs + 1e-10))
        expected = g @ full_step
        theta_old = flat_params(self.policy)
        accepted, kl_value, frac = False, 0.0, 1.0
        with torch.no_grad():
            for k in range(c.backtrack_iters):
                frac = c.backtrack_ratio**k
                set_flat_params(self.policy, theta_old + frac * full_step)
                loss_new = surrogate()
                kl_value = float(mean_kl(obs, mu_old))
                if float(loss_new) > loss_old_value and kl_value <= c.max_kl:
                    accepted = True
                    break
            if not accepted:
                set_flat_params(self.policy, theta_old)
                kl_value = 0.0
        t_policy = time.perf_counter() - t0

        # value function: regression on the GAE returns
        self._fit_value(obs, torch.as_tensor(ret_np), c.value_epochs)
        # the normaliser follows the data only after the update (so the surrogate was computed
        # for the behaviour that produced this batch), and never once it is frozen
        if not self.norm_frozen:
            for p in paths:
                self.norm.update(p.obs)
        self.iteration += 1
        return {
            **warm,
            "explained_variance": ev_before,
            "surrogate_gain": float(loss_new) - loss_old_value if accepted else 0.0,
            "expected_gain": float(expected),
            "kl": kl_value,
            "step_fraction": frac if accepted else 0.0,
            "accepted": float(accepted),
            "policy_update_s": t_policy,
            "update_s": time.perf_counter() - t0,
            "log_std_mean": float(self.policy.log_std.detach().mean()),
        }

    def train_iteration(self, sampler: Any) -> dict[str, float]:
        t0 = time.perf_counter()
        paths = sampler.collect(self.actor(), self.config.batch_actions, seed=self.config.seed,
                                iteration=self.iteration)
        t_sample = time.perf_counter() - t0
        stats = self.update(paths)
        returns = [float(np.sum(p.rewards)) for p in paths]
        stats.update(sample_s=t_sample, mean_return=float(np.mean(returns)), paths=len(paths),
                     actions=int(sum(len(p.rewards) for p in paths)))
        stats["_paths"] = paths  # type: ignore[assignment]
        return stats
