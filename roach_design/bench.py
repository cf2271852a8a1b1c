"""Benchmarks: throughput targets live here, not in timed tests (shared, noisy machines)."""

from __future__ import annotations

import math
import re
import tempfile
import time
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import optuna
import torch

from policies import checkpoint
from policies.checkpoint import load_actor, weights_digest
from policies.finetune import FineTuneTask, fine_tune
from policies.networks import GaussianMLPPolicy, PolicySnapshot, RunningNorm
from policies.trpo import TRPO, LocalSampler, TRPOConfig
from roach_design.core.design import Design, read_toml
from roach_design.core.errors import OptionError, SpecError, UserError, collected, raise_all
from roach_design.core.limits import SAMPLING_WORKERS
from roach_design.core.seeding import path_seed
from roach_design.core.task import condition_name
from roach_design.evaluation.evaluate import evaluate, paired, reached
from roach_design.evaluation.stats import mean_over_draws, paired_difference, se_of, verdict, wilson_interval
from roach_design.sim.env import ACT_DIM, FRAME_SKIP, ClimbEnv, EnvConfig
from roach_design.sim.obs import OBS_DIM
from roach_design.sim.sampling import Actor, Sampler, run_path
from roach_design.sim.scripted import LoneRunner, ScriptedClimber
from roach_design.sim.tasks import env_config_for
from search import study as studies
from search.spec import StudySpec, load_spec
from search.store import ResultStore

RATIO_TARGET = 0.8  # env sampling against bare mj_step on the same cores
BATCH_TARGET_S = 3.5  # one TRPO batch on 2 cores


def bench_sim(n_actions: int = TRPOConfig.batch_actions, workers: int = SAMPLING_WORKERS, seed: int = 0,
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


def bench_trpo(workers: int = SAMPLING_WORKERS, seed: int = 0) -> dict[str, Any]:
    """One paper-sized iteration on the environment: where the time goes."""
    torch.set_num_threads(1)
    algo = checkpoint.robot_trpo(TRPOConfig(seed=seed))
    with Sampler(Design(), EnvConfig(start="train"), n_workers=workers) as sampler:
        sampler.collect(algo.actor(), 200, seed=seed + 99)  # warm up
        stats = algo.train_iteration(sampler)
    stats.pop("_paths")
    total = stats["sample_s"] + stats["update_s"]
    return {"sample_s": stats["sample_s"], "update_s": stats["update_s"], "update_fraction": stats["update_s"] / total,
            "actions": stats["actions"], "torch_threads": torch.get_num_threads()}


class _GymEnv:
    """A Gymnasium env as LocalSampler wants it: float32 observations, actions in [-1, 1]."""

    def __init__(self, env_id: str) -> None:
        import gymnasium as gym

        self.env = gym.make(env_id)
        self.obs_dim = self.env.observation_space.shape[0]
        self.act_dim = self.env.action_space.shape[0]
        self.high = np.asarray(self.env.action_space.high, np.float32)

    def reset(self, seed: int | None = None) -> tuple[np.ndarray, dict]:
        obs, info = self.env.reset(seed=None if seed is None else seed % 2**31)
        return np.asarray(obs, np.float32), info

    def step(self, a: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        obs, r, term, trunc, info = self.env.step(np.clip(a, -1, 1) * self.high)
        return np.asarray(obs, np.float32), float(r), bool(term), bool(trunc), info


def _gym_return(act: Any, env: _GymEnv, episodes: int, seed: int) -> float:
    total = []
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + 10_000 + k)
        ret, done = 0.0, False
        while not done:
            obs, r, term, trunc, _ = env.step(act(obs))
            ret += r
            done = term or trunc
        total.append(ret)
    return float(np.mean(total))


def bench_trpo_gym(env_id: str = "InvertedDoublePendulum-v5", steps: int = 100_000, seeds: int = 3,
                   eval_episodes: int = 10) -> dict[str, Any]:
    """This project's TRPO beside sb3-contrib's on a public task, same budget and settings:
    batch 2048, discount 0.99, GAE lambda 0.95, KL 0.01, 15 CG steps, a 64-64 network, a
    critic fitted 10 epochs of minibatches of 128 (sb3-contrib's defaults), and raw
    observations, as sb3-contrib sees them (no VecNormalize). Mean return of the
    deterministic policy over ``eval_episodes`` after ``steps`` steps, and wall time. Ours
    also runs once more with its running observation normaliser (``ours_norm_*``, the
    project's default on the robots), which on this task is what costs it."""
    from sb3_contrib import TRPO as PeerTRPO


    torch.set_num_threads(1)
    cfg = dict(batch_actions=2048, discount=0.99, gae_lambda=0.95, max_kl=0.01, cg_iters=15, cg_damping=0.1,
               value_lr=1e-3, value_epochs=10, value_minibatch=128, init_log_std=0.0, fisher_subsample=1)
    def ours(seed: int, normalise: bool) -> tuple[float, float, int]:
        env = _GymEnv(env_id)
        algo = TRPO(env.obs_dim, env.act_dim, TRPOConfig(seed=seed, **cfg))
        algo.critic_trained = True  # sb3-contrib starts from an unfitted critic too: the same start
        algo.norm_frozen = not normalise  # frozen at its start: the identity, clipped at +-10 (RunningNorm.clip)
        sampler, t0, actions = LocalSampler(env), time.perf_counter(), 0
        # the budget in actions taken, as sb3-contrib counts it: a batch of whole paths holds at
        # least batch_actions, so counting iterations gave this TRPO about 9% more samples
        while actions < steps:
            stats = algo.train_iteration(sampler)
            stats.pop("_paths")
            actions += int(stats["actions"])
        seconds = time.perf_counter() - t0
        return _gym_return(algo.actor(deterministic=True).act, env, eval_episodes, seed), seconds, actions

    rows = []
    for seed in range(seeds):
        ours_return, ours_s, ours_actions = ours(seed, normalise=False)
        ours_norm_return, ours_norm_s, _ = ours(seed, normalise=True)
        peer_env = _GymEnv(env_id)
        model = PeerTRPO("MlpPolicy", peer_env.env, n_steps=2048, gamma=0.99, gae_lambda=0.95, target_kl=0.01,
                         cg_max_steps=15, cg_damping=0.1, n_critic_updates=10, batch_size=128, learning_rate=1e-3,
                         seed=seed, device="cpu", verbose=0)
        t0 = time.perf_counter()
        model.learn(total_timesteps=steps)
        peer_s = time.perf_counter() - t0
        def peer_act(o: np.ndarray, m: Any = model, high: np.ndarray = peer_env.high) -> np.ndarray:
            return m.predict(o, deterministic=True)[0] / high

        peer = _gym_return(peer_act, peer_env, eval_episodes, seed)
        rows.append({"seed": seed, "ours_return": ours_return, "ours_s": ours_s, "ours_norm_return": ours_norm_return,
                     "ours_norm_s": ours_norm_s, "peer_return": peer, "peer_s": peer_s,
                     "ours_actions": ours_actions, "peer_actions": int(model.num_timesteps)})
    mean = {k: float(np.mean([r[k] for r in rows])) for k in rows[0] if k != "seed"}
    return {"env": env_id, "steps": steps, "seeds": rows, **mean,
            "return_ratio": mean["ours_return"] / mean["peer_return"] if mean["peer_return"] else None,
            "time_ratio": mean["ours_s"] / mean["peer_s"]}


def bench_trial(spec_path: str) -> dict[str, Any]:
    """One real trial of a spec in a throw-away study, then the confirmation of one design:
    where a trial's time goes, and confirmed designs per hour."""
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    with studies.temporary_runs():
        studies.create("bench", spec_path)
        t = studies.run("bench", 1).trials[0]  # the baseline, screened
        times = t.user_attrs.get("timings_s", {})
        t0 = time.perf_counter()
        studies.confirm("bench")  # the baseline alone: one design's confirmation
        confirm_s = time.perf_counter() - t0
    total = times.get("total_s", float("nan"))
    return {**times, "state": t.state.name, "trials_per_hour": 3600.0 / total, "value": t.values,
            "confirm_s": confirm_s, "confirmed_designs_per_hour": 3600.0 / confirm_s}


def load_panel(path: str | Path) -> list[tuple[str, Design]]:
    """``studies/panel.toml``: named designs, each a set of flat design fields over the defaults."""

    data = read_toml(path, "--panel", SpecError)
    rows = data.get("design")
    if not isinstance(rows, list) or not rows:
        raise SpecError("--panel", str(path), "a file of [[design]] tables, each with a name")
    out, errors, seen = [], [], {}
    for i, row in enumerate(rows):  # every design's mistakes at once
        if not isinstance(row, dict) or not isinstance(row.get("name"), str):
            errors.append(SpecError(f"design[{i}].name", row, "a name for every design"))
            continue
        if row["name"] in seen:  # runs pair and pool their designs by name
            errors.append(SpecError(f"design[{i}].name", row["name"], "a name no other design of the panel has "
                                                                      f"(design[{seen[row['name']]}] has it)"))
            continue
        seen[row["name"]] = i
        fields = {k: v for k, v in row.items() if k != "name"}
        with collected(errors, SpecError, f"design[{i}]."):
            out.append((row["name"], Design().replace(**fields)))
    raise_all(errors)
    return out


def bench_finetune(panel: str | Path, policy: str | Path, episodes: int = 200, seed: int = 0,
                   workers: int = SAMPLING_WORKERS, task: FineTuneTask | None = None,
                   spec: str | Path | None = None) -> dict[str, Any]:
    """Zero-shot vs fine-tuned (a trial's fine-tune, ``FineTuneTask()``, unless ``task`` says
    otherwise) on each panel design, paired on the same episodes: the difference, its interval,
    McNemar's p, and the seconds per fine-tune. A fine-tune is one draw of its seed
    (``task.seed``): another seed is another measurement of the same fine-tune.

    With ``spec`` (a study spec's path) each design meets that study's task as its trials do:
    its arena conditions (episode ``i`` in condition ``i mod n``) and its physics drawn per
    episode, in the fine-tune and both evaluations; ``task`` defaults to the spec's fine-tune
    (``finetune_task()``). A panel design that differs from an earlier one only
    in fields the task sets is that design under this task: run once, named in ``same_as``."""

    study = load_spec(spec) if spec is not None else None
    if task is None:  # the trials' own fine-tune, never a plain one on the spec's conditions
        task = study.finetune_task() if study else FineTuneTask()
    rows, same_as, runs, errors = [], {}, {}, []
    for name, design in load_panel(panel):
        with collected(errors, SpecError):  # every design's mistakes before any fine-tune
            conditions = panel_conditions(study, name, design) if study else [design]
            if (key := tuple(conditions)) in runs:
                same_as[name] = runs[key]
                continue
            runs[key] = name
            rows.append({"design": name, "conditions": conditions})
    raise_all(errors)
    with tempfile.TemporaryDirectory() as tmp:
        for row in rows:
            name, conditions = row["design"], row.pop("conditions")
            design, kw = conditions[0], {"conditions": conditions, "randomize": task.randomize}
            with Sampler(design, task.env_config(), n_workers=workers, conditions=conditions) as sampler:
                zero = evaluate(load_actor(policy), design, task.scenario, episodes, seed, task.horizon_s,
                                sampler=sampler, **kw)
                t0 = time.perf_counter()
                fine_tune(policy, design, task, Path(tmp) / name, sampler=sampler)
                ft_s = time.perf_counter() - t0
                tuned = evaluate(load_actor(Path(tmp) / name), design, task.scenario, episodes, seed, task.horizon_s,
                                 sampler=sampler, **kw)
            c = paired(tuned, zero)
            row.update({"zero_shot": c["b_success"], "fine_tuned": c["a_success"],
                        "difference": c["difference"], "ci95": c["paired_ci95"], "mcnemar_p": c["mcnemar_p"],
                        "finetune_s": ft_s,
                        # per episode in seed order, so two runs can be paired (compare_panels)
                        "zero_shot_outcomes": _bits(reached(zero)), "fine_tuned_outcomes": _bits(reached(tuned))})
    mean = panel_mean(rows)
    worse = [r["design"] for r in rows if verdict(r["ci95"], r["mcnemar_p"]) == "worse"]  # interval and McNemar
    out = {"policy": str(policy), "policy_weights_sha256": weights_digest(policy), "episodes": episodes,
           "seed": seed, "finetune": task.__dict__, "designs": rows,
           "mean_difference": mean["difference"], "mean_ci95": mean["ci95"], "mean_mcnemar_p": mean["mcnemar_p"],
           "significantly_worse": worse, "max_finetune_s": max(r["finetune_s"] for r in rows),
           "same_as": same_as}  # designs not run again: the same model as an earlier one (under the task)
    if study is not None:  # absent without one, so runs from before it pair and pool with later plain runs
        out["spec"] = str(spec)
        out["task"] = {"fixed": study.fixed,
                       "conditions": [condition_name(c) for c in study.conditions(study.design({}))],
                       "same_as": same_as}
    return out


def panel_conditions(spec: StudySpec, name: str, design: Design) -> list[Design]:
    """A panel design as the spec's trials would meet it: its fixed fields, in its arena conditions.

    A design that sets a field the spec fixes to another value is not one the study can
    reach, so it is refused by name rather than silently changed."""
    have = design.to_dict()
    errors = [SpecError(f"{name}: {path}", have[path], f"the value the spec fixes ({value!r}): every trial has it")
              for path, value in spec.fixed.items() if have[path] != value]
    raise_all(errors)
    return spec.conditions(design)


def panel_mean(rows: list[dict[str, Any]], a: str = "fine_tuned_outcomes",
               b: str = "zero_shot_outcomes") -> dict[str, Any]:
    """The panel's mean difference, ``a`` minus ``b``, with its paired interval and McNemar's p.

    Every design has the same episodes, so the pooled difference is the mean of the designs'
    differences, and its designs' episodes are distinct starts, so the pooled test is one paired
    test. The interval is over episodes, for these fine-tunes: another fine-tune seed is another
    draw, whose spread this interval does not hold."""
    pooled_a = [c == "1" for r in rows for c in r[a]]
    pooled_b = [c == "1" for r in rows for c in r[b]]
    return paired_difference(pooled_a, pooled_b)


def _bits(outcomes: list[bool]) -> str:
    return "".join("1" if o else "0" for o in outcomes)


PAIRED_KEYS = ("episodes", "seed", "task")  # what two panel runs share to pair episode by episode (and the policy)


def _check_same_policy(first: dict[str, Any], run: dict[str, Any], first_name: str, name: str, why: str) -> None:
    """The same policy: the same weights where both runs name theirs (a copy of a policy at another
    path is that policy), else the same path (runs from before the digest was written)."""
    digest = "policy_weights_sha256"
    key = digest if first.get(digest) and run.get(digest) else "policy"
    if run.get(key) != first.get(key):
        raise OptionError(f"{name}: {key}", run.get(key), f"the same as {first_name}'s ({first.get(key)!r}): {why}")


def compare_panels(a: dict[str, Any], b: dict[str, Any], a_name: str = "A", b_name: str = "B") -> dict[str, Any]:
    """Two ``bench finetune`` runs on the same episodes (another fine-tune seed, KL or budget):
    B's fine-tuned minus A's, paired per episode for each design, and pooled over the panel (its
    designs' episodes are distinct starts, so the pooled McNemar test is one paired test).

    The runs' zero-shot outcomes must agree episode by episode: that is what shows the episodes
    are the same ones, so a policy or panel that changed between the runs is refused."""
    why = "only runs on the same episodes pair"
    for key in PAIRED_KEYS:
        if a.get(key) != b.get(key):
            raise OptionError(f"{b_name}: {key}", b.get(key), f"the same as {a_name}'s ({a.get(key)!r}): {why}")
    _check_same_policy(a, b, a_name, b_name, why)
    designs = {}
    for name, run in ((a_name, a), (b_name, b)):
        rows = run.get("designs") or []
        for r in rows:
            if missing := [k for k in ("zero_shot_outcomes", "fine_tuned_outcomes") if k not in r]:
                raise OptionError(f"{name}: designs.{r.get('design')}: {', '.join(missing)}", "missing",
                                  "per-episode outcomes, which 'roach-design bench finetune --json' writes "
                                  "since 2026-12-21: run it again")
        designs[name] = {r["design"]: r for r in rows}
    if list(designs[a_name]) != list(designs[b_name]):
        raise OptionError(f"{b_name}: designs", list(designs[b_name]), f"the same panel as {a_name}'s "
                          f"({list(designs[a_name])})")
    rows, pooled = [], []
    for design, ra in designs[a_name].items():
        rb = designs[b_name][design]
        if ra["zero_shot_outcomes"] != rb["zero_shot_outcomes"]:
            raise OptionError(f"{b_name}: designs.{design}.zero_shot_outcomes", "differs episode by episode",
                              f"the same as {a_name}'s: the zero-shot policy met other episodes")
        fa = [c == "1" for c in ra["fine_tuned_outcomes"]]
        fb = [c == "1" for c in rb["fine_tuned_outcomes"]]
        d = paired_difference(fb, fa)
        rows.append({"design": design, "a_fine_tuned": sum(fa) / len(fa), "b_fine_tuned": sum(fb) / len(fb),
                     "difference": d["difference"], "ci95": d["ci95"], "mcnemar_p": d["mcnemar_p"]})
        pooled.append({"a": ra["fine_tuned_outcomes"], "b": rb["fine_tuned_outcomes"]})
    mean = panel_mean(pooled, "b", "a")
    return {"a": {"finetune": a.get("finetune"), "mean_difference": a.get("mean_difference")},
            "b": {"finetune": b.get("finetune"), "mean_difference": b.get("mean_difference")},
            "episodes": a["episodes"], "seed": a["seed"], "designs": rows,
            "pooled": {"difference": mean["difference"], "ci95": mean["ci95"], "mcnemar_p": mean["mcnemar_p"],
                       "episodes": mean["episodes"]}}


DRAW_KEYS = ("episodes", "task")  # what several draws of one fine-tune share, and the policy; their seeds must differ


def pool_draws(runs: list[dict[str, Any]], names: list[str]) -> dict[str, Any]:
    """Several ``bench finetune`` runs of one fine-tune, each a fresh draw (its own episode seed
    and fine-tune seed): the panel mean, and each design's difference, averaged over the draws
    with a t interval over them. One run's interval holds its episodes only; the spread between
    draws also holds the fine-tune seed's, so this is the interval a verdict on the fine-tune
    itself needs. Runs that share a seed are not independent draws and are refused, as are runs
    of another fine-tune (any task field but its seed), policy, episode count or panel."""
    if len(runs) < 2:
        raise OptionError("runs", len(runs), "at least two 'bench finetune --json' runs, each a fresh draw")
    first, task = runs[0], {k: v for k, v in runs[0]["finetune"].items() if k != "seed"}
    panel = _names(first)
    seen: dict[tuple[str, Any], str] = {}
    weights = None
    for name, run in zip(names, runs, strict=True):
        for key in DRAW_KEYS:
            if run.get(key) != first.get(key):
                raise OptionError(f"{name}: {key}", run.get(key), f"the same as {names[0]}'s ({first.get(key)!r}): "
                                  "draws of one fine-tune")
        _check_same_policy(first, run, names[0], name, "draws of one fine-tune")
        if digest := run.get("policy_weights_sha256"):  # runs from before it was written: unchecked
            weights = weights or digest
            if digest != weights:
                raise OptionError(f"{name}: policy_weights_sha256", digest, f"the other draws' policy ({weights}):"
                                  " the same path may have held another policy")
        other = {k: v for k, v in run["finetune"].items() if k != "seed"}
        for key in sorted(set(task) | set(other)):
            if other.get(key) != task.get(key):
                raise OptionError(f"{name}: finetune.{key}", other.get(key), f"the same as {names[0]}'s "
                                  f"({task.get(key)!r}): draws of one fine-tune differ only in their seeds")
        if _names(run) != panel:
            raise OptionError(f"{name}: designs", _names(run), f"the same panel as {names[0]}'s ({panel})")
        for i, r in enumerate(run["designs"]):
            value = r.get("difference") if isinstance(r, dict) else None  # a row must be a table
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise OptionError(f"{name}: designs.{panel[i]}.difference", value,
                                  "the fine-tuned minus zero-shot rate 'bench finetune --json' writes")
        for what, value in (("seed", run.get("seed")), ("finetune.seed", run["finetune"].get("seed"))):
            if isinstance(value, bool) or not isinstance(value, int):
                raise OptionError(f"{name}: {what}", value, "the seed 'bench finetune --json' writes")
            if (what, value) in seen:
                raise OptionError(f"{name}: {what}", value, f"a seed no other draw has ({seen[what, value]} has it):"
                                  " runs that share one are not independent draws")
            seen[what, value] = name
    draws = [{"run": name, "seed": run.get("seed"), "finetune_seed": run["finetune"].get("seed"),
              "mean_difference": sum(r["difference"] for r in run["designs"]) / len(panel),
              "mean_ci95": _within_draw(run["designs"])} for name, run in zip(names, runs, strict=True)]
    designs = [{"design": d, **mean_over_draws([run["designs"][i]["difference"] for run in runs],
                                               _within_se([run["designs"][i].get("ci95") for run in runs]))}
               for i, d in enumerate(panel)]
    mean = mean_over_draws([d["mean_difference"] for d in draws], _mean_within_se(draws, runs))
    return {"policy": first["policy"], "episodes": first["episodes"], "finetune": task,
            **{k: first[k] for k in ("spec", "task") if k in first}, "draws": draws,
            "designs": designs, "mean": mean}


def _mean_within_se(draws: list[dict[str, Any]], runs: list[dict[str, Any]]) -> list[float] | None:
    """Each draw's standard error of its panel mean over its episodes: from its interval over its
    outcomes where it kept them, else from its designs' intervals (the designs' episodes are
    distinct, as ``panel_mean`` takes them); None if a draw has neither."""
    out = []
    for draw, run in zip(draws, runs, strict=True):
        rows = run["designs"]
        if (ci := draw["mean_ci95"]) is not None:
            out.append(se_of(ci))
        elif (per := _within_se([r.get("ci95") for r in rows])) is not None:
            out.append(math.sqrt(math.fsum(s * s for s in per)) / len(rows))
        else:
            return None
    return out


def _within_se(intervals: list[Any]) -> list[float] | None:
    """Each draw's standard error over its episodes, from its paired interval; None unless every
    draw wrote one (runs from before the outcomes were kept)."""
    ok = all(isinstance(c, list) and len(c) == 2 and all(isinstance(x, int | float) for x in c) for c in intervals)
    return [se_of(c) for c in intervals] if ok else None


def _names(run: dict[str, Any]) -> list[Any]:
    return [r.get("design") if isinstance(r, dict) else r for r in run["designs"]]


def _within_draw(rows: list[dict[str, Any]]) -> list[float] | None:
    """A run's panel-mean interval over its episodes, from its outcomes (runs before they were kept: None)."""
    keys = ("fine_tuned_outcomes", "zero_shot_outcomes")
    return panel_mean(rows)["ci95"] if all(k in r for r in rows for k in keys) else None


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


def bench_pruning(spec_path: str, trials: int = 30, top: int = 3) -> dict[str, Any]:
    """The spec with a median pruner (on the policy's mean over >= 20 episodes), then every
    pruned design run to the end: how many would have been in the top ``top``, and the
    trials per hour that pruning bought."""
    optuna.logging.set_verbosity(optuna.logging.ERROR)
    text = Path(spec_path).read_text()
    pruner = '[pruner]\nkind = "median"\nn_startup_trials = 5\nn_warmup_steps = 2\nepisodes = 20\n'
    text = re.sub(r"\[pruner\][^\[]*", "", text, flags=re.S) + "\n" + pruner
    with studies.temporary_runs(), tempfile.TemporaryDirectory() as tmp:
        spec = Path(tmp) / "pruned.toml"
        spec.write_text(text)
        studies.create("pruned", spec)
        t0 = time.perf_counter()
        st = studies.run("pruned", trials)
        pruned_s = time.perf_counter() - t0
        full = {t.number: t.values[0] for t in st.trials if t.state == optuna.trial.TrialState.COMPLETE}
        pruned = [t for t in st.trials if t.state == optuna.trial.TrialState.PRUNED]
        rerun_s = 0.0
        rows = ResultStore(studies.run_dir("pruned") / "results").read_trials().to_pandas()
        partial_s = float(rows.loc[rows["state"] == "PRUNED", "total_s"].sum())  # what the pruned trials spent
        if pruned:  # the same designs to the end, in a study that never prunes
            spec_off = Path(tmp) / "off.toml"
            spec_off.write_text(re.sub(r'(\[pruner\][^\[]*?kind\s*=\s*)"[^"]*"', r'\g<1>"none"', text, flags=re.S))
            studies.create("rerun", spec_off)
            again, _ = studies.load("rerun")
            for t in pruned:
                again.enqueue_trial(t.params, user_attrs={"pruned_as": t.number})
            again = studies.run("rerun", len(pruned) + 1)  # the baseline first, then the pruned designs
            redo = ResultStore(studies.run_dir("rerun") / "results").read_trials().to_pandas()
            rerun_s = float(redo.loc[redo["trial"] > 0, "total_s"].sum())  # the pruned designs run whole
            for t in again.trials:
                if "pruned_as" in t.user_attrs and t.state == optuna.trial.TrialState.COMPLETE:
                    full[t.user_attrs["pruned_as"]] = t.values[0]
    ranked = sorted(full, key=lambda n: -full[n])[:top]
    lost = [n for n in ranked if n in {t.number for t in pruned}]
    hours = pruned_s / 3600.0
    # without pruning: the study's time, less what the pruned trials spent, plus those designs run
    # whole (the re-run's baseline left out); the pruner's own checks inside kept trials stay in
    unpruned_hours = (pruned_s - partial_s + rerun_s) / 3600.0
    return {"trials": trials, "pruned": len(pruned), "pruned_in_top": lost, "top": top,
            "top_designs": {n: full[n] for n in ranked},
            "trials_per_hour_with_pruning": trials / hours,
            "trials_per_hour_estimate_without": trials / unpruned_hours if unpruned_hours else None,
            "note": "top by full-budget screening value (each pruned design re-run to the end)"}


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
        out[name] = {"success_rate": k / episodes, "success_ci95": list(wilson_interval(k, episodes)),
                     "successes": k, "unstable": sum(p.info.get("termination") == "unstable" for p in paths)}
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
    return {"trials": trials, "best_trial": best.number, "best_params": best.params, "screening_success": best.value,
            **_confirm_paired((ScriptedClimber(), Design().replace(**best.params)),
                              (ScriptedClimber(), Design().replace(**MECHANISM_START)), confirm_episodes, seed + 1,
                              names=("best", "start"))}


def _confirm_paired(a: tuple[Actor, Design], b: tuple[Actor, Design], episodes: int, seed: int,
                    names: tuple[str, str]) -> dict[str, Any]:
    """Two (controller, design) pairs on the same fresh full-task episodes: each success rate
    with its Wilson interval, the paired difference a - b with its 95% interval, McNemar's p."""
    c = paired(*(evaluate(actor, design, "full", episodes, seed) for actor, design in (a, b)))
    return {f"confirmed_{names[0]}": c["a_success"], f"confirmed_{names[0]}_ci95": c["a_ci95"],
            f"confirmed_{names[1]}": c["b_success"], f"confirmed_{names[1]}_ci95": c["b_ci95"],
            "paired_difference": c["difference"], "paired_ci95": c["paired_ci95"], "mcnemar_p": c["mcnemar_p"]}


# The scripted climber's own gains (README "Scripted climber"): the controller, not the
# mechanism, searched on the default design; ranges keep every command inside [-1, 1].
CONTROLLER_RANGES: dict[str, tuple[float, float]] = {
    "wait_speed": (0.0, 1.0),
    "approach_speed": (0.2, 1.0),
    "steer_gain": (0.5, 4.0),
    "centre_gain": (1.0, 8.0),
    "pitch_target_rad": (0.3, 1.2),
    "tension_gain": (0.5, 10.0),
    "max_tension": (0.2, 1.0),
    "climb_front_speed": (0.2, 1.0),
    "climb_back_speed": (0.2, 1.0),
}


def bench_controller(trials: int = 40, episodes: int = 40, confirm_episodes: int = 200,
                     seed: int = 0) -> dict[str, Any]:
    """TPE over the scripted climber's gains on the default design (screening on seed
    ``seed``), then the best and today's ``ScriptedClimber()`` on ``confirm_episodes`` fresh
    seeds (``seed + 1``), paired."""
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    design = Design()

    def objective(trial: optuna.Trial) -> float:
        gains = {k: trial.suggest_float(k, lo, hi) for k, (lo, hi) in CONTROLLER_RANGES.items()}
        return evaluate(ScriptedClimber(**gains), design, "full", episodes, seed).summary["success_rate"]

    study = optuna.create_study(direction="maximize", sampler=optuna.samplers.TPESampler(seed=1, n_startup_trials=10))
    study.enqueue_trial({k: getattr(ScriptedClimber(), k) for k in CONTROLLER_RANGES})
    study.optimize(objective, n_trials=trials)
    best = study.best_trial
    return {"trials": trials, "best_trial": best.number, "best_params": best.params, "screening_success": best.value,
            "screening_default": study.trials[0].value,
            **_confirm_paired((ScriptedClimber(**best.params), design), (ScriptedClimber(), design),
                              confirm_episodes, seed + 1, names=("best", "default"))}
