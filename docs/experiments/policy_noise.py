"""Does the exploration noise break a policy's climbs? (policies/base/README.md, "Why this stage")

python docs/experiments/policy_noise.py policies/base/climb-designs-90 100 7
prints full-task success and outcome fractions of the mean action, of the sampled policy
at std 0.2 on every action, and with the winch's std cut to 0.05, on the same episodes.
"""

import sys
from dataclasses import replace

import numpy as np

from policies import checkpoint
from roach_design.core.design import Design
from roach_design.evaluation.evaluate import evaluate

STD = {"all 0.2": [0.2] * 7, "winch 0.05, the rest 0.2": [0.2] * 4 + [0.05] + [0.2] * 2}


def main() -> None:
    policy, episodes, seed = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    algo, _ = checkpoint.load(policy)
    sampled = algo.actor(deterministic=False)
    actors = {"mean action": algo.actor(deterministic=True)}
    actors |= {k: replace(sampled, log_std=np.log(np.array(v, np.float32))) for k, v in STD.items()}
    for name, actor in actors.items():
        s = evaluate(actor, Design(), scenario="full", episodes=episodes, seed=seed).summary
        fractions = {k: round(v, 3) for k, v in s["outcome_fractions"].items() if v}
        print(f"{name}: {s['success_rate']:.1%} {fractions}", flush=True)


if __name__ == "__main__":
    main()
