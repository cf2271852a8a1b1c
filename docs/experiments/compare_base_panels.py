"""Two base policies on the same panel episodes: B minus A, zero-shot and fine-tuned, paired.

python docs/experiments/compare_base_panels.py A.json B.json
Each run is a `bench finetune --json` draw with the same seed, episodes, panel and task (and
spec), made from a different base policy (`--policy`), which `bench compare` refuses by design
(it pairs fine-tunes of one policy). Episode i is the same start, condition and physics draw in
both runs, so per design the difference is paired episode by episode (McNemar's exact test and
the paired interval, `paired_difference`), and pooled over the panel (`panel_mean`). Reads the
JSON only: seconds.
"""

import json
import sys
from pathlib import Path

from roach_design.bench import panel_mean
from roach_design.evaluation.stats import paired_difference

SAME = ("episodes", "seed", "task", "finetune", "spec")


def main(path_a: str, path_b: str) -> None:
    a, b = (json.loads(Path(p).read_text()) for p in (path_a, path_b))
    if differ := [k for k in SAME if a.get(k) != b.get(k)]:
        raise SystemExit(f"the runs differ in {', '.join(differ)}: not the same episodes")
    rows_a, rows_b = ({r["design"]: r for r in run["designs"]} for run in (a, b))
    if list(rows_a) != list(rows_b):
        raise SystemExit(f"different panels: {list(rows_a)} against {list(rows_b)}")
    print(f"B {b['policy']} minus A {a['policy']}, {a['episodes']} episodes a design, seed {a['seed']}")
    print("| design | A zero-shot | B zero-shot | B minus A zero-shot [95% CI], p | A fine-tuned | B fine-tuned "
          "| B minus A fine-tuned [95% CI], p |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    pooled = {k: [] for k in ("zero_shot_outcomes", "fine_tuned_outcomes")}
    for name, ra in rows_a.items():
        rb, cells = rows_b[name], []
        for key in pooled:
            xa, xb = ([c == "1" for c in r[key]] for r in (ra, rb))
            d = paired_difference(xb, xa)
            lo, hi = d["ci95"]
            cells += [f"{sum(xa) / len(xa):.1%}", f"{sum(xb) / len(xb):.1%}",
                      f"{100 * d['difference']:+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}], {d['mcnemar_p']:.2g}"]
            pooled[key].append({"a": ra[key], "b": rb[key]})
        print(f"| {name} | " + " | ".join(cells) + " |")
    cells = []
    for rows in pooled.values():
        m = panel_mean(rows, "b", "a")
        lo, hi = m["ci95"]
        cells += ["", "", f"**{100 * m['difference']:+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}]**, {m['mcnemar_p']:.2g}"]
    print("| panel mean | " + " | ".join(cells) + " |")
    for run, label in ((a, "A"), (b, "B")):
        lo, hi = run["mean_ci95"]
        print(f"{label}'s fine-tuned minus its zero-shot: {100 * run['mean_difference']:+.1f} "
              f"[{100 * lo:+.1f}, {100 * hi:+.1f}], p = {run['mean_mcnemar_p']:.2g}")


if __name__ == "__main__":
    if len(sys.argv) != 3:
        raise SystemExit(__doc__)
    main(*sys.argv[1:])
