"""Evaluation: seeded episodes on both cores, outcomes, success rate, transitions, files.

Episode ``i`` of a run with seed ``K`` always has the start ``path_seed(K, i)``, whatever
the controller or design: common random numbers, so two designs meet the same starts.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path as FsPath
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from roach_design.design import Design, DesignError
from roach_design.env import CONTROL_DT_S, EnvConfig, Outcome
from roach_design.sampling import Actor, Path, Sampler, path_seed

SCENARIO_STARTS = {"full": "train", "I": "I", "II": "II", "III": "III"}
DEFAULT_HORIZON_S = {"full": 30.0, "I": 10.0, "II": 15.0, "III": 15.0}
STATES = [str(s) for s in Outcome]


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95% Wilson score interval: sensible at 0 and n, unlike the normal approximation."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, centre - half), min(1.0, centre + half)


def apply_obstacle(design: Design, obstacle: str | None) -> Design:
    """``step:0.05`` (height in m) or ``slope:30`` (degrees) or ``flat`` onto a design."""
    if not obstacle:
        return design
    kind, _, value = obstacle.partition(":")
    if kind == "flat":
        return design.replace(**{"arena.obstacle": "flat"})
    if kind not in ("step", "slope") or not value:
        raise DesignError("--obstacle", obstacle, "flat, step:HEIGHT_M (e.g. step:0.05) or slope:DEG (e.g. slope:30)")
    try:
        number = float(value)
    except ValueError:
        raise DesignError("--obstacle", obstacle, "a number after the colon") from None
    field_name = "arena.step_height_m" if kind == "step" else "arena.slope_angle_deg"
    return design.replace(**{"arena.obstacle": kind, field_name: number})


def env_config_for(scenario: str, horizon_s: float | None = None,
                   start_xy: tuple[float, float] | None = None) -> EnvConfig:
    if scenario not in SCENARIO_STARTS:
        raise DesignError("--scenario", scenario, f"one of {', '.join(SCENARIO_STARTS)}")
    horizon = DEFAULT_HORIZON_S[scenario] if horizon_s is None else horizon_s
    if not horizon > 0:
        raise DesignError("--horizon", horizon, "a positive number of seconds")
    kw: dict[str, Any] = {"start": SCENARIO_STARTS[scenario], "horizon_actions": max(1, round(horizon / CONTROL_DT_S))}
    if start_xy is not None:
        kw["back_start_xy_m"] = tuple(start_xy)
    return EnvConfig(**kw)


@dataclass
class EvalResult:
    design: Design
    scenario: str
    obstacle: str
    seed: int
    paths: list[Path]
    summary: dict[str, Any] = field(default_factory=dict)


def summarize(paths: list[Path]) -> dict[str, Any]:
    n = len(paths)
    outcomes = Counter(p.info["outcome"] for p in paths)
    successes = outcomes.get(str(Outcome.SUCCESS), 0)
    lo, hi = wilson_interval(successes, n)
    transitions: Counter[tuple[str, str]] = Counter()
    for p in paths:
        states = p.info.get("states", [])
        for a, b in zip(states, states[1:], strict=False):
            transitions[(a, b)] += 1
    leaving: Counter[str] = Counter()
    for (a, _), c in transitions.items():
        leaving[a] += c
    times = [p.time_to_success_s for p in paths if p.time_to_success_s is not None]
    return {
        "episodes": n,
        "successes": successes,
        "success_rate": successes / n if n else 0.0,
        "success_ci95": [lo, hi],
        "outcome_fractions": {s: outcomes.get(s, 0) / n if n else 0.0 for s in STATES},
        "outcome_counts": {s: outcomes.get(s, 0) for s in STATES},
        "transitions": [
            {"from": a, "to": b, "count": c, "probability": c / leaving[a],
             "ci95": list(wilson_interval(c, leaving[a]))}
            for (a, b), c in sorted(transitions.items())
        ],
        "time_to_success_s": {"count": len(times), "mean": float(np.mean(times)) if times else None,
                              "std": float(np.std(times, ddof=1)) if len(times) > 1 else None},
        "terminations": dict(Counter(p.info.get("termination", "") for p in paths)),
    }


def evaluate(actor: Actor, design: Design, scenario: str = "II", episodes: int = 100, seed: int = 0,
             horizon_s: float | None = None, obstacle: str | None = None,
             start_xy: tuple[float, float] | None = None, workers: int = 2,
             sampler: Sampler | None = None) -> EvalResult:
    if episodes < 1:
        raise DesignError("--episodes", episodes, "at least 1")
    design = apply_obstacle(design, obstacle)
    config = env_config_for(scenario, horizon_s, start_xy)
    seeds = [path_seed(seed, i) for i in range(episodes)]
    own = sampler is None
    sampler = sampler or Sampler(design, config, n_workers=workers)
    try:
        paths = sampler.episodes(actor, seeds, design=design, config=config)
    finally:
        if own:
            sampler.close()
    obstacle_name = design.arena.obstacle if design.arena.obstacle == "flat" else (
        f"step:{design.arena.step_height_m:g}" if design.arena.obstacle == "step"
        else f"slope:{design.arena.slope_angle_deg:g}")
    result = EvalResult(design, scenario, obstacle_name, seed, paths)
    result.summary = {"scenario": scenario, "obstacle": obstacle_name, "seed": seed,
                      "horizon_s": config.horizon_actions * CONTROL_DT_S, "design_hash": design.digest(),
                      **summarize(paths)}
    return result


EPISODE_SCHEMA = pa.schema([
    ("episode", pa.int32()), ("seed", pa.uint64()), ("design_hash", pa.string()), ("scenario", pa.string()),
    ("obstacle", pa.string()),
    ("front_x_m", pa.float64()), ("front_y_m", pa.float64()), ("front_yaw_rad", pa.float64()),
    ("back_x_m", pa.float64()), ("back_y_m", pa.float64()), ("back_yaw_rad", pa.float64()),
    ("outcome", pa.string()), ("states", pa.list_(pa.string())), ("time_to_success_s", pa.float64()),
    ("max_abs_roll_rad", pa.float64()), ("max_abs_pitch_rad", pa.float64()), ("termination", pa.string()),
    ("actions", pa.int32()), ("return", pa.float64()),
])


def episodes_table(result: EvalResult) -> pa.Table:
    rows: dict[str, list] = {f.name: [] for f in EPISODE_SCHEMA}
    for i, p in enumerate(result.paths):
        values = {"episode": i, "seed": p.seed, "design_hash": result.design.digest(), "scenario": result.scenario,
                  "obstacle": result.obstacle, **p.initial_state, "outcome": p.info["outcome"],
                  "states": p.info.get("states", []), "time_to_success_s": p.time_to_success_s,
                  "max_abs_roll_rad": p.max_abs_roll_rad, "max_abs_pitch_rad": p.max_abs_pitch_rad,
                  "termination": p.info.get("termination", ""), "actions": p.length,
                  "return": float(p.rewards.sum())}
        for k in rows:
            rows[k].append(values[k])
    return pa.table(rows, schema=EPISODE_SCHEMA)


def write_result(result: EvalResult, out_dir: str | FsPath) -> dict[str, FsPath]:
    out = FsPath(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    episodes_path, summary_path = out / "episodes.parquet", out / "summary.json"
    tmp = episodes_path.with_suffix(".parquet.tmp")
    pq.write_table(episodes_table(result), tmp)
    tmp.replace(episodes_path)  # atomic: never a half-written file
    summary_path.write_text(json.dumps(result.summary, indent=2) + "\n")
    return {"episodes": episodes_path, "summary": summary_path}
