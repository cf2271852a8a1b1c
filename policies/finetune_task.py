"""What a per-design fine-tune is: its budget, start, horizon and seed, in one dataclass.

Kept apart from the trainer (``policies.finetune``) so that reading a study spec, which
names a fine-tune, needs no torch: ``roach-design study status`` and the dashboard start
without it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from policies.curriculum import final_stage
from roach_design.core.errors import OptionError
from roach_design.sim.env import EnvConfig
from roach_design.sim.tasks import env_config_for


@dataclass(frozen=True)
class FineTuneTask:
    """Budget, start, horizon and seed of a fine-tune; the defaults are every caller's defaults."""

    iterations: int = 4
    batch_actions: int = 2000
    scenario: str = "full"
    horizon_s: float = 30.0
    seed: int = 0
    curriculum: str | None = None  # None: the shipped policies/curriculum.toml
    # Exploration noise the base policy survives: at the clone's std 0.37 its sampled climbs
    # succeed in 33-48% against the mean action's ~70%, so a batch would teach from a far
    # worse climber than the one evaluated. The fine-tune starts at most this noisy.
    exploration_std: float = 0.2
    # The trust region of a fine-tune step (sb3-contrib's default). A 2,000-action batch of the
    # default design's full task holds 20-23 paths, 90-100% of them climbs (the shipped policy,
    # fine-tune seeds 0 and 1), so the few failures that carry its gradient are mostly noise: at
    # the base curriculum's 0.05, four steps cost the default design 16 points on the base policy
    # of commit e5b0284 (32% -> 16%, 200 paired episodes, p = 5e-4); at 0.01 the panel's
    # fine-tunes stay inside the noise (policies/base/README.md, the fine-tune's summary table).
    max_kl: float = 0.01
    randomize: tuple[tuple[str, float, float], ...] = ()  # physics drawn per episode (EnvConfig.randomize)

    def __post_init__(self) -> None:
        for name, value, lo in (("iterations", self.iterations, 0), ("batch_actions", self.batch_actions, 1),
                                ("seed", self.seed, 0)):
            if isinstance(value, bool) or not isinstance(value, int) or value < lo:
                raise OptionError(name, value, f"an integer of at least {lo}")
        if isinstance(self.exploration_std, bool) or not (isinstance(self.exploration_std, (int, float))
                                                          and 0 < self.exploration_std <= 1):
            raise OptionError("exploration_std", self.exploration_std, "a number above 0 and at most 1")
        if isinstance(self.max_kl, bool) or not (isinstance(self.max_kl, (int, float)) and 0 < self.max_kl <= 1):
            raise OptionError("max_kl", self.max_kl, "a number above 0 and at most 1")
        self.env_config()  # scenario and horizon

    def env_config(self) -> EnvConfig:
        stage = final_stage(self.curriculum).env_config()
        last = replace(stage, terminate_on_success=stage.success_pays_horizon, randomize=self.randomize)
        return env_config_for(self.scenario, self.horizon_s, base=last)
