"""Two base policies on the same panel episodes: B minus A, zero-shot and fine-tuned, paired.

python docs/experiments/compare_base_panels.py A.json B.json [A2.json B2.json ...]
Each run is a `bench finetune --json` draw with the same seed, episodes, panel and task (and
spec), made from a different base policy (`--policy`), which `bench compare` refuses by design
(it pairs fine-tunes of one policy). Episode i is the same start, condition and physics draw in
both runs, so per design the difference is paired episode by episode (McNemar's exact test and
the paired interval, `paired_difference`), and pooled over the panel (`panel_mean`). With
several pairs, each a fresh draw (its own episode and fine-tune seeds), the panel differences
are also averaged over the draws with Student's t interval over them (`mean_over_draws`, as
`bench draws` does: its spread never below the draws' own episode noise), which holds the
fine-tune seed's spread too. Reads the JSON only: seconds.
"""

import json
import sys
from pathlib import Path

from roach_design.bench import panel_mean
from roach_design.evaluation.stats import mean_over_draws, paired_difference, se_of

SAME = ("episodes", "seed", "task", "finetune", "spec")
KEYS = ("zero_shot_outcomes", "fine_tuned_outcomes")


def _ci(d: dict, key: str = "ci95") -> str:
    if d[key] is None:  # draws that agree exactly: no spread, so no t interval (mean_over_draws)
        return "[no spread: none]"
    lo, hi = d[key]
    return f"[{100 * lo:+.1f}, {100 * hi:+.1f}]"


def check(path_b: str, a: dict, b: dict) -> None:
    if differ := [k for k in SAME if a.get(k) != b.get(k)]:
        raise SystemExit(f"{path_b}: the runs differ in {', '.join(differ)}: not the same episodes")
    if (da := [r["design"] for r in a["designs"]]) != (db := [r["design"] for r in b["designs"]]):
        raise SystemExit(f"{path_b}: different panels: {da} against {db}")


def compare(a: dict, b: dict) -> dict:
    """One draw's table; returns its seed, zero-shot rows and panel differences (fine-tuned, own gains)."""
    rows_a, rows_b = ({r["design"]: r for r in run["designs"]} for run in (a, b))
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
    # each difference with its standard error over this draw's episodes, the floor of its spread over draws
    return {"rows": pooled[KEYS[0]], "diffs": {
        "B minus A, fine-tuned": (means[KEYS[1]]["difference"], se_of(means[KEYS[1]]["ci95"])),
        "B's own gain": (b["mean_difference"], se_of(b["mean_ci95"])),
        "A's own gain": (a["mean_difference"], se_of(a["mean_ci95"]))}}


def main(paths: list[str]) -> None:
    runs = [json.loads(Path(p).read_text()) for p in paths]
    pairs = list(zip(runs[::2], runs[1::2], strict=True))
    for path_b, (a, b) in zip(paths[1::2], pairs, strict=True):
        check(path_b, a, b)
    seeds = [a["seed"] for a, _ in pairs]
    if len(set(seeds)) != len(seeds):  # refused before any number, as bench draws refuses them
        raise SystemExit(f"episode seeds {seeds}: draws that share a seed are not independent")
    draws = [compare(a, b) for a, b in pairs]
    if len(draws) > 1:
        # zero-shot has no seed but the episodes', so its draws pool as one paired test over all their episodes;
        # a fine-tune is also a draw of its seed, so those differences are averaged over draws (t)
        m = panel_mean([r for d in draws for r in d["rows"]], "b", "a")
        print(f"\nover {len(draws)} draws (episode seeds {seeds}):\n  B minus A, zero-shot, paired over all "
              f"{m['episodes']} episodes: {100 * m['difference']:+.1f} {_ci(m)}, McNemar p = {m['mcnemar_p']:.2g}")
        for what in draws[0]["diffs"]:
            values = [d["diffs"][what][0] for d in draws]
            t = mean_over_draws(values, [d["diffs"][what][1] for d in draws])
            p = "none" if t["p"] is None else f"{t['p']:.2g}"
            print(f"  {what}, t over draws ({len(draws) - 1} df): {100 * t['mean']:+.1f} {_ci(t)}, p = {p} "
                  f"(draws {', '.join(f'{100 * v:+.1f}' for v in values)})")


if __name__ == "__main__":
    if len(sys.argv) < 3 or len(sys.argv) % 2 == 0:
        raise SystemExit(__doc__)
    main(sys.argv[1:])
