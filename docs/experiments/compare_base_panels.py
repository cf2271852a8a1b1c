"""Two base policies on the same panel episodes: B minus A, zero-shot and fine-tuned, paired.

python docs/experiments/compare_base_panels.py A.json B.json [A2.json B2.json ...]
Each run is a `bench finetune --json` draw with the same seed, episodes, panel and task (and
spec), made from a different base policy (`--policy`), which `bench compare` refuses by design
(it pairs fine-tunes of one policy). Episode i is the same start, condition and physics draw in
both runs, so per design the difference is paired episode by episode (McNemar's exact test and
the paired interval, `paired_difference`), and pooled over the panel (`panel_mean`). With
several pairs, each a fresh draw (its own episode and fine-tune seeds), the panel differences
are also averaged over the draws with Student's t interval over them (`mean_over_draws`, as
`bench draws` does), which holds the fine-tune seed's spread too. Reads the JSON only: seconds.
"""

import json
import sys
from pathlib import Path

from roach_design.bench import panel_mean
from roach_design.evaluation.stats import mean_over_draws, paired_difference

SAME = ("episodes", "seed", "task", "finetune", "spec")
KEYS = ("zero_shot_outcomes", "fine_tuned_outcomes")


def _ci(d: dict, key: str = "ci95") -> str:
    if d[key] is None:  # draws that agree exactly: no spread, so no t interval (mean_over_draws)
        return "[no spread: none]"
    lo, hi = d[key]
    return f"[{100 * lo:+.1f}, {100 * hi:+.1f}]"


def compare(path_a: str, path_b: str) -> dict[str, float]:
    """One draw's table; returns its panel differences (B minus A zero-shot and fine-tuned, B's own gain)."""
    a, b = (json.loads(Path(p).read_text()) for p in (path_a, path_b))
    if differ := [k for k in SAME if a.get(k) != b.get(k)]:
        raise SystemExit(f"{path_b}: the runs differ in {', '.join(differ)}: not the same episodes")
    rows_a, rows_b = ({r["design"]: r for r in run["designs"]} for run in (a, b))
    if list(rows_a) != list(rows_b):
        raise SystemExit(f"different panels: {list(rows_a)} against {list(rows_b)}")
    print(f"B {b['policy']} minus A {a['policy']}, {a['episodes']} episodes a design, seed {a['seed']}")
    print("| design | A zero-shot | B zero-shot | B minus A zero-shot [95% CI], p | A fine-tuned | B fine-tuned "
          "| B minus A fine-tuned [95% CI], p |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    pooled: dict[str, list] = {k: [] for k in KEYS}
    for name, ra in rows_a.items():
        rb, cells = rows_b[name], []
        for key in KEYS:
            xa, xb = ([c == "1" for c in r[key]] for r in (ra, rb))
            d = paired_difference(xb, xa)
            cells += [f"{sum(xa) / len(xa):.1%}", f"{sum(xb) / len(xb):.1%}",
                      f"{100 * d['difference']:+.1f} {_ci(d)}, {d['mcnemar_p']:.2g}"]
            pooled[key].append({"a": ra[key], "b": rb[key]})
        print(f"| {name} | " + " | ".join(cells) + " |")
    means = {key: panel_mean(rows, "b", "a") for key, rows in pooled.items()}
    print("| panel mean | " + " | ".join(f" | | **{100 * m['difference']:+.1f} {_ci(m)}**, {m['mcnemar_p']:.2g}"
                                         for m in means.values()) + " |")
    for run, label in ((a, "A"), (b, "B")):
        print(f"{label}'s fine-tuned minus its zero-shot: {100 * run['mean_difference']:+.1f} "
              f"{_ci(run, 'mean_ci95')}, p = {run['mean_mcnemar_p']:.2g}")
    return {"rows": pooled[KEYS[0]], "B minus A, fine-tuned": means[KEYS[1]]["difference"],
            "B's own gain": b["mean_difference"], "A's own gain": a["mean_difference"]}


def main(paths: list[str]) -> None:
    draws = [compare(paths[i], paths[i + 1]) for i in range(0, len(paths), 2)]
    seeds = [json.loads(Path(p).read_text())["seed"] for p in paths[::2]]
    if len(set(seeds)) != len(seeds):
        raise SystemExit(f"episode seeds {seeds}: draws that share a seed are not independent")
    if len(draws) > 1:
        # zero-shot has no seed but the episodes', so its draws pool as one paired test over all their episodes;
        # a fine-tune is also a draw of its seed, so those differences are averaged over draws (t)
        m = panel_mean([r for d in draws for r in d.pop("rows")], "b", "a")
        print(f"\nover {len(draws)} draws (episode seeds {seeds}):\n  B minus A, zero-shot, paired over all "
              f"{m['episodes']} episodes: {100 * m['difference']:+.1f} {_ci(m)}, McNemar p = {m['mcnemar_p']:.2g}")
        for what in draws[0]:
            t = mean_over_draws([d[what] for d in draws])
            p = "none" if t["p"] is None else f"{t['p']:.2g}"
            print(f"  {what}, t over draws ({len(draws) - 1} df): {100 * t['mean']:+.1f} {_ci(t)}, p = {p} "
                  f"(draws {', '.join(f'{100 * d[what]:+.1f}' for d in draws)})")


if __name__ == "__main__":
    if len(sys.argv) < 3 or len(sys.argv) % 2 == 0:
        raise SystemExit(__doc__)
    main(sys.argv[1:])
