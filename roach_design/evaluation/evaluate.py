"""Evaluation: seeded episodes on both cores, outcomes, success rate, transitions, files.

Episode ``i`` of a run with seed ``K`` always has the start ``path_seed(K, i)``, whatever
the controller or design: common random numbers, so two designs meet the same starts.
"""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass, field, replace
from pathlib import Path as FsPath
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from roach_design.core.design import Design
from roach_design.core.errors import OptionError
from roach_design.core.limits import SAMPLING_WORKERS
from roach_design.core.machine import machine
from roach_design.core.seeding import path_seed
from roach_design.core.task import apply_obstacle, condition_name, obstacle_name
from roach_design.evaluation import plots
from roach_design.evaluation.stats import clustered_wilson_interval, paired_difference, wilson_interval
from roach_design.sim.env import ABSORBING, CONTROL_DT_S, Outcome, check_start
from roach_design.sim.sampling import Actor, Path, Sampler
from roach_design.sim.tasks import env_config_for

STATES = [str(s) for s in Outcome]
DEFAULT_EPISODES = 100
DEFAULT_SEED = 0


@dataclass
class EvalResult:
    design: Design
    scenario: str
    obstacle: str
    seed: int
    paths: list[Path]
    summary: dict[str, Any] = field(default_factory=dict)


def goal_state(scenario: str) -> str:
    """Primitive I's goal is alignment, the others' the top. The paper counts primitive I done when
    its magnets are active, and they switch on exactly at r_align's condition (back robot behind,
    faces within 3 cm); ours are physical and pull from further, so either counts (``Outcome.ALIGNED``)."""
    return str(Outcome.ALIGNED) if scenario == "I" else str(Outcome.SUCCESS)


def _reached(path: Path, goal: str) -> bool:
    return goal in path.info.get("states", [path.info["outcome"]])


def reached(result: EvalResult) -> list[bool]:
    """Per episode, in seed order: did it reach the scenario's goal (what paired comparisons pair)."""
    goal = goal_state(result.scenario)
    return [_reached(p, goal) for p in result.paths]


def paired(a: EvalResult | list[EvalResult], b: EvalResult | list[EvalResult]) -> dict[str, Any]:
    """Two evaluations on the same seeded episodes: each success rate with its Wilson interval,
    and a - b paired per episode (its 95% interval, McNemar's exact p, the discordant counts).

    Lists pool runs on several seeds (``a[k]`` beside ``b[k]``): their episodes are distinct
    (``path_seed(seed, i)``), so a pooled comparison is one paired test over all of them.
    """
    a_runs, b_runs = (a if isinstance(a, list) else [a]), (b if isinstance(b, list) else [b])
    if not a_runs or len(a_runs) != len(b_runs):
        raise ValueError("a paired comparison needs the same number of runs on both sides")
    for x, y in zip(a_runs, b_runs, strict=True):
        if (x.scenario, x.seed, len(x.paths)) != (y.scenario, y.seed, len(y.paths)):
            raise ValueError("a paired comparison needs the same scenario, seed and episodes on both sides")
    ra = [r for x in a_runs for r in reached(x)]
    rb = [r for y in b_runs for r in reached(y)]
    diff = paired_difference(ra, rb)
    n = len(ra)
    return {"a_success": sum(ra) / n, "a_ci95": list(wilson_interval(sum(ra), n)),
            "b_success": sum(rb) / n, "b_ci95": list(wilson_interval(sum(rb), n)),
            "difference": diff["difference"], "paired_ci95": diff["ci95"], "mcnemar_p": diff["mcnemar_p"],
            "a_only": diff["a_only"], "b_only": diff["b_only"], "episodes": n}


def sweep_line(label: str, res: EvalResult, ref: EvalResult | None = None) -> str:
    """One variant of a sweep on the same episodes: its success with the Wilson interval, its
    outcomes, and (given the reference run) the paired difference and McNemar's p."""
    s = res.summary
    lo, hi = s["success_ci95"]
    line = f"{label}: {s['success_rate']:.1%} [{lo:.1%}, {hi:.1%}] " + str(
        {k: round(v, 3) for k, v in s["outcome_fractions"].items() if v})
    if ref is not None:
        p = paired(res, ref)
        line += (f"; minus reference {100 * p['difference']:+.1f} [{100 * p['paired_ci95'][0]:+.1f}, "
                 f"{100 * p['paired_ci95'][1]:+.1f}], p = {p['mcnemar_p']:.2g}")
    return line


def summarize(paths: list[Path], scenario: str = "full") -> dict[str, Any]:
    n = len(paths)
    outcomes = Counter(p.info["outcome"] for p in paths)
    goal = goal_state(scenario)
    successes = sum(_reached(p, goal) for p in paths)
    lo, hi = wilson_interval(successes, n)
    sequences = [p.info.get("states", []) for p in paths]
    moves = [Counter(zip(states, states[1:], strict=False)) for states in sequences]  # per episode
    exits = [Counter(states[:-1]) for states in sequences]  # per episode: every state but the last is left
    transitions: Counter[tuple[str, str]] = Counter()
    leaving: Counter[str] = Counter()
    for m, e in zip(moves, exits, strict=True):
        transitions.update(m)
        leaving.update(e)

    def ci95(a: str, b: str) -> list[float]:
        # an episode can leave a state more than once: its exits are one cluster
        return list(clustered_wilson_interval([m[(a, b)] for m in moves], [e[a] for e in exits]))

    times = [p.time_to_success_s for p in paths if p.time_to_success_s is not None]
    return {
        "episodes": n,
        "goal": goal,
        "successes": successes,
        "success_rate": successes / n if n else 0.0,
        "success_ci95": [lo, hi],
        "outcome_fractions": {s: outcomes.get(s, 0) / n if n else 0.0 for s in STATES},
        "outcome_counts": {s: outcomes.get(s, 0) for s in STATES},
        # episodes that ended in a state that is not absorbing (at their horizon, or stopped as
        # numerically unstable: see "terminations"): they made no exit from it, so the
        # transition probabilities below leave them out
        "unresolved": sum(c for s, c in outcomes.items() if s not in {str(a) for a in ABSORBING}),
        "transitions": [
            {"from": a, "to": b, "count": c, "probability": c / leaving[a], "ci95": ci95(a, b)}
            for (a, b), c in sorted(transitions.items())
        ],
        "time_to_success_s": {"count": len(times), "mean": float(np.mean(times)) if times else None,
                              "std": float(np.std(times, ddof=1)) if len(times) > 1 else None},
        "terminations": dict(Counter(p.info.get("termination", "") for p in paths)),
    }


def evaluate(actor: Actor, design: Design, scenario: str = "II", episodes: int = DEFAULT_EPISODES,
             seed: int = DEFAULT_SEED, horizon_s: float | None = None, start_xy: tuple[float, float] | None = None,
             workers: int = SAMPLING_WORKERS, sampler: Sampler | None = None,
             conditions: list[Design] | None = None,
             randomize: tuple[tuple[str, float, float], ...] = ()) -> EvalResult:
    """Episode ``i`` starts from ``path_seed(seed, i)``; the obstacle is the design's own.

    ``conditions``: the design in several arenas; episode ``i`` runs in condition
    ``i % len(conditions)``, so every design meets the same conditions on the same seeds.
    """
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise OptionError("--episodes", episodes, "an integer of at least 1")
    config = env_config_for(scenario, horizon_s, start_xy)
    if randomize:
        config = replace(config, randomize=randomize)
    check_start(design, config)
    seeds = [path_seed(seed, i) for i in range(episodes)]
    own = sampler is None
    sampler = sampler or Sampler(design, config, n_workers=workers)
    try:
        conds = conditions or [design]
        paths: list[Path] = [None] * len(seeds)  # type: ignore[list-item]
        for c, cond in enumerate(conds):
            idx = list(range(c, len(seeds), len(conds)))
            for i, p in zip(idx, sampler.episodes(actor, [seeds[i] for i in idx], design=cond, config=config),
                            strict=True):
                paths[i] = p
    finally:
        if own:
            sampler.close()
    conds = conditions or [design]
    name = obstacle_name(design) if len(conds) == 1 else ", ".join(map(condition_name, conds))
    result = EvalResult(design, scenario, name, seed, paths)
    result.summary = {"scenario": scenario, "obstacle": name, "seed": seed,
                      "horizon_s": config.horizon_actions * CONTROL_DT_S, "design_hash": design.digest(),
                      **summarize(paths, scenario)}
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
    summary_path.write_text(json.dumps({**result.summary, "machine": machine()}, indent=2) + "\n")
    diagram = plots.transition_diagram(result.summary, out / "transitions.png")
    times = [p.time_to_success_s for p in result.paths if p.time_to_success_s is not None]
    hist = plots.time_to_success_histogram(times, out / "time_to_success.png")
    return {"episodes": episodes_path, "summary": summary_path, "transitions": diagram, "time_to_success": hist}


# --- the paper's Table 4.1 ----------------------------------------------------------------
TABLE_OBSTACLES = ["slope:20", "slope:30", "slope:40", "slope:50", "step:0.03", "step:0.04", "step:0.05", "step:0.06"]
# Rows as the paper's; its "Start" (two robots aligned in front of the obstacle) is the
# state this package calls "Aligned" (primitive II's start).
TABLE_ROWS = [("Aligned", "Flip Over"), ("Aligned", "Lateral"), ("Aligned", "Pitched Up"), ("Aligned", "Success"),
              ("Pitched Up", "Aligned"), ("Pitched Up", "Flip Over"), ("Pitched Up", "Lateral"),
              ("Pitched Up", "Success")]
PAPER_TABLE = {  # Table 4.1, columns in TABLE_OBSTACLES order; None where the paper has "-"
    ("Aligned", "Flip Over"): [None, None, None, 0.007, None, 0.022, 0.032, 0.0585],
    # the paper prints 1 for the 4 cm step, whose column then sums to 2 (0.022 + 0.978 already
    # make 1): a typo, kept as printed and marked in the table (PAPER_TYPOS)
    ("Aligned", "Lateral"): [0.014, 0.029, 0.023, 0.034, 0.0045, 1, 0.016, None],
    ("Aligned", "Pitched Up"): [None, 0.971, 0.977, 0.959, 0.9955, 0.978, 0.952, 0.9415],
    ("Aligned", "Success"): [0.986, None, None, None, None, None, None, None],
    ("Pitched Up", "Aligned"): [None, 0.0193, 0.066, 0.2831, 0.0571, 0.124, 0.0463, 0.0098],
    ("Pitched Up", "Flip Over"): [None, 0.0482, 0.211, 0.1456, 0.0056, 0.044, 0.399, 0.5759],
    ("Pitched Up", "Lateral"): [None, 0.0675, 0.283, 0.2063, 0.0123, 0.072, 0.0347, 0.0443],
    ("Pitched Up", "Success"): [None, 0.865, 0.44, 0.365, 0.925, 0.76, 0.52, 0.37],
}
PAPER_TYPOS = {(("Aligned", "Lateral"), "step:0.04")}


# A row of Table 4.1 is the chance of each way out of a state, counted over the exits the
# episodes make, so an episode still pitched up at its horizon has made no exit and drops out
# of the count. At primitive II's 15 s that left out 40 of 100 episodes on the 6 cm step (the
# shipped policy, seed 0), and they were not like the rest: given longer, many of them climb
# (Pitched Up -> Success 0.261 at 15 s, 0.349 at 30 s, 0.395 at 60 s). The table gives each
# episode up to 60 s and says, for every obstacle, how many are still unresolved at the end.
TABLE_HORIZON_S = 60.0
UNRESOLVED = ("(horizon)", "unresolved")  # the table's last row: episodes that ended in no absorbing state


def evaluate_table(actor: Actor, design: Design, episodes: int, seed: int, out_dir: str | FsPath,
                   workers: int = SAMPLING_WORKERS, horizon_s: float = TABLE_HORIZON_S) -> dict[str, Any]:
    """Primitive II+III on the paper's eight obstacles; Markdown and CSV beside the paper."""
    out = FsPath(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summaries = {}
    base = design.replace(**{"arena.slope_height_m": 0.05})  # the paper's slopes are 5 cm tall
    with Sampler(base, env_config_for("II", horizon_s), n_workers=workers) as sampler:
        for obstacle in TABLE_OBSTACLES:
            res = evaluate(actor, apply_obstacle(base, obstacle), "II", episodes, seed, horizon_s, sampler=sampler)
            summaries[obstacle] = res.summary
            plots.transition_diagram(res.summary, out / f"transitions_{obstacle.replace(':', '_')}.png")
    header = "| From | To | " + " | ".join(TABLE_OBSTACLES) + " |"
    md = ["# Transition probabilities (ours [95% CI] / paper's Table 4.1)", "",
          f"{episodes} episodes per obstacle from primitive II's start, up to {horizon_s:g} s each, seed {seed}. "
          "The paper's 'Start' is our 'Aligned'. The last row counts the episodes still in a state that is "
          "not absorbing at the horizon: they made no exit, so the rows above leave them out. The intervals are "
          "Wilson's at the effective number of exits: an episode that leaves a state several times is one "
          "cluster (design effect, never below 1).", "", header,
          "|" + " --- |" * (len(TABLE_OBSTACLES) + 2)]
    csv = ["from,to,obstacle,probability,ci_low,ci_high,count,paper"]
    for row in TABLE_ROWS:
        cells = []
        for j, obstacle in enumerate(TABLE_OBSTACLES):
            t = next((t for t in summaries[obstacle]["transitions"] if (t["from"], t["to"]) == row), None)
            paper = PAPER_TABLE[row][j]
            ours = f"{t['probability']:.3f} [{t['ci95'][0]:.2f}, {t['ci95'][1]:.2f}]" if t else "-"
            mark = " (sic: the paper's column sums to 2)" if (row, obstacle) in PAPER_TYPOS else ""
            cells.append(f"{ours} / {paper if paper is not None else '-'}{mark}")
            csv.append(",".join(str(v) for v in (row[0], row[1], obstacle,
                                                  t["probability"] if t else "", t["ci95"][0] if t else "",
                                                  t["ci95"][1] if t else "", t["count"] if t else 0,
                                                  "" if paper is None else paper)))
        md.append(f"| {row[0]} | {row[1]} | " + " | ".join(cells) + " |")
    cells = []
    for obstacle in TABLE_OBSTACLES:
        left, n = summaries[obstacle]["unresolved"], summaries[obstacle]["episodes"]
        lo, hi = wilson_interval(left, n)
        cells.append(f"{left} of {n}")
        csv.append(",".join(str(v) for v in (*UNRESOLVED, obstacle, left / n, lo, hi, left, "")))
    md.append(f"| {UNRESOLVED[0]} | {UNRESOLVED[1]} | " + " | ".join(cells) + " |")
    (out / "table.md").write_text("\n".join(md) + "\n")
    (out / "table.csv").write_text("\n".join(csv) + "\n")
    (out / "table.json").write_text(json.dumps(summaries, indent=1) + "\n")
    return summaries


def primitive_i_map(actor: Actor, design: Design, episodes: int, seed: int, out_dir: str | FsPath,
                    workers: int = SAMPLING_WORKERS,
                    positions: list[tuple[float, float]] | None = None) -> list[dict[str, float]]:
    """Figure 4.2: P(aligned within 10 s, ``goal_state("I")``) for back-robot starts around the front robot."""
    positions = positions or [(x, y) for x in (-0.15, -0.2, -0.3, -0.4) for y in (-0.05, 0.0, 0.05)]
    points = []
    with Sampler(design, env_config_for("I"), n_workers=workers) as sampler:
        for x2, y2 in positions:
            res = evaluate(actor, design, "I", episodes, seed, start_xy=(x2, y2), sampler=sampler)
            lo, hi = res.summary["success_ci95"]
            points.append({"x2": x2, "y2": y2, "success_rate": res.summary["success_rate"], "ci_low": lo,
                           "ci_high": hi, "episodes": episodes})
    out = FsPath(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    plots.success_map(points, out / "primitive_I_map.png")
    (out / "primitive_I_map.json").write_text(json.dumps(points, indent=1) + "\n")
    return points
