"""Does the design-aware policy use its design block? The same policy on each panel design,
once told the true design and once told the default design's block, same seeded episodes.

python docs/experiments/design_block_ablation.py POLICY EPISODES SEED [PANEL]
Prints one JSON line a design (told - blind), then the pooled paired difference.
"""

import json
import sys

import numpy as np

from policies.checkpoint import load_actor
from roach_design.bench import load_panel
from roach_design.core.design import Design
from roach_design.evaluation.evaluate import evaluate, paired, reached
from roach_design.evaluation.stats import paired_difference
from roach_design.sim.design_space import design_features
from roach_design.sim.obs import DESIGN


class Blind:
    """The policy with the design block overwritten by the default design's."""

    def __init__(self, actor, block: np.ndarray) -> None:
        self.actor, self.block = actor, block

    def start_path(self, seed: int) -> None:
        self.actor.start_path(seed)

    def act(self, obs: np.ndarray) -> np.ndarray:
        obs = np.array(obs, np.float32)
        obs[DESIGN] = self.block
        return self.actor.act(obs)


if __name__ == "__main__":
    policy, episodes, seed = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    panel = sys.argv[4] if len(sys.argv) > 4 else "studies/panel.toml"
    told = load_actor(policy)
    blind = Blind(load_actor(policy), design_features(Design()))
    pooled_told, pooled_blind = [], []
    for name, design in load_panel(panel):
        if design == Design():
            continue  # told and blind are the same policy there
        rt, rb = evaluate(told, design, "full", episodes, seed), evaluate(blind, design, "full", episodes, seed)
        pooled_told += reached(rt)
        pooled_blind += reached(rb)
        c = paired(rt, rb)
        print(json.dumps({"design": name, "told": c["a_success"], "blind": c["b_success"],
                          "difference": c["difference"], "ci95": c["paired_ci95"], "mcnemar_p": c["mcnemar_p"]}),
              flush=True)
    print(json.dumps({"pooled": paired_difference(pooled_told, pooled_blind)}))
