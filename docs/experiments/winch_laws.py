"""The scripted climber's winch law against the one that was 0 until the rope clipped on.

python docs/experiments/winch_laws.py 200 II full
prints both success rates and the paired difference on the same seeded episodes.
"""

import sys

from roach_design.core.design import Design
from roach_design.evaluation.evaluate import evaluate, paired
from roach_design.sim.scripted import TETHER_ATTACHED, ScriptedClimber


class ZeroUntilClipped(ScriptedClimber):
    def act(self, obs):
        a = super().act(obs)
        if obs[TETHER_ATTACHED] <= 0.5:
            a[4] = 0.0
        return a


if __name__ == "__main__":
    episodes = int(sys.argv[1])
    for scenario in sys.argv[2:]:
        a = evaluate(ScriptedClimber(), Design(), scenario=scenario, episodes=episodes, seed=0)
        b = evaluate(ZeroUntilClipped(), Design(), scenario=scenario, episodes=episodes, seed=0)
        d = paired(a, b)
        print(f"{scenario}: smooth {d['a_success']:.1%}, zero until clipped {d['b_success']:.1%}, "
              f"difference {d['difference']:+.1%} {d['paired_ci95']}, McNemar p = {d['mcnemar_p']:.2g}", flush=True)
