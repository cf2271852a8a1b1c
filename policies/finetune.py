"""The per-design fine-tune: one task definition that a study trial and ``train finetune`` share.

A fine-tune continues the curriculum's last stage (its reward, weights, connection rules
and success rule: reaching the top ends an episode with the value of staying there) on
the trial's design, from the scenario's start, for a few TRPO iterations, with the base
policy's normaliser frozen and its exploration noise capped.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from policies import checkpoint
from policies.checkpoint import weights_digest
from policies.finetune_task import FineTuneTask
from policies.train import success_estimate
from policies.trpo import TRPO, TRPOConfig
from roach_design.core.design import Design
from roach_design.core.errors import UserError
from roach_design.core.limits import SAMPLING_WORKERS
from roach_design.sim.sampling import Sampler

FINETUNE_LOG = "finetune_log.json"


def finished(out_dir: str | Path, policy_dir: str | Path, design: Design, task: FineTuneTask) -> bool:
    """Whether ``out_dir`` holds this very fine-tune, finished: from the same base weights, of
    the same design and task (its metadata is written last, so a killed fine-tune leaves
    none). Lets a long confirmation resume at the fine-tune it was in, not at its design's start."""
    try:
        meta = checkpoint.read_meta(out_dir)
    except UserError:
        return False
    return (meta.get("base_weights_sha256") == weights_digest(policy_dir) and
            meta.get("design_hash") == design.digest() and meta.get("finetune") == _task_meta(task))


def _task_meta(task: FineTuneTask) -> dict[str, Any]:
    """The task as its checkpoint records it (JSON's lists for the tuples)."""
    return json.loads(json.dumps(task.__dict__))


def fine_tune(policy_dir: str | Path, design: Design, task: FineTuneTask, out_dir: str | Path | None = None,
              workers: int = SAMPLING_WORKERS, sampler: Sampler | None = None,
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
                                        "base_weights_sha256": weights_digest(policy_dir)})
        (Path(out_dir) / FINETUNE_LOG).write_text(json.dumps(log, indent=1, default=float))
    return algo, log
