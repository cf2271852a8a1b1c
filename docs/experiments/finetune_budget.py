"""How many actions does a panel design's fine-tune need before it gains? One long fine-tune
of the base policy on one panel design, its policy taken at chosen iterations and run on the
same seeded full-task episodes as the zero-shot policy.

python docs/experiments/finetune_budget.py POLICY DESIGN EPISODES SEED BATCH MAX_KL ITERATIONS [OPTION ...]

ITERATIONS is a comma list, e.g. 4,10,20,40 (the last is the run's length). A trial runs
4 iterations of 2,000 actions at KL 0.01 in 35-50 s. Prints one JSON line a checkpoint
(paired against zero-shot), with the fine-tune seconds spent to reach it. Every policy is
run by its mean action, as everywhere else; with ``sampled`` also by sampled actions (what
TRPO's batches see; zero-shot at the fine-tune's starting noise), on the same episodes.
OPTIONs: ``sampled``; ``ftseed=N`` (the fine-tune's seed, default a trial's 0); ``out=DIR``
(the last checkpoint, as ``train finetune`` writes it); ``physics=NAME:VALUE`` (one of the
environment's randomisable values held fixed, e.g. ``shell_friction:0.5``, for the fine-tune
and every evaluation alike: a build whose measured value differs from the simulated one).
"""

import json
import sys
import time
from dataclasses import replace

from policies.checkpoint import load_actor
from policies.finetune import FineTuneTask, fine_tune
from roach_design.bench import load_panel
from roach_design.evaluation.evaluate import evaluate, paired
from roach_design.sim.sampling import Sampler

if __name__ == "__main__":
    policy, design_name, episodes, seed = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
    batch, max_kl = int(sys.argv[5]), float(sys.argv[6])
    marks = sorted({int(i) for i in sys.argv[7].split(",")})
    options = dict(a.partition("=")[::2] for a in sys.argv[8:])
    if unknown := set(options) - {"sampled", "ftseed", "out", "physics"}:
        raise SystemExit(f"unknown options {sorted(unknown)}; allowed: sampled, ftseed=N, out=DIR, physics=NAME:VALUE")
    fixed = ()
    if "physics" in options:
        name, _, value = options["physics"].partition(":")
        fixed = ((name, float(value), float(value)),)
    sampled = "sampled" in options
    design = dict(load_panel("studies/panel.toml"))[design_name]
    task = replace(FineTuneTask(), iterations=marks[-1], batch_actions=batch, max_kl=max_kl,
                   seed=int(options.get("ftseed", 0)), randomize=fixed)
    snapshots, seconds = {}, {}
    with Sampler(design, task.env_config(), n_workers=2) as sampler:
        def run(actor):
            return evaluate(actor, design, "full", episodes, seed, sampler=sampler, randomize=fixed)

        zero = run(load_actor(policy))
        if sampled:  # the base policy at the noise a fine-tune starts from (0 iterations: no step taken)
            start, _ = fine_tune(policy, design, replace(task, iterations=0), sampler=sampler)
            zero_sampled = run(start.actor(deterministic=False))
        t0 = time.perf_counter()

        def keep(i: int, algo) -> None:
            if i + 1 in marks:
                snapshots[i + 1] = algo.actor(deterministic=False)  # its mean action: replace(..., deterministic=True)
                seconds[i + 1] = time.perf_counter() - t0

        _, log = fine_tune(policy, design, task, options.get("out"), sampler=sampler, after_iteration=keep)
        print(json.dumps({"batch_success": [round(r["success_estimate"], 3) for r in log]}), flush=True)
        for n in marks:
            c = paired(run(replace(snapshots[n], deterministic=True)), zero)
            row = {"design": design_name, "batch": batch, "max_kl": max_kl, "finetune_seed": task.seed,
                   "iterations": n, "actions": n * batch,
                   "finetune_s": round(seconds[n], 1), "zero_shot": c["b_success"], "fine_tuned": c["a_success"],
                   "difference": c["difference"], "ci95": c["paired_ci95"], "mcnemar_p": c["mcnemar_p"]}
            if sampled:
                s = paired(run(snapshots[n]), zero_sampled)
                row.update(sampled_zero_shot=s["b_success"], sampled_fine_tuned=s["a_success"],
                           sampled_difference=s["difference"], sampled_ci95=s["paired_ci95"],
                           sampled_mcnemar_p=s["mcnemar_p"])
            print(json.dumps(row), flush=True)
