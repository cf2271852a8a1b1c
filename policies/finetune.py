"""The per-design fine-tune: one task definition that a study trial and ``train finetune`` share.

A fine-tune continues the curriculum's last stage (its reward, weights, connection rules
and success rule: reaching the top ends an episode with the value of staying there) on
the trial's design, from the scenario's start, for a few TRPO iterations, with the base
policy's normaliser frozen and its exploration noise capped.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import torch

from policies import checkpoint
from policies.curriculum import final_stage
from policies.train import success_estimate
from policies.trpo import TRPO, TRPOConfig
from roach_design.core.design import Design
from roach_design.core.errors import OptionError, UserError
from roach_design.sim.env import EnvConfig
from roach_design.sim.sampling import Sampler
from roach_design.sim.tasks import env_config_for

FINETUNE_LOG = "finetune_log.json"


@dataclass(frozen=True)
class FineTuneTask:
    """Budget, start, horizon and seed of a fine-tune; the defaults are every caller's defaults."""

    iterations: int = 4
    batch_actions: int = 2000
    scenario: str = "full"
    horizon_s: float = 30.0
    seed: int = 0
    curriculum: str | None = None  # None: the shipped policies/curriculum.toml
    # Exploration noise the base policy survives: at the clone's std 0.37 its sampled climbs
    # succeed in 33-48% against the mean action's ~70%, so a batch would teach from a far
    # worse climber than the one evaluated. The fine-tune starts at most this noisy.
    exploration_std: float = 0.2
    # The trust region of a fine-tune step (sb3-contrib's default). A 2,000-action batch of
    # 30 s climbs holds 7-10 lumpy outcomes (a climb, a flip or a stall), so its gradient is
    # mostly noise: at the base curriculum's 0.05, four steps cost the default design 16
    # points (32% -> 16%, 200 paired episodes, p = 5e-4); at 0.01 they are inside the noise
    # on fresh episodes (-0.5 to +11.5 by fine-tune seed; policies/base/README.md).
    max_kl: float = 0.01
    randomize: tuple[tuple[str, float, float], ...] = ()  # physics drawn per episode (EnvConfig.randomize)

    def __post_init__(self) -> None:
        for name, value, lo in (("iterations", self.iterations, 0), ("batch_actions", self.batch_actions, 1),
                                ("seed", self.seed, 0)):
            if isinstance(value, bool) or not isinstance(value, int) or value < lo:
                raise OptionError(name, value, f"an integer of at least {lo}")
        if not (isinstance(self.exploration_std, (int, float)) and 0 < self.exploration_std <= 1):
            raise OptionError("exploration_std", self.exploration_std, "a number above 0 and at most 1")
        if isinstance(self.max_kl, bool) or not (isinstance(self.max_kl, (int, float)) and 0 < self.max_kl <= 1):
            raise OptionError("max_kl", self.max_kl, "a number above 0 and at most 1")
        self.env_config()  # scenario and horizon

    def env_config(self) -> EnvConfig:
        stage = final_stage(self.curriculum).env_config()
        last = replace(stage, terminate_on_success=stage.success_pays_horizon, randomize=self.randomize)
        return env_config_for(self.scenario, self.horizon_s, base=last)


def finished(out_dir: str | Path, policy_dir: str | Path, design: Design, task: FineTuneTask) -> bool:
    """Whether ``out_dir`` holds this very fine-tune, finished: from the same base weights, of
    the same design and task (its metadata is written last, so a killed fine-tune leaves
    none). Lets a long confirmation resume at the fine-tune it was in, not at its design's start."""
    try:
        meta = checkpoint.read_meta(out_dir)
    except UserError:
        return False
    return (meta.get("base_weights_sha256") == _weights_digest(policy_dir) and
            meta.get("design_hash") == design.digest() and meta.get("finetune") == _task_meta(task))


def _weights_digest(policy_dir: str | Path) -> str:
    """The base checkpoint's weights by content: a base replaced in place is another base."""
    return hashlib.sha256((Path(policy_dir) / checkpoint.WEIGHTS).read_bytes()).hexdigest()


def _task_meta(task: FineTuneTask) -> dict[str, Any]:
    """The task as its checkpoint records it (JSON's lists for the tuples)."""
    return json.loads(json.dumps(task.__dict__))


def fine_tune(policy_dir: str | Path, design: Design, task: FineTuneTask, out_dir: str | Path | None = None,
              workers: int = 2, sampler: Sampler | None = None,
              report: Callable[[int, dict[str, Any]], None] | None = None,
              after_iteration: Callable[[int, TRPO], None] | None = None) -> tuple[TRPO, list[dict[str, Any]]]:
    """A short TRPO run from a checkpoint on ``design`` (the search's inner loop).

    ``sampler``, if given, must have been made for ``design`` and ``task.env_config()``
    (a trial shares one pool between its fine-tune and its evaluation). ``report(i,
    stats)`` is called after every iteration, so a pruner can stop a bad design early.
    """
    algo, _ = checkpoint.load(policy_dir)
    # the base's own settings, but today's critic fitting, this task's seed, budget and trust region
    algo.config = TRPOConfig(**{**algo.config.to_dict(), "seed": task.seed, "batch_actions": task.batch_actions,
                                "max_kl": task.max_kl,
                                "value_epochs": TRPOConfig.value_epochs,
                                "critic_warmup_epochs": TRPOConfig.critic_warmup_epochs})
    algo.iteration = 0
    algo.norm_frozen = True  # the normaliser the base policy was trained with, unchanged
    with torch.no_grad():
        algo.policy.log_std.clamp_(max=math.log(task.exploration_std))
    own = sampler is None
    sampler = sampler or Sampler(design, task.env_config(), n_workers=workers)
    log = []
    try:
        for i in range(task.iterations):
            stats = algo.train_iteration(sampler)
            paths = stats.pop("_paths")
            row = {"iteration": i, "success_estimate": success_estimate(paths), **stats}
            log.append(row)
            if report:
                report(i, row)
            if after_iteration:  # e.g. a pruner's deterministic evaluation of the policy so far
                after_iteration(i, algo)
    finally:
        if own:
            sampler.close()
    if out_dir:
        checkpoint.save(algo, out_dir, {"fine_tuned_from": str(policy_dir), "design": design.to_dict(),
                                        "design_hash": design.digest(), "finetune": _task_meta(task),
                                        "base_weights_sha256": _weights_digest(policy_dir)})
        (Path(out_dir) / FINETUNE_LOG).write_text(json.dumps(log, indent=1, default=float))
    return algo, log
