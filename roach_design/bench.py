"""Benchmarks: throughput targets live here, not in timed tests (shared, noisy machines)."""

from __future__ import annotations

import re
import tempfile
import time
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import optuna
import torch

from policies.networks import GaussianMLPPolicy, PolicySnapshot, RunningNorm
from policies.trpo import TRPO, TRPOConfig
from roach_design.core.design import Design
from roach_design.core.errors import UserError
from roach_design.core.seeding import path_seed
from roach_design.evaluation.evaluate import evaluate
from roach_design.evaluation.stats import paired_difference, wilson_interval
from roach_design.sim.env import ACT_DIM, FRAME_SKIP, ClimbEnv, EnvConfig
from roach_design.sim.obs import OBS_DIM
from roach_design.sim.sampling import Sampler, run_path
from roach_design.sim.scripted import LoneRunner, ScriptedClimber
from roach_design.sim.tasks import env_config_for
from search import study as studies

RATIO_TARGET = 0.8  # env sampling against bare mj_step on the same cores
BATCH_TARGET_S = 3.5  # one TRPO batch on 2 cores


def bench_sim(n_actions: int = TRPOConfig.batch_actions, workers: int = 2, seed: int = 0,
              design: Design | None = None) -> dict[str, Any]:
    """Raw mj_step throughput vs the environment's, policy in the loop, same model and cores."""
    torch.manual_seed(seed)
    actor = PolicySnapshot.from_policy(GaussianMLPPolicy(OBS_DIM, ACT_DIM, TRPOConfig.init_log_std),
                                       RunningNorm(OBS_DIM))
    design = design or Design()
    with Sampler(design, EnvConfig(start="train"), n_workers=workers) as sampler:
        sampler.collect(actor, 200, seed=seed + 99)  # warm up: models built, code paths hot
        t0 = time.perf_counter()
        paths = sampler.collect(actor, n_actions, seed=seed)
        wall = time.perf_counter() - t0
        raw = sampler.raw_throughput(paths)
    actions = sum(p.length for p in paths)
    env_rate = actions * FRAME_SKIP / wall
    return {
        "workers": workers,
        "raw_steps_per_s": raw,
        "env_steps_per_s": env_rate,
        "ratio": env_rate / raw,
        "batch_actions": actions,
        "batch_wall_s": wall,
        "batch_actions_target": n_actions,
        "batch_wall_s_per_batch": wall * n_actions / actions,
        "paths": len(paths),
    }


def bench_trpo(workers: int = 2, seed: int = 0) -> dict[str, Any]:
    """One paper-sized iteration on the environment: where the time goes."""
    torch.set_num_threads(1)
    algo = TRPO(OBS_DIM, ACT_DIM, TRPOConfig(seed=seed))
    with Sampler(Design(), EnvConfig(start="train"), n_workers=workers) as sampler:
        sampler.collect(algo.actor(), 200, seed=seed + 99)  # warm up
        stats = algo.train_iteration(sampler)
    stats.pop("_paths")
    total = stats["sample_s"] + stats["update_s"]
    return {"sample_s": stats["sample_s"], "update_s": stats["update_s"], "update_fraction": stats["update_s"] / total,
            "actions": stats["actions"], "torch_threads": torch.get_num_threads()}


def bench_trial(spec_path: str) -> dict[str, Any]:
    """One real trial of a spec in a throw-away study: where a trial's time goes."""
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    with studies.temporary_runs():
        studies.create("bench", spec_path)
        t = studies.run("bench", 1).trials[0]
        times = t.user_attrs.get("timings_s", {})
    total = times.get("total_s", float("nan"))
    return {**times, "state": t.state.name, "trials_per_hour": 3600.0 / total, "value": t.values}


def bench_scale(spec_path: str, trials: int = 4) -> dict[str, Any]:
    """Trials per hour with one trial process (sampling on both cores) and with two."""
    optuna.logging.set_verbosity(optuna.logging.ERROR)
    out: dict[str, Any] = {"trials": trials}
    with studies.temporary_runs():
        for workers in (1, 2):
            name = f"scale{workers}"
            studies.create(name, spec_path)
            t0 = time.perf_counter()
            st = studies.run(name, trials, workers=workers)
            wall = time.perf_counter() - t0
            done = sum(t.state.is_finished() for t in st.trials)
            out[f"trials_per_hour_{workers}"] = 3600.0 * done / wall
            out[f"wall_s_{workers}"] = wall
    out["ratio"] = out["trials_per_hour_2"] / out["trials_per_hour_1"]
    return out


def bench_pruning(spec_path: str, trials: int = 8, good: float = 0.5) -> dict[str, Any]:
    """The same study with the spec's pruner and with none: trials and good designs per hour."""
    optuna.logging.set_verbosity(optuna.logging.ERROR)
    text = Path(spec_path).read_text()
    out: dict[str, Any] = {"trials": trials, "good_threshold": good}
    with studies.temporary_runs(), tempfile.TemporaryDirectory() as tmp:
        for label, kind in (("on", None), ("off", "none")):
            spec = Path(tmp) / f"{label}.toml"
            spec.write_text(text if kind is None else re.sub(r'(\[pruner\][^\[]*?kind\s*=\s*)"[^"]*"',
                                                             rf'\g<1>"{kind}"', text, flags=re.S))
            studies.create(f"prune-{label}", spec)
            t0 = time.perf_counter()
            st = studies.run(f"prune-{label}", trials)
            hours = (time.perf_counter() - t0) / 3600.0
            done = [t for t in st.trials if t.state == optuna.trial.TrialState.COMPLETE]
            n_good = sum(t.values[0] >= good for t in done)
            out[label] = {"trials_per_hour": trials / hours, "complete": len(done),
                          "pruned": sum(t.state == optuna.trial.TrialState.PRUNED for t in st.trials),
                          "good_designs": n_good, "good_designs_per_hour": n_good / hours}
    out["trials_per_hour_ratio"] = out["on"]["trials_per_hour"] / out["off"]["trials_per_hour"]
    return out


def bench_contacts(episodes: int = 20, seed: int = 0, design: Design | None = None) -> dict[str, Any]:
    """Penetration during the scripted climb: legs into floor and step, shell into shell.

    Every physics step of ``episodes`` full-task episodes (30 s, scripted climber, in this
    process): the deepest leg-arena contact and the deepest shell-shell contact, as
    percentiles over all steps (0 when nothing penetrates), with the success rate.
    """
    design = design or Design()
    env = ClimbEnv(design, env_config_for("full"))
    m = env.model
    legs = np.zeros(m.ngeom, bool)
    legs[[g for g in range(m.ngeom) if "/leg_" in m.geom(g).name]] = True
    arena = np.zeros(m.ngeom, bool)
    arena[[g for g in (env.ix.floor, env.ix.obstacle) if g >= 0]] = True
    shells = np.zeros(m.ngeom, bool)
    shells[[g for g in range(m.ngeom) if m.geom(g).name.endswith("/shell")]] = True
    leg_depth, shell_depth = [], []

    def hook(model: mujoco.MjModel, data: mujoco.MjData) -> None:
        n = data.ncon
        if n == 0:
            leg_depth.append(0.0)
            shell_depth.append(0.0)
            return
        g, dist = data.contact.geom[:n], data.contact.dist[:n]
        leg = (legs[g[:, 0]] & arena[g[:, 1]]) | (legs[g[:, 1]] & arena[g[:, 0]])
        shell = shells[g[:, 0]] & shells[g[:, 1]]
        leg_depth.append(max(0.0, -float(dist[leg].min())) if leg.any() else 0.0)
        shell_depth.append(max(0.0, -float(dist[shell].min())) if shell.any() else 0.0)

    env.physics_hook = hook
    climber = ScriptedClimber()
    successes = 0
    t0 = time.perf_counter()
    for i in range(episodes):
        path = run_path(env, climber, path_seed(seed, i), keep_arrays=False)
        successes += "Success" in path.info.get("states", [])
    wall = time.perf_counter() - t0
    out = {"episodes": episodes, "physics_steps": len(leg_depth), "success_rate": successes / episodes,
           "success_ci95": list(wilson_interval(successes, episodes)), "wall_s": wall}
    for name, values in (("leg_penetration_mm", leg_depth), ("shell_overlap_mm", shell_depth)):
        arr = 1000 * np.asarray(values)
        p50, p99 = np.percentile(arr, [50, 99])
        out[name] = {"p50": float(p50), "p99": float(p99), "max": float(arr.max())}
    return out


PARKED_BACK_XY_M = (-0.9, 0.0)  # the back robot parked 0.9 m behind, out of reach (the rope is shorter)


def premise_configs(horizon_actions: int = 300) -> dict[str, tuple[Any, EnvConfig]]:
    """The two controls of the project's premise: no partner, and a partner with no connections."""
    return {
        "lone_robot": (LoneRunner(), EnvConfig(start="I", back_start_xy_m=PARKED_BACK_XY_M,
                                               horizon_actions=horizon_actions)),
        "pair_without_connections": (ScriptedClimber(), EnvConfig(start="train", connections=False,
                                                                  horizon_actions=horizon_actions)),
    }


def bench_premise(episodes: int = 200, seed: int = 0, design: Design | None = None) -> dict[str, Any]:
    """Success of a lone robot and of the unconnected pair on the 5 cm step (target: at most 5%)."""
    design = design or Design()
    out: dict[str, Any] = {"episodes": episodes, "seed": seed}
    for name, (actor, config) in premise_configs().items():
        with Sampler(design, config, n_workers=2) as sampler:
            paths = sampler.episodes(actor, [path_seed(seed, i) for i in range(episodes)])
        k = sum("Success" in p.info.get("states", []) for p in paths)
        out[name] = {"success_rate": k / episodes, "success_ci95": list(wilson_interval(k, episodes))}
    return out


# The mechanism search behind the default design (README "Scripted climber"): which catalogue
# magnet, placement and tether let the scripted climber climb? Every field a builder chooses.
MECHANISM_SPACE: dict[str, tuple[Any, ...]] = {
    "magnets.diameter_m": (0.004, 0.005, 0.006, 0.008, 0.010, 0.012),
    "magnets.thickness_m": (0.001, 0.002, 0.003),
}
MECHANISM_RANGES: dict[str, tuple[float, float]] = {
    "magnets.cover_m": (0.0, 0.003),
    "magnets.height_m": (-0.003, 0.0165),
    "magnets.lateral_offset_m": (0.0, 0.024),
    "tether.front_anchor_x_m": (-0.04, 0.05),
    "tether.front_anchor_z_m": (0.0, 0.0225),
    "tether.back_anchor_x_m": (-0.04, 0.05),
    "tether.max_tension_n": (0.1, 1.5),
}
# where the search started: the default before it (magnets 10 x 2 mm, 2 mm plates, 12 mm up)
MECHANISM_START = {"magnets.diameter_m": 0.010, "magnets.thickness_m": 0.002, "magnets.cover_m": 0.002,
                   "magnets.height_m": 0.012, "magnets.lateral_offset_m": 0.015, "tether.front_anchor_x_m": 0.03,
                   "tether.front_anchor_z_m": 0.018, "tether.back_anchor_x_m": 0.03, "tether.max_tension_n": 0.5}


def bench_mechanism(trials: int = 114, episodes: int = 16, confirm_episodes: int = 200,
                    seed: int = 0) -> dict[str, Any]:
    """TPE over the mechanism with the scripted climber (screening on seed ``seed``), then the
    best and the search's starting design on ``confirm_episodes`` fresh seeds (``seed + 1``),
    paired: the difference with its 95% interval and McNemar's exact p."""
    optuna.logging.set_verbosity(optuna.logging.WARNING)

    def objective(trial: optuna.Trial) -> float:
        values = {k: trial.suggest_categorical(k, list(v)) for k, v in MECHANISM_SPACE.items()}
        values |= {k: trial.suggest_float(k, lo, hi) for k, (lo, hi) in MECHANISM_RANGES.items()}
        try:
            design = Design().replace(**values)
        except UserError as exc:  # e.g. a magnet that does not fit on the face there
            raise optuna.TrialPruned(str(exc)) from None
        return evaluate(ScriptedClimber(), design, "full", episodes, seed).summary["success_rate"]

    study = optuna.create_study(direction="maximize", sampler=optuna.samplers.TPESampler(seed=1, n_startup_trials=12))
    study.enqueue_trial(MECHANISM_START)
    study.optimize(objective, n_trials=trials)
    best = study.best_trial
    outcomes = {}
    for name, values in (("start", MECHANISM_START), ("best", best.params)):
        result = evaluate(ScriptedClimber(), Design().replace(**values), "full", confirm_episodes, seed + 1)
        outcomes[name] = [("Success" in p.info.get("states", [])) for p in result.paths]
    a, b = outcomes["best"], outcomes["start"]
    paired = paired_difference(a, b)
    return {"trials": trials, "best_trial": best.number, "best_params": best.params, "screening_success": best.value,
            "confirmed_best": sum(a) / confirm_episodes, "confirmed_best_ci95": list(wilson_interval(sum(a), len(a))),
            "confirmed_start": sum(b) / confirm_episodes, "confirmed_start_ci95": list(wilson_interval(sum(b), len(b))),
            "paired_difference": paired["difference"], "paired_ci95": paired["ci95"], "mcnemar_p": paired["mcnemar_p"]}
