"""Two policies zero-shot on every design of a panel, paired on the same seeded episodes.

python docs/experiments/panel_zero_shot.py POLICY AGAINST EPISODES SEED [PANEL]
e.g. policies/base against policies/base/climb-mix-96 (the same run before its design stage):
does seeing the design adapt the policy before any fine-tune? Prints one JSON line a design.
"""

import json
import sys

from policies.checkpoint import load_actor
from roach_design.bench import load_panel
from roach_design.evaluation.evaluate import evaluate, paired
from roach_design.evaluation.stats import verdict

if __name__ == "__main__":
    policy, against, episodes, seed = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
    panel = sys.argv[5] if len(sys.argv) > 5 else "studies/panel.toml"
    a, b = load_actor(policy), load_actor(against)
    diffs = []
    for name, design in load_panel(panel):
        c = paired(evaluate(a, design, "full", episodes, seed), evaluate(b, design, "full", episodes, seed))
        diffs.append(c["difference"])
        print(json.dumps({"design": name, policy: c["a_success"], against: c["b_success"],
                          "difference": c["difference"], "ci95": c["paired_ci95"], "mcnemar_p": c["mcnemar_p"],
                          "verdict": verdict(c["paired_ci95"], c["mcnemar_p"])}), flush=True)
    print(json.dumps({"mean_difference": sum(diffs) / len(diffs)}))
