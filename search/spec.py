"""Study specs: a TOML file naming the search space over Design fields, task and budget."""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import optuna

import policies
from policies.finetune_task import FineTuneTask
from roach_design.core import checks
from roach_design.core.design import (
    FIELD_PATHS,
    Design,
    bounds,
    field_info,
    flatten,
    parse_toml,
    range_inputs,
    read_text,
)
from roach_design.core.errors import SpecError, UserError, collected, raise_all
from roach_design.core.limits import (
    MAX_BATCH_ACTIONS,
    MAX_EPISODES,
    MAX_HORIZON_S,
    MAX_ITERATIONS,
    MAX_SEED,
    MAX_TRIALS,
)
from roach_design.core.seeding import path_seed
from roach_design.core.task import apply_obstacle, condition_name
from roach_design.sim.env import randomize_table
from roach_design.sim.tasks import SCENARIO_STARTS

SECONDARY_OBJECTIVES = ("total_magnet_mass_kg", "max_tension_n")
SAMPLERS = ("tpe", "random", "nsga2")
PRUNERS = ("none", "median", "successive-halving")
TOP_KEYS = {"study", "task", "budget", "sampler", "pruner", "objectives", "space", "confirm", "baseline"}
ARENA_TASK_FIELDS = ("arena.obstacle", "arena.step_height_m", "arena.slope_angle_deg", "arena.channel_width_m")


@dataclass(frozen=True)
class Param:
    """One searched (or fixed) design field."""

    path: str
    low: float | None = None
    high: float | None = None
    log: bool = False
    step: float | None = None
    choices: tuple[Any, ...] | None = None
    value: Any = None
    integer: bool = False

    @property
    def fixed(self) -> bool:
        return self.low is None and self.choices is None

    def suggest(self, trial: optuna.Trial) -> Any:
        if self.fixed:
            return self.value
        if self.choices is not None:
            return trial.suggest_categorical(self.path, list(self.choices))
        if self.integer:
            return trial.suggest_int(self.path, int(self.low), int(self.high), log=self.log, step=int(self.step or 1))
        return trial.suggest_float(self.path, self.low, self.high, log=self.log, step=self.step)


@dataclass(frozen=True)
class StudySpec:
    """A study: the searched mechanism fields, the task (one or several arena conditions),
    the budgets of screening and confirmation, sampler, pruner and objectives."""

    space: tuple[Param, ...]
    scenario: str = FineTuneTask.scenario
    obstacles: tuple[str, ...] = ("step:0.05",)
    channel_widths_m: tuple[float, ...] = ()  # empty: the design's own channel
    search_arena: bool = False  # true: arena fields may be searched, and the task leaves them alone
    horizon_s: float = FineTuneTask.horizon_s
    randomize: tuple[tuple[str, float, float], ...] = ()  # [task.randomize]: physics drawn per episode
    finetune_iterations: int = FineTuneTask.iterations
    finetune_batch_actions: int = FineTuneTask.batch_actions
    finetune_max_kl: float = FineTuneTask.max_kl
    eval_episodes: int = 40
    report_every: int = 1
    sampler: str = "tpe"
    sampler_startup_trials: int = 5
    pruner: str = "none"  # pruning on one exploration batch threw away good designs
    pruner_startup_trials: int = 3
    # fine-tune iterations done before a pruner may stop a trial: Optuna's step is the iterations done
    pruner_warmup_steps: int = 2
    pruner_episodes: int = 20  # a pruner judges the policy's mean action on this many episodes
    confirm_top_k: int = 3
    confirm_episodes: int = 200
    confirm_finetune_seeds: int = 2
    confirm_finetune_iterations: int | None = None  # None: the screening's [budget] values
    confirm_finetune_batch_actions: int | None = None
    baseline: tuple[tuple[str, Any], ...] = ()  # the design the best is compared with; empty: Design()
    seed: int = 0
    secondary_objective: str | None = None
    base_policy: str = "policies/base"
    source: str = field(default="", compare=False)  # the TOML text, kept with the study

    @property
    def base_policy_dir(self) -> Path:
        """The spec's base policy; ``policies/base`` falls back to the installed package's copy."""
        p = Path(self.base_policy)
        if not p.exists() and self.base_policy.rstrip("/") == "policies/base":
            return Path(policies.__file__).parent / "base"
        return p

    def finetune_task(self) -> FineTuneTask:
        """The trial's fine-tune; ``train finetune`` with the same values reproduces it."""
        return FineTuneTask(iterations=self.finetune_iterations, batch_actions=self.finetune_batch_actions,
                            scenario=self.scenario, horizon_s=self.horizon_s, seed=self.seed,
                            randomize=self.randomize, max_kl=self.finetune_max_kl)

    def confirm_finetune_task(self) -> FineTuneTask:
        """The confirmation's fine-tune: the trial's, with ``[confirm]``'s budget where it sets one.

        A design far from what the base policy climbs may need far more samples than a trial
        affords: the nose anchor gained nothing from 4 x 2,000 actions and +21 points from
        40 x 5,000 (policies/base/README.md). The baseline gets the same budget, so the
        comparison stays paired."""
        t = self.finetune_task()
        return replace(t, iterations=t.iterations if self.confirm_finetune_iterations is None
                       else self.confirm_finetune_iterations,
                       batch_actions=t.batch_actions if self.confirm_finetune_batch_actions is None
                       else self.confirm_finetune_batch_actions)

    @property
    def directions(self) -> list[str]:
        return ["maximize"] + (["minimize"] if self.secondary_objective else [])

    @property
    def fixed(self) -> dict[str, Any]:
        """The design fields the spec holds at one value: every trial has them."""
        return {p.path: p.value for p in self.space if p.fixed}

    def design(self, values: dict[str, Any]) -> Design:
        """The trial's mechanism: defaults, fixed values, then the sampled ones (no task applied)."""
        return Design.from_dict({**self.fixed, **values})

    def conditions(self, design: Design) -> list[Design]:
        """The design in every arena condition of the task (obstacles x channel widths).

        An arena field the spec searches or fixes is the design's own and no condition changes it
        (a condition overriding it would run another arena than the trial's row records).
        """
        searched = {p.path for p in self.space}
        out = []
        for obstacle in self.obstacles:
            d = design if searched & {"arena.obstacle", "arena.step_height_m", "arena.slope_angle_deg"} else \
                apply_obstacle(design, obstacle, "task.obstacles")
            for width in self.channel_widths_m or (None,):
                if width is None or "arena.channel_width_m" in searched:
                    out.append(d)
                    continue
                try:
                    out.append(d.replace(**{"arena.channel_width_m": width}))
                except UserError as exc:  # named as the spec's field, which the user wrote
                    raise SpecError("task.channel_widths_m", width, exc.allowed) from None
        return list(dict.fromkeys(out))  # searched arena fields can make conditions coincide

    @property
    def obstacle(self) -> str:
        return self.obstacles[0]

    def baseline_params(self) -> dict[str, Any]:
        """The baseline's value of every searched field (Design() defaults unless [baseline] sets it)."""
        base = self.design(dict(self.baseline)).to_dict()
        return {p.path: base[p.path] for p in self.space if not p.fixed}

    @property
    def pruner_seed(self) -> int:
        return path_seed(self.seed, PRUNER_STREAM) % (MAX_SEED + 1)

    @property
    def confirm_seed(self) -> int:
        """Evaluation seed of confirmations: its episode seeds are disjoint from the screening's."""
        return path_seed(self.seed, CONFIRM_STREAM) % (MAX_SEED + 1)

    def confirm_finetune_seed(self, j: int) -> int:
        return path_seed(self.seed, CONFIRM_STREAM, j) % (MAX_SEED + 1)

    def make_sampler(self, stream: int = 0) -> optuna.samplers.BaseSampler:
        """The sampler of one process. ``stream`` tells processes (and successive runs) apart,
        so that no two draw the same parameters: each gets its own seed from the spec's, and
        TPE lies about running trials (``constant_liar``) so parallel workers spread out."""
        seed = path_seed(self.seed, SAMPLER_STREAM, stream) % (MAX_SEED + 1)
        if self.sampler == "random":
            return optuna.samplers.RandomSampler(seed=seed)
        if self.sampler == "nsga2":
            return optuna.samplers.NSGAIISampler(seed=seed)
        return optuna.samplers.TPESampler(seed=seed, n_startup_trials=self.sampler_startup_trials,
                                          multivariate=True, constant_liar=True)

    def make_pruner(self) -> optuna.pruners.BasePruner:
        if self.pruner == "none" or self.secondary_objective:
            return optuna.pruners.NopPruner()  # Optuna cannot prune multi-objective trials
        if self.pruner == "successive-halving":
            return optuna.pruners.SuccessiveHalvingPruner(min_resource=max(1, self.pruner_warmup_steps))
        return optuna.pruners.MedianPruner(n_startup_trials=self.pruner_startup_trials,
                                           n_warmup_steps=self.pruner_warmup_steps)


def secondary_value(design: Design, name: str) -> float:
    if name == "total_magnet_mass_kg":  # four switchable magnets, two on each robot
        return 4 * design.magnets.magnet_mass_kg
    if name == "max_tension_n":
        return design.tether.max_tension_n
    raise KeyError(name)


_int, _number, _text, _bool = checks.integer, checks.number, checks.text, checks.boolean
SAMPLER_STREAM, CONFIRM_STREAM, PRUNER_STREAM = 7_001, 7_002, 7_003  # path_seed streams of the spec's seed


def _list(where: str, v: Any, item: Any) -> tuple[Any, ...]:
    if not isinstance(v, list) or not v:
        raise SpecError(where, v, "a non-empty list")
    return tuple(item(f"{where}[{i}]", x) for i, x in enumerate(v))


def _param(path: str, raw: Any) -> Param:
    where = f"space.{path}"
    if path not in FIELD_PATHS:
        raise SpecError(where, raw, f"a design field; {checks.one_of(path, FIELD_PATHS)}")
    f = field_info(path)
    if not isinstance(raw, dict):
        raw = {"value": raw}
    allowed = {"low", "high", "log", "step", "choices", "value"}
    unknown = sorted(set(raw) - allowed)
    if unknown:
        raise SpecError(f"{where}.{unknown[0]}", raw[unknown[0]], checks.one_of(unknown[0], sorted(allowed)))
    kinds = [k for k in ("low", "choices", "value") if k in raw]
    if len(kinds) != 1 or ("low" in raw) != ("high" in raw):
        raise SpecError(where, raw, "exactly one of {low, high}, {choices} or {value}")
    if ("log" in raw or "step" in raw) and "low" not in raw:
        key = "log" if "log" in raw else "step"
        raise SpecError(f"{where}.{key}", raw[key], "only beside low and high")
    if "choices" in raw:
        choices = raw["choices"]
        if not isinstance(choices, list) or not choices:
            raise SpecError(f"{where}.choices", choices, "a non-empty list of values")
        if len({repr(c) for c in choices}) != len(choices):
            raise SpecError(f"{where}.choices", choices, "values listed once each")
    if "min" in f.metadata:
        lo, hi = float(f.metadata["min"]), float(f.metadata["max"])
        if "low" in raw:
            low = _number(f"{where}.low", raw["low"], lo, hi)
            high = _number(f"{where}.high", raw["high"], lo, hi)
            if low > high:
                raise SpecError(f"{where}.low", raw["low"], f"at most high ({high:g})")
            log = _bool(f"{where}.log", raw.get("log", False))
            if log and low <= 0:
                raise SpecError(f"{where}.low", raw["low"], "above 0 for a log scale")
            step = None
            if "step" in raw:
                step = _number(f"{where}.step", raw["step"], 0.0, max(high - low, 0.0), low_open=True)
                if log:
                    raise SpecError(f"{where}.step", raw["step"],
                                    "no step on a log scale (Optuna takes one or the other)")
            return Param(path, low, high, log, step)
        values = raw["choices"] if "choices" in raw else [raw["value"]]
        floats = tuple(_number(where, v, lo, hi) for v in values)
        if "choices" in raw:
            return Param(path, choices=floats)
        return Param(path, value=floats[0])
    allowed_values = f.metadata.get("choices", (True, False))
    if "low" in raw:
        raise SpecError(where, raw, "choices or a value (not a range)")
    values = raw["choices"] if "choices" in raw else [raw["value"]]
    for v in values:
        if v not in allowed_values or type(v) is not type(allowed_values[0]):
            raise SpecError(where, v, f"one of {', '.join(map(str, allowed_values))}")
    return Param(path, choices=tuple(values)) if "choices" in raw else Param(path, value=values[0])


# table -> key -> (StudySpec attribute or None, checker(where, value) -> value)
_SCHEMA: dict[str, dict[str, tuple[str | None, Any]]] = {
    "study": {"seed": ("seed", lambda w, v: _int(w, v, 0, MAX_SEED)),
              "base_policy": ("base_policy", _text)},
    "task": {"scenario": ("scenario", lambda w, v: _text(w, v, tuple(SCENARIO_STARTS))),
             "obstacle": ("obstacles", lambda w, v: (_text(w, v),)),
             "obstacles": ("obstacles", lambda w, v: _list(w, v, _text)),
             "channel_widths_m": ("channel_widths_m", lambda w, v: _list(w, v, lambda ww, x: _number(ww, x, 0.0, 1.0))),
             "search_arena": ("search_arena", _bool),
             "randomize": ("randomize", randomize_table),
             "horizon_s": ("horizon_s", lambda w, v: _number(w, v, 0.0, MAX_HORIZON_S, low_open=True))},
    "confirm": {"top_k": ("confirm_top_k", lambda w, v: _int(w, v, 0, 100)),
                "episodes": ("confirm_episodes", lambda w, v: _int(w, v, 2, MAX_EPISODES)),
                "finetune_seeds": ("confirm_finetune_seeds", lambda w, v: _int(w, v, 1, 100)),
                "finetune_iterations": ("confirm_finetune_iterations", lambda w, v: _int(w, v, 0, MAX_ITERATIONS)),
                "finetune_batch_actions": ("confirm_finetune_batch_actions",
                                           lambda w, v: _int(w, v, 1, MAX_BATCH_ACTIONS))},
    "budget": {"finetune_iterations": ("finetune_iterations", lambda w, v: _int(w, v, 0, MAX_ITERATIONS)),
               "finetune_batch_actions": ("finetune_batch_actions", lambda w, v: _int(w, v, 1, MAX_BATCH_ACTIONS)),
               "finetune_max_kl": ("finetune_max_kl", lambda w, v: _number(w, v, 0.0, 1.0, low_open=True)),
               "eval_episodes": ("eval_episodes", lambda w, v: _int(w, v, 1, MAX_EPISODES)),
               "report_every": ("report_every", lambda w, v: _int(w, v, 1, MAX_ITERATIONS))},
    "sampler": {"kind": ("sampler", lambda w, v: _text(w, v, SAMPLERS)),
                "n_startup_trials": ("sampler_startup_trials", lambda w, v: _int(w, v, 0, MAX_TRIALS))},
    "pruner": {"kind": ("pruner", lambda w, v: _text(w, v, PRUNERS)),
               "n_startup_trials": ("pruner_startup_trials", lambda w, v: _int(w, v, 0, MAX_TRIALS)),
               "n_warmup_steps": ("pruner_warmup_steps", lambda w, v: _int(w, v, 0, MAX_ITERATIONS)),
               "episodes": ("pruner_episodes", lambda w, v: _int(w, v, 20, MAX_EPISODES))},
    "objectives": {"primary": (None, lambda w, v: _text(w, v, ("success_rate",))),
                   "secondary": ("secondary_objective", lambda w, v: _text(w, v, SECONDARY_OBJECTIVES))},
}


def parse_spec(text: str, where: str = "spec") -> StudySpec:
    """A spec's every independent mistake is listed at once (tables, keys, searched fields,
    the baseline); what needs several fields together (``_check_spec``) comes after."""
    data = parse_toml(text, "--spec", where, SpecError)
    errors: list[UserError] = [SpecError(k, data[k], f"one of the tables {', '.join(sorted(TOP_KEYS))}")
                               for k in sorted(set(data) - TOP_KEYS)]
    errors += [SpecError(t, data[t], f"a table [{t}]") for t in sorted(set(data) & TOP_KEYS)
               if not isinstance(data[t], dict)]
    tables = {t: v for t, v in data.items() if t in TOP_KEYS and isinstance(v, dict)}
    # TOML nests dotted keys: {"magnets": {"cover_m": {...}}}
    flat, twice = flatten(tables.get("space", {}), SpecError, "space.",
                          leaf=lambda v: not isinstance(v, dict) or bool({"low", "high", "choices", "value"} & set(v)))
    errors += twice
    params = []
    for path, raw in flat.items():
        with collected(errors):
            params.append(_param(path, raw))
    space = tuple(params)
    if len(space) == len(flat) and not any(not p.fixed for p in space):
        errors.append(SpecError("space", sorted(flat), "at least one searched field (low/high or choices)"))
    kw: dict[str, Any] = {"space": space, "source": text}
    if "baseline" in tables:
        flat_base, twice = flatten(tables["baseline"], SpecError, "baseline.")
        errors += twice
        searched = set(flat) - {p.path for p in space if p.fixed}  # a field whose [space] entry failed counts
        for k, v in flat_base.items():  # the baseline is a trial: only its searched fields are its own
            if k not in searched:
                errors.append(SpecError(f"baseline.{k}", v, "a field that [space] searches (the baseline is the "
                                                            "study's first trial: a fixed field has its [space] "
                                                            "value, any other its default)"))
        kw["baseline"] = tuple(sorted(flat_base.items()))
    written: dict[str, str] = {}  # attribute -> the key that set it (task.obstacle or task.obstacles)
    for table, keys in _SCHEMA.items():
        for k, v in tables.get(table, {}).items():
            if k not in keys:
                errors.append(SpecError(f"{table}.{k}", v, checks.one_of(k, keys)))
                continue
            attr, check = keys[k]
            if attr in written:  # two spellings of one setting: neither may silently win
                errors.append(SpecError(f"{table}.{k}", v, f"{written[attr]} or {table}.{k}, not both"))
                continue
            with collected(errors):
                value = check(f"{table}.{k}", v)
                if attr:
                    kw[attr], written[attr] = value, f"{table}.{k}"
    raise_all(errors)
    spec = StudySpec(**kw)
    _check_spec(spec, written.get("obstacles", "task.obstacles"), {written[a] for a in
                                                                   ("obstacles", "channel_widths_m") if a in written})
    return spec


def _check_spec(spec: StudySpec, obstacles_at: str = "task.obstacles", task_keys: set[str] = frozenset()) -> None:
    """What needs several fields or a design: obstacles, arena fields, baseline, ranges.

    Every independent mistake is listed at once; the conditions and the ranges, which are
    built from the obstacles and the fixed design, only once those are right."""
    errors: list[UserError] = []
    if not spec.obstacles:
        errors.append(SpecError("task.obstacles", [], "at least one obstacle, e.g. [\"step:0.05\"]"))
    for i, ob in enumerate(spec.obstacles):  # named where the spec wrote it
        with collected(errors, SpecError):
            apply_obstacle(Design(), ob, obstacles_at if obstacles_at == "task.obstacle" else f"{obstacles_at}[{i}]")
    arena = [p.path for p in spec.space if p.path in ARENA_TASK_FIELDS]
    if arena and not spec.search_arena:
        errors += [SpecError(f"space.{path}", "searched", "a mechanism field: the arena is the task ([task] "
                                                         "obstacles, channel_widths_m); to search the arena "
                                                         "itself, set [task] search_arena = true")
                   for path in arena]
    elif arena:  # the design's own arena fields: a task list of the same field would be ignored
        for key, fields in ((obstacles_at, ARENA_TASK_FIELDS[:3]), ("task.channel_widths_m", ARENA_TASK_FIELDS[3:])):
            mine = [f for f in arena if f in fields]
            if key in task_keys and mine:
                value = spec.obstacles if "obstacle" in key else list(spec.channel_widths_m)
                errors.append(SpecError(key, value, f"no list beside [space]'s {', '.join(mine)}: with "
                                                    "search_arena each design's own arena field is its arena"))
    before, fixed_ok = len(errors), True
    try:  # the fixed fields alone must build, or their mistake is named below as theirs
        spec.design({})
    except UserError:
        fixed_ok = False
    if fixed_ok:  # the baseline as its trial builds it, with the spec's fixed fields
        with collected(errors, SpecError, "baseline."):
            spec.design(dict(spec.baseline))
    values = spec.baseline_params() if fixed_ok and len(errors) == before else {}
    for path, value in values.items():
        p = next(q for q in spec.space if q.path == path)
        inside = value in p.choices if p.choices is not None else p.low - 1e-12 <= value <= p.high + 1e-12
        if not inside:
            errors.append(SpecError(f"baseline.{path}", value, "a value inside the searched space (the baseline "
                                                               "is enqueued as the study's first trial); set it "
                                                               "in [baseline]"))
    if spec.confirm_episodes % spec.confirm_finetune_seeds:
        errors.append(SpecError("confirm.episodes", spec.confirm_episodes,
                                f"a multiple of confirm.finetune_seeds ({spec.confirm_finetune_seeds})"))
    if errors:  # the fixed design and its conditions read the obstacles
        raise_all(errors)
    with collected(errors, SpecError, "space."):  # fixed values make a valid design, named as the spec's
        base = spec.design({})
    raise_all(errors)
    spec.conditions(base)  # and every condition builds (obstacle and channel within the design's bounds)
    # Ranges and choices must also fit the bounds that other fields impose (a magnet on the
    # body, a channel wider than a robot): where those fields are searched too, at some
    # corner of theirs (a 28 mm offset fits a 4 mm magnet, not a 6 mm one).
    ends = {p.path: (p.choices if p.choices is not None else (p.low, p.high)) for p in spec.space if not p.fixed}
    for p in spec.space:
        if p.fixed or "min" not in field_info(p.path).metadata:
            continue
        deps = sorted(d for d in range_inputs(p.path) if d in ends and d != p.path)
        corners = [bounds(base.to_dict() | dict(zip(deps, c, strict=True)), p.path)
                   for c in itertools.product(*(ends[d] for d in deps))]
        lo, hi = min(c[0] for c in corners), max(c[1] for c in corners)
        given = (("low", p.low), ("high", p.high)) if p.choices is None else \
            tuple((f"choices[{i}]", v) for i, v in enumerate(p.choices))
        where = "for this design's other fields" + (f" at some end of the searched {', '.join(deps)}" if deps else "")
        errors += [SpecError(f"space.{p.path}.{key}", v, f"within [{lo:g}, {hi:g}] {where}")
                   for key, v in given if not lo - 1e-12 <= v <= hi + 1e-12]
    raise_all(errors)


def task_lines(spec: StudySpec, design: Design, scene: bool = True) -> list[str]:
    """The arenas and physics a study's rates are over, and (``scene``: for a build sheet) which
    arena ``scene.xml`` holds: a builder reading the sheet's Arena table ("step 40 mm") must not
    take a rate over 4-6 cm steps and three channels for that one arena. Episode ``i`` runs in
    condition ``i mod n``."""
    conds = spec.conditions(design)
    where = (f"in one arena: {condition_name(conds[0])} (obstacle in channel width)." if len(conds) == 1 else
             f"episode i in condition i mod {len(conds)} of these {len(conds)}:")
    lines = ["", "## The task behind these rates", "",
             f"The study's rates are over its task: the `{spec.scenario}` start, episodes of up to "
             f"{spec.horizon_s:g} s, {where}"]
    if len(conds) > 1:  # a table: nine conditions on one line do not read
        lines += ["", "| i mod n | arena (obstacle in channel width) |", "| --- | --- |",
                  *(f"| {i} | {condition_name(c)}{' (scene.xml)' if scene and i == 0 else ''} |"
                    for i, c in enumerate(conds)), ""]
    if spec.randomize:
        lines.append("Each episode draws its physics uniformly from: "
                     + ", ".join(f"{name} {lo:g} to {hi:g}" for name, lo, hi in spec.randomize) + ".")
    if scene and len(conds) > 1:
        lines.append(f"`scene.xml` and the Arena table below hold the first condition ({condition_name(conds[0])}); "
                     "the robots, magnets and tether are the same in every condition.")
    return lines


def load_spec(path: str | Path) -> StudySpec:
    return parse_spec(read_text(path, "--spec", SpecError), str(path))
