"""Two policies zero-shot on every design of a panel, paired on the same seeded episodes.

python docs/experiments/panel_zero_shot.py POLICY AGAINST EPISODES SEED [PANEL]
e.g. policies/base against policies/base/climb-mix-96 (the same run before its design stage):
does seeing the design adapt the policy before any fine-tune? Prints one JSON line a design,
then the pooled paired difference over all the panel's episodes.
"""

import json
import sys

from policies.checkpoint import load_actor
from roach_design.bench import load_panel
from roach_design.evaluation.evaluate import evaluate, paired, reached
from roach_design.evaluation.stats import paired_difference, verdict

if __name__ == "__main__":
    policy, against, episodes, seed = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
    panel = sys.argv[5] if len(sys.argv) > 5 else "studies/panel.toml"
    a, b = load_actor(policy), load_actor(against)
    pooled_a, pooled_b = [], []
    for name, design in load_panel(panel):
        ra, rb = evaluate(a, design, "full", episodes, seed), evaluate(b, design, "full", episodes, seed)
        pooled_a += reached(ra)
        pooled_b += reached(rb)
        c = paired(ra, rb)
        print(json.dumps({"design": name, policy: c["a_success"], against: c["b_success"],
                          "difference": c["difference"], "ci95": c["paired_ci95"], "mcnemar_p": c["mcnemar_p"],
                          "verdict": verdict(c["paired_ci95"], c["mcnemar_p"])}), flush=True)
    print(json.dumps({"pooled": paired_difference(pooled_a, pooled_b)}))
