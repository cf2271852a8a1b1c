"""Would stratifying by arena condition narrow a spec panel's paired intervals? (issue 13)

python docs/experiments/stratified_se.py RUN.json [RUN.json ...]
e.g. the committed study-task draws that kept outcomes, docs/bench-finetune-panel-*-study-seed*.json.
Each run is a `bench finetune --spec ... --json` draw; episode i met condition i mod n of its
`task.conditions`, as a trial's episodes do. For each design-draw whose outcomes differ at all it
prints the post-stratified paired standard error over the plain one (`paired_difference`'s), each
variance on its own degrees of freedom (n - conditions within, n - 1 in all), so that the ratio is
near 1 when the conditions explain nothing of where the fine-tune wins and loses, and below 1 by
as much as they do. Reads the JSON only: seconds.
"""

import json
import math
import statistics
import sys
from pathlib import Path


def ratio(zero: str, tuned: str, conditions: int) -> float | None:
    d = [int(b) - int(a) for a, b in zip(zero, tuned, strict=True)]
    mean = sum(d) / len(d)
    total = math.fsum((x - mean) ** 2 for x in d)
    if total == 0:
        return None
    within = 0.0
    for h in range(conditions):
        part = d[h::conditions]
        m = sum(part) / len(part)
        within += math.fsum((x - m) ** 2 for x in part)
    return math.sqrt((within / (len(d) - conditions)) / (total / (len(d) - 1)))


def main(paths: list[str]) -> None:
    ratios = []
    for path in paths:
        run = json.loads(Path(path).read_text())
        if "task" not in run:
            raise SystemExit(f"{path}: not a `bench finetune --spec` run (its JSON has no `task`)")
        n = len(run["task"]["conditions"])
        for row in run["designs"]:
            if "zero_shot_outcomes" not in row:
                raise SystemExit(f"{path}: design {row['design']!r} kept no outcomes")
            r = ratio(row["zero_shot_outcomes"], row["fine_tuned_outcomes"], n)
            if r is not None:
                ratios.append(r)
                print(f"{path}  {row['design']:<24} stratified / plain paired SE {r:.3f}")
    if not ratios:
        raise SystemExit("no design-draw with any discordant episode")
    print(f"{len(ratios)} design-draws: mean {statistics.fmean(ratios):.3f}, range {min(ratios):.3f}-{max(ratios):.3f}")


if __name__ == "__main__":
    main(sys.argv[1:])
