"""How much of a fine-tune batch's return does the carried critic explain? The spec's fine-tune
(``studies/magnets-and-tether.toml``: its conditions, drawn physics, batch and KL) of chosen panel
designs, run for ITERATIONS iterations, printing each iteration's log: the critic's explained
variance on that batch before its update (1 - Var(return - V) / Var(return), GAE(0.97)
returns), the batch's success, the surrogate gain, the step's KL and the batch's paths.

python docs/experiments/finetune_critic_ev.py DESIGN[,DESIGN...] ITERATIONS FTSEED [POLICY]

POLICY: the base checkpoint to fine-tune (the spec's base policy, policies/base, by default).

Near 0, the advantages a step follows are mostly the batch's outcome noise (a climb or a flip
from nearly the same states), which no lambda or critic setting removes within one batch.
"""

import json
import sys
from dataclasses import replace

from spec_panel import PANEL, SPEC  # docs/experiments/spec_panel.py, beside this script

from policies.finetune import fine_tune
from roach_design.bench import load_panel, panel_conditions
from roach_design.sim.sampling import Sampler
from search.spec import load_spec

KEYS = ("success_estimate", "explained_variance", "surrogate_gain", "kl", "mean_return", "paths")

if __name__ == "__main__":
    names, iterations, ftseed = sys.argv[1].split(","), int(sys.argv[2]), int(sys.argv[3])
    spec = load_spec(SPEC)
    policy = sys.argv[4] if len(sys.argv) > 4 else spec.base_policy_dir
    task = replace(spec.finetune_task(), iterations=iterations, seed=ftseed)
    panel = dict(load_panel(PANEL))
    if unknown := [n for n in names if n not in panel]:
        raise SystemExit(f"DESIGN = {unknown} is not allowed: one of {', '.join(panel)}")
    for name in names:
        conditions = panel_conditions(spec, name, panel[name])
        with Sampler(conditions[0], task.env_config(), conditions=conditions) as sampler:
            _, log = fine_tune(policy, conditions[0], task, sampler=sampler)
        for row in log:
            print(json.dumps({"design": name, "iteration": row["iteration"],
                              **{k: round(float(row[k]), 3) for k in KEYS}}))
