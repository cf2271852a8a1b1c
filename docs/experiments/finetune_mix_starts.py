"""The trial's fine-tune sampling the base curriculum's last-stage starts (training start and
primitives I, II and III drawn 1 : 1 : 2 : 2) instead of the full task's start alone, so more
of its 2,000-action batches fall where the panel designs fail (pitched up at the edge).
Zero-shot and fine-tuned are still scored on the full task, on the same episodes.

python docs/experiments/finetune_mix_starts.py SEED FINETUNE_SEED [SPEC] > OUT.json
Prints a ``bench finetune --json`` run of ``studies/panel.toml`` (200 episodes a design; with
SPEC, a study spec, on that study's task and with its trials' fine-tune budget), so
``roach-design bench compare`` pairs it with the plain fine-tune's run of the same seeds.
"""

import json
import sys
from dataclasses import dataclass, replace

from policies.finetune_task import FineTuneTask
from roach_design.bench import bench_finetune
from roach_design.sim.env import MIX, EnvConfig
from search.spec import load_spec


@dataclass(frozen=True)
class MixStartTask(FineTuneTask):
    """A trial's fine-tune whose batches start as the last curriculum stage's do: its config
    already carries that stage's ``mix_weights`` (as ``finetune_variants.py``'s ``starts:mix``)."""

    def env_config(self) -> EnvConfig:
        return replace(super().env_config(), start=MIX)


if __name__ == "__main__":
    seed, finetune_seed, spec = int(sys.argv[1]), int(sys.argv[2]), (sys.argv[3:] or [None])[0]
    plain = load_spec(spec).finetune_task() if spec else FineTuneTask()  # what bench finetune would run
    task = MixStartTask(**{**plain.__dict__, "seed": finetune_seed})
    out = bench_finetune("studies/panel.toml", "policies/base", episodes=200, seed=seed, task=task, spec=spec)
    cfg = task.env_config()
    out["finetune"]["sample_start"] = f"{cfg.start} {list(cfg.mix_weights)} (docs/experiments/finetune_mix_starts.py)"
    print(json.dumps(out, indent=1, default=float))
