"""Where a spec panel's fine-tune gains: zero-shot and fine-tuned by arena condition, over draws.

python docs/experiments/panel_by_condition.py RUN.json [RUN.json ...] [--by obstacle|condition]
e.g. the six committed study-task draws, docs/bench-finetune-panel-study-seed{1-ft0,...,6-ft5}.json. Each run is
a `bench finetune --spec ... --json` draw; episode i met condition i mod n of the run's
`task.conditions` (as a trial's episodes do). Per design and group (the obstacle, or the whole
condition) it prints the zero-shot and fine-tuned rates over all the draws' episodes and the
fine-tuned-minus-zero-shot difference averaged over draws with Student's t interval over them
(`mean_over_draws`, as `bench draws` does for a whole design, and refusing what it refuses), so
the fine-tune seed's spread is in the interval. Reads the JSON only: seconds.
"""

import json
import sys
from collections import defaultdict
from pathlib import Path

from roach_design.bench import pool_draws
from roach_design.evaluation.stats import mean_over_draws, paired_difference, se_of


def group_of(condition: str, by: str) -> str:
    return condition.split(" in ")[0] if by == "obstacle" else condition


def main(paths: list[str], by: str) -> None:
    runs = [json.loads(Path(p).read_text()) for p in paths]
    if any("task" not in r for r in runs):
        raise SystemExit("every run must be a `bench finetune --spec` run (its JSON has `task`)")
    if len({tuple(r["task"]["conditions"]) for r in runs}) != 1:
        raise SystemExit("the runs met different arena conditions")
    if len(runs) > 1:
        pool_draws(runs, paths)  # refuses runs that are not independent draws of one fine-tune, by name
    conditions = runs[0]["task"]["conditions"]
    groups = list(dict.fromkeys(group_of(c, by) for c in conditions))
    for name in [d["design"] for d in runs[0]["designs"]]:
        zero, tuned, count = defaultdict(int), defaultdict(int), defaultdict(int)
        per_draw, per_draw_se = defaultdict(list), defaultdict(list)
        for run in runs:
            row = next(d for d in run["designs"] if d["design"] == name)
            z_d, t_d = defaultdict(list), defaultdict(list)
            for i, (z, t) in enumerate(zip(row["zero_shot_outcomes"], row["fine_tuned_outcomes"], strict=True)):
                g = group_of(conditions[i % len(conditions)], by)
                z_d[g].append(z == "1")
                t_d[g].append(t == "1")
            for g in z_d:
                zero[g] += sum(z_d[g])
                tuned[g] += sum(t_d[g])
                count[g] += len(z_d[g])
                d = paired_difference(t_d[g], z_d[g])
                per_draw[g].append(d["difference"])
                per_draw_se[g].append(se_of(d["ci95"]))
        for g in groups:
            m = mean_over_draws(per_draw[g], per_draw_se[g]) if len(runs) > 1 else None
            print(json.dumps({"design": name, by: g, "episodes": count[g],
                              "zero_shot": zero[g] / count[g], "fine_tuned": tuned[g] / count[g],
                              "difference_by_draw": [round(v, 4) for v in per_draw[g]],
                              **({"mean_difference": m["mean"], "ci95": m["ci95"], "p": m["p"]} if m else {})}))


if __name__ == "__main__":
    args = sys.argv[1:]
    by = "obstacle"
    if "--by" in args:
        k = args.index("--by")
        by = args[k + 1]
        del args[k:k + 2]
    if by not in ("obstacle", "condition") or not args:
        raise SystemExit(__doc__)
    main(args, by)
