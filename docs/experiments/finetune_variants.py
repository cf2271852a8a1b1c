"""Which fine-tune setting moves a panel design? Each variant fine-tunes the base policy on
one panel design, then runs on the same seeded full-task episodes as the zero-shot policy.

python docs/experiments/finetune_variants.py POLICY DESIGN EPISODES SEED VARIANT [VARIANT ...]

A VARIANT is NAME=KEY:VALUE,... over FineTuneTask's fields (iterations, max_kl,
exploration_std, seed, ...), plus starts:mix for the last curriculum stage's mixed starts
(climb-edge: training start and primitives I, II, III at 1 : 1 : 2 : 2) in place of the
full task's. e.g. trial=seed:0  mix=starts:mix  long=iterations:12  kl03=max_kl:0.03
Prints one JSON line a variant (paired against zero-shot) and the batch success by iteration.
"""

import json
import sys
import time
from dataclasses import fields, replace
from pathlib import Path
from tempfile import TemporaryDirectory

from policies.checkpoint import load_actor
from policies.finetune import FineTuneTask, fine_tune
from roach_design.bench import load_panel
from roach_design.evaluation.evaluate import evaluate, paired
from roach_design.sim.sampling import Sampler


def parse(variant: str) -> tuple[str, FineTuneTask, str]:
    name, _, spec = variant.partition("=")
    types = {f.name: type(getattr(FineTuneTask, f.name)) for f in fields(FineTuneTask) if hasattr(FineTuneTask, f.name)}
    kw, starts = {}, "full"
    for item in filter(None, spec.split(",")):
        key, _, value = item.partition(":")
        if key == "starts":
            starts = value
        elif key in types:
            kw[key] = types[key](value)
        else:
            raise SystemExit(f"variant {name}: unknown key {key!r}; allowed: starts, {', '.join(types)}")
    return name, FineTuneTask(**kw), starts


if __name__ == "__main__":
    policy, design_name, episodes, seed = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
    design = dict(load_panel("studies/panel.toml"))[design_name]
    with Sampler(design, FineTuneTask().env_config(), n_workers=2) as sampler:
        zero = evaluate(load_actor(policy), design, "full", episodes, seed, sampler=sampler)
    with TemporaryDirectory() as tmp:
        for name, task, starts in map(parse, sys.argv[5:]):
            config = task.env_config() if starts == "full" else replace(task.env_config(), start=starts)
            with Sampler(design, config, n_workers=2) as sampler:
                t0 = time.perf_counter()
                _, log = fine_tune(policy, design, task, Path(tmp) / name, sampler=sampler)
                seconds = time.perf_counter() - t0
                tuned = evaluate(load_actor(Path(tmp) / name), design, "full", episodes, seed, sampler=sampler)
            c = paired(tuned, zero)
            print(json.dumps({"design": design_name, "variant": name, "zero_shot": c["b_success"],
                              "fine_tuned": c["a_success"], "difference": c["difference"],
                              "ci95": c["paired_ci95"], "mcnemar_p": c["mcnemar_p"], "finetune_s": round(seconds, 1),
                              "batch_success": [round(r["success_estimate"], 3) for r in log]}), flush=True)
