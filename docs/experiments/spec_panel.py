"""The committed study's panel run that the fine-tune experiments each change one thing of:
``roach-design bench finetune --panel studies/panel.toml --spec studies/magnets-and-tether.toml
--seed SEED --finetune-seed FTSEED --json``, run here so a script can patch the fine-tune first.

A script's change is written into the run's ``finetune`` task under its own key, so ``bench
compare`` prints it beside the committed run of the same seeds and ``bench draws`` never pools
it as a draw of the plain fine-tune.
"""

import json
from dataclasses import replace
from typing import Any

from roach_design.bench import bench_finetune
from roach_design.core.machine import machine
from search.spec import load_spec

SPEC, PANEL, EPISODES = "studies/magnets-and-tether.toml", "studies/panel.toml", 200


def run(seed: int, ftseed: int, key: str, change: str, **task_fields: Any) -> None:
    """Print the bench's JSON with ``change`` recorded as ``finetune[key]``; ``task_fields``
    replace the spec's fine-tune fields (checked by FineTuneTask as the CLI's are)."""
    spec = load_spec(SPEC)
    task = replace(spec.finetune_task(), seed=ftseed, **task_fields)
    res = bench_finetune(PANEL, str(spec.base_policy_dir), EPISODES, seed, task=task, spec=SPEC)
    res["finetune"][key] = change
    print(json.dumps({**res, "machine": machine()}))
