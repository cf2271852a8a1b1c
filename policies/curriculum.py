"""The curriculum as data: stages read from TOML, each a design change plus an EnvConfig."""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass
from pathlib import Path

from roach_design.core import checks
from roach_design.core.design import Design, bounds, read_toml
from roach_design.core.errors import OptionError, SpecError, UserError, collected, combine, raise_all
from roach_design.core.limits import MAX_HORIZON_S, MAX_ITERATIONS
from roach_design.core.task import apply_obstacle
from roach_design.sim.env import CONTROL_DT_S, EnvConfig, RewardWeights, randomize_table

DEFAULT_CURRICULUM = Path(__file__).with_name("curriculum.toml")
PAPER_CURRICULUM = Path(__file__).with_name("curriculum-paper.toml")  # the paper's stages, from scratch


@dataclass(frozen=True)
class Stage:
    name: str
    kind: str = "trpo"  # "trpo" or "imitate"
    reward: str = "r4"
    obstacle: str = "step"
    step_height_m: float = 0.05
    slope_angle_deg: float = 30.0
    walls: bool = True
    channel_width_m: float = 0.20
    start: str = "train"
    mix_weights: tuple[float, ...] = ()  # start "mix": weights of train, I, II, III (empty: equal)
    connections: bool = True
    horizon_actions: int = 100
    max_iterations: int = 50
    min_iterations: int = 10
    plateau_window: int = 10
    plateau_tolerance: float = 0.01  # stop when the window's mean return gains under 1%
    imitation_episodes: int = 100
    imitation_epochs: int = 50
    imitation_noise: float = 0.3
    imitation_dagger_rounds: int = 0  # DAgger rounds after the first fit (0: plain behaviour cloning)
    imitation_dagger_episodes: int = 60  # the clone's own episodes a round, labelled by the teacher
    imitation_obstacles: tuple[str, ...] = ()  # e.g. ("step:0.05", "slope:20"); empty: the stage's own
    height_weight: float = RewardWeights.height  # weight of R4's z terms (metres); see curriculum.toml
    yaw_weight: float = RewardWeights.yaw  # p of R3
    success_pays_horizon: bool = False  # see EnvConfig: success ends a training episode with its value
    # > 0: each TRPO iteration's batch is spread over this many designs drawn afresh from the
    # design space (roach_design.sim.design_space), on design_obstacles (empty: the stage's own)
    design_samples: int = 0
    # with design_samples 0: the batch's paths go in turn to the stage's own design on each of these
    design_obstacles: tuple[str, ...] = ()
    # physics drawn per episode, as a study's [task.randomize] draws it: a TOML table of
    # name = [low, high] (roach_design.sim.env.RANDOMIZABLE), so a stage can train on the
    # spread of conditions a study scores on
    randomize: tuple[tuple[str, float, float], ...] = ()

    def design(self, base: Design) -> Design:
        return base.replace(**{
            "arena.obstacle": self.obstacle, "arena.step_height_m": self.step_height_m,
            "arena.slope_angle_deg": self.slope_angle_deg, "arena.walls": self.walls,
            "arena.channel_width_m": self.channel_width_m,
        })

    def env_config(self) -> EnvConfig:
        weights = RewardWeights(height=self.height_weight, yaw=self.yaw_weight)
        return EnvConfig(start=self.start, mix_weights=self.mix_weights, reward=self.reward,
                         connections=self.connections,
                         horizon_actions=self.horizon_actions, weights=weights,
                         terminate_on_success=self.kind == "imitate" or self.success_pays_horizon,
                         success_pays_horizon=self.success_pays_horizon, randomize=self.randomize)

    def plateaued(self, returns: list[float]) -> bool:
        w = self.plateau_window
        if len(returns) < max(self.min_iterations, 2 * w):
            return False
        prev, last = sum(returns[-2 * w:-w]) / w, sum(returns[-w:]) / w
        return last - prev < self.plateau_tolerance * max(abs(prev), 1e-6)


ARENA_FIELDS = ("step_height_m", "slope_angle_deg", "channel_width_m")  # a stage's arena: the Design's own ranges
_STAGE_RANGES: dict[str, tuple[float, float]] = {  # numeric fields: allowed [low, high]
    **{f: bounds(Design(), f"arena.{f}") for f in ARENA_FIELDS},
    "horizon_actions": (1, round(MAX_HORIZON_S / CONTROL_DT_S)), "max_iterations": (0, MAX_ITERATIONS),
    "min_iterations": (0, MAX_ITERATIONS), "plateau_window": (1, MAX_ITERATIONS), "plateau_tolerance": (0.0, 10.0),
    # the imitation's episodes are path_seed(seed, 10_000 + i), DAgger round r's 20_000 + 1_000 r + i
    # (policies.train): more would reuse the next block's starts
    "imitation_episodes": (1, 10_000), "imitation_epochs": (1, MAX_ITERATIONS), "imitation_noise": (0.0, 10.0),
    "imitation_dagger_rounds": (0, 50), "imitation_dagger_episodes": (1, 1_000),
    "height_weight": (0.0, 1e4), "yaw_weight": (0.0, 1e4), "design_samples": (0, 1000),
}


def _checked(where: str, raw: dict, errors: list[UserError]) -> dict:
    """Each value of the type and range of its ``Stage`` field (TOML keeps ``"10"`` a string);
    a value that is not goes to ``errors``, with the rest."""
    out = {}
    for key, v in raw.items():
        default = getattr(Stage, key, None) if key != "name" else ""
        w = f"{where}.{key}"
        with collected(errors):
            out[key] = _value(w, key, default, v)
    return out


def _value(w: str, key: str, default: object, v: object) -> object:
    if isinstance(default, bool):
        return checks.boolean(w, v)
    if isinstance(default, int):
        return checks.integer(w, v, *map(int, _STAGE_RANGES[key]))
    if isinstance(default, float):
        return checks.number(w, v, *_STAGE_RANGES[key])
    if key == "randomize":
        return randomize_table(w, v)
    if isinstance(default, tuple) and key == "mix_weights":  # the one list of numbers
        if not isinstance(v, list) or not all(isinstance(x, int | float) and not isinstance(x, bool) for x in v):
            raise SpecError(w, v, "a list of numbers, one weight for each start (train, I, II, III)")
        return tuple(float(x) for x in v)  # their count and signs: EnvConfig's check
    if isinstance(default, tuple):
        if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
            raise SpecError(w, v, "a list of obstacle strings, e.g. [\"step:0.05\", \"slope:20\"]")
        return tuple(v)
    return checks.text(w, v)


def load_curriculum(path: str | Path | None = None) -> list[Stage]:
    """The stages of a curriculum file; ``[defaults]`` fills what a stage does not set. Every
    table's and every stage's mistakes are listed at once."""
    p = Path(path) if path else DEFAULT_CURRICULUM
    data = read_toml(p, "--curriculum", SpecError)
    known = {f.name for f in dataclasses.fields(Stage)}
    errors: list[UserError] = [SpecError(t, data[t], "one of the tables [[stage]], [defaults]")
                               for t in sorted(set(data) - {"stage", "defaults"})]
    defaults = data.get("defaults", {})
    if not isinstance(defaults, dict) or not isinstance(data.get("stage", []), list):
        raise_all(errors + [SpecError("--curriculum", str(p), "a [defaults] table and [[stage]] tables")])
    errors += [SpecError(f"defaults.{k}", defaults[k], checks.one_of(k, sorted(known - {"name"})))
               for k in sorted(set(defaults) - (known - {"name"}))]
    base = _checked("defaults", {k: v for k, v in defaults.items() if k in known - {"name"}}, errors)
    stages, seen = [], []  # seen: every stage's name so far, mistaken stages' too
    inherited: dict[tuple[str, str, str], list[int]] = {}  # a [defaults] value's mistake: the stages it hit
    for i, own in enumerate(data.get("stage", [])):
        if not isinstance(own, dict):
            errors.append(SpecError(f"stage[{i}]", own, "a [[stage]] table"))
            seen.append(None)
            continue
        mistakes: list[UserError] = [SpecError(f"stage[{i}].{k}", own[k], checks.one_of(k, sorted(known)))
                                     for k in sorted(set(own) - known)]
        if "name" not in own:
            mistakes.append(SpecError(f"stage[{i}].name", None, "a name for every stage"))
        raw = {**base, **_checked(f"stage[{i}]", {k: v for k, v in own.items() if k in known}, mistakes)}
        mistakes += _stage_mistakes(i, raw, seen)
        seen.append(raw.get("name"))
        if "name" in raw:  # what needs the stage whole, read from the fields that passed alone
            alone = len(mistakes)
            with collected(mistakes):
                stage = _stage(i, raw)
                if not alone:
                    stages.append(stage)
        for m in mistakes:  # a value the stage took from [defaults] is named there, once
            key = m.path.removeprefix(f"stage[{i}].")
            if key in base and key not in own:
                inherited.setdefault((key, repr(m.value), m.allowed), []).append(i)
            else:
                errors.append(m)
    for (key, _, allowed), hit in inherited.items():
        which = f"stages {', '.join(map(str, hit))} take" if len(hit) > 1 else f"stage {hit[0]} takes"
        errors.append(SpecError(f"defaults.{key}", base[key], f"{allowed} ({which} it from [defaults])"))
    raise_all(errors)
    if not stages:
        raise SpecError("--curriculum", str(p), "at least one [[stage]]")
    return stages


STAGE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,79}")  # a folder name under stages/: no separators


def _stage_mistakes(i: int, raw: dict, earlier: list[str | None]) -> list[UserError]:
    """What a stage's fields cannot be together or beside the stages before it."""
    out: list[UserError] = []
    name = raw.get("name")
    if isinstance(name, str) and (not STAGE_NAME.fullmatch(name) or ".." in name):
        out.append(SpecError(f"stage[{i}].name", name, "1 to 80 letters, digits, '.', '_' or '-', starting with a "
                                                       "letter or digit (it names the stage's folder)"))
    elif isinstance(name, str) and name in earlier:
        out.append(SpecError(f"stage[{i}].name", name, f"a name no other stage has (stage[{earlier.index(name)}] "
                                                       "has it; a stage is resumed and selected by its name)"))
    lo, hi = raw.get("min_iterations", Stage.min_iterations), raw.get("max_iterations", Stage.max_iterations)
    if isinstance(lo, int) and isinstance(hi, int) and lo > hi:
        out.append(SpecError(f"stage[{i}].min_iterations", lo, f"at most max_iterations ({hi})"))
    return out


def _stage(i: int, raw: dict) -> Stage:
    stage = Stage(**raw)
    if stage.kind not in ("trpo", "imitate"):
        raise SpecError(f"stage[{i}].kind", stage.kind, "trpo or imitate")
    found: list[UserError] = []
    for whole in (lambda: stage.design(Design()), stage.env_config):  # its arena; its start, reward, draws
        try:
            whole()
        except UserError as exc:
            found += exc.errors()
    if found:  # named as the stage's own fields, not the Design's or EnvConfig's
        raise combine([SpecError(f"stage[{i}].{e.path.removeprefix('arena.')}", e.value, e.allowed)
                       for e in found])
    for field_name in ("imitation_obstacles", "design_obstacles"):
        for obstacle in getattr(stage, field_name):
            apply_obstacle(Design(), obstacle, option=f"stage[{i}].{field_name}")
    return stage


def final_stage(path: str | Path | None = None) -> Stage:
    """The curriculum's last stage: the task the base policy ends on and fine-tunes continue."""
    return load_curriculum(path)[-1]


def check_stage_name(stages: list[Stage], name: str | None, option: str = "--stop-after") -> None:
    """Refuse a stage name the curriculum lacks before any training is done (None: no stage named)."""
    names = [s.name for s in stages]
    if name is not None and name not in names:
        raise OptionError(option, name, f"the name of a stage of the curriculum: {', '.join(names)}")


def with_iterations(stages: list[Stage], iterations: dict[str, int]) -> list[Stage]:
    """The stages with some TRPO stages run for exactly N iterations (``--iterations STAGE=N``):
    training a stage longer, or on past its end by resuming, without a copy of the curriculum."""
    for name, n in iterations.items():
        check_stage_name(stages, name, "--iterations")
        if next(s for s in stages if s.name == name).kind != "trpo":
            raise OptionError("--iterations", f"{name}={n}", "a TRPO stage (an imitation stage has no iterations)")
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_ITERATIONS:
            raise OptionError("--iterations", f"{name}={n}", f"STAGE=N with N an integer from 1 to {MAX_ITERATIONS}")
    return [dataclasses.replace(s, max_iterations=iterations[s.name], min_iterations=iterations[s.name])
            if s.name in iterations else s for s in stages]
