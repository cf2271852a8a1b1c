"""The base curriculum run: behaviour cloning, then the paper's TRPO stages, resumable."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch

from policies import checkpoint
from policies.curriculum import Stage, check_stage_name, load_curriculum, with_iterations
from policies.trpo import TRPO, TRPOConfig
from roach_design.core.design import Design
from roach_design.core.errors import CheckpointError, OptionError
from roach_design.core.limits import SAMPLING_WORKERS
from roach_design.core.seeding import ACTOR_STREAM, DESIGN_STREAM, path_seed, stream_rng
from roach_design.core.task import apply_obstacle
from roach_design.sim.design_space import draw_design
from roach_design.sim.sampling import Sampler
from roach_design.sim.scripted import ScriptedClimber

LOG = "log.parquet"
LOG_SCHEMA = pa.schema([
    ("iteration", pa.int64()), ("stage", pa.string()), ("stage_index", pa.int32()),
    ("stage_iteration", pa.int32()), ("mean_return", pa.float64()), ("success_estimate", pa.float64()),
    ("kl", pa.float64()), ("accepted", pa.float64()), ("log_std_mean", pa.float64()),
    ("explained_variance", pa.float64()),
    ("sample_s", pa.float64()), ("update_s", pa.float64()), ("wall_s", pa.float64()),
    ("actions", pa.int64()), ("paths", pa.int64()),
])


def _write_log(rows: list[dict[str, Any]], out: Path) -> None:
    table = pa.Table.from_pylist([{k: r.get(k) for k in LOG_SCHEMA.names} for r in rows], schema=LOG_SCHEMA)
    tmp = out / (LOG + ".tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, out / LOG)


def _read_log(out: Path) -> list[dict[str, Any]]:
    return pq.read_table(out / LOG).to_pylist() if (out / LOG).exists() else []


def success_estimate(paths: list[Any]) -> float:
    """Fraction of paths that reached the top (whether or not the episode stopped there)."""
    return float(np.mean(["Success" in p.info.get("states", ()) for p in paths])) if paths else 0.0


def imitate(algo: TRPO, stage: Stage, design: Design, sampler: Sampler, seed: int) -> dict[str, float]:
    """Behaviour cloning of the scripted climber, then DAgger (Ross et al. 2011).

    The first demonstrations are the teacher driving with injected noise, so the clone sees
    recoveries; each DAgger round then lets the clone drive (its mean action, the policy
    that is evaluated) and labels every state it reached with the teacher's action, so the
    clone is trained on the states its own errors lead to, not only on the teacher's.
    """
    teacher = NoisyTeacher(ScriptedClimber(), stage.imitation_noise)
    seeds = [path_seed(seed, 10_000 + i) for i in range(stage.imitation_episodes)]
    obstacles = stage.imitation_obstacles or (None,)
    paths = _shared_out(sampler, teacher, seeds, obstacles, design, stage)
    obs = np.concatenate([p.obs[:-1] for p in paths])
    algo.norm.update(obs)
    algo.norm_frozen = True  # the clone is a function of these normalised inputs: keep them
    algo.critic_trained = False  # the first TRPO batch fits the critic on the clone's own rollouts
    clean = ScriptedClimber()
    x, y = [obs], [np.stack([clean.act(o) for o in obs]).astype(np.float32)]
    gen = torch.Generator().manual_seed(seed)
    opt = torch.optim.Adam(algo.policy.mean_net.parameters(), lr=1e-3)
    mse = _fit(algo, opt, x, y, stage.imitation_epochs, gen)
    stats: dict[str, float] = {"teacher_success": success_estimate(paths)}
    for r in range(stage.imitation_dagger_rounds):
        round_seeds = [path_seed(seed, 20_000 + 1_000 * r + i) for i in range(stage.imitation_dagger_episodes)]
        own = _shared_out(sampler, algo.actor(deterministic=True), round_seeds, obstacles, design, stage)
        stats[f"dagger{r + 1}_clone_success"] = success_estimate(own)
        o = np.concatenate([p.obs[:-1] for p in own])
        x.append(o)
        y.append(np.stack([clean.act(v) for v in o]).astype(np.float32))
        mse = _fit(algo, opt, x, y, stage.imitation_epochs, gen)
    check = sampler.episodes(algo.actor(deterministic=True), seeds[:20], design=design, config=stage.env_config())
    return {"imitation_mse": mse, "imitation_samples": float(sum(len(v) for v in x)), **stats,
            "clone_success": success_estimate(check)}


def _shared_out(sampler: Sampler, actor: Any, seeds: list[int], obstacles: tuple, design: Design,
                stage: Stage) -> list[Any]:
    """Episodes on ``seeds``, dealt out in turn over the stage's imitation obstacles."""
    paths = []
    for k, obstacle in enumerate(obstacles):
        paths += sampler.episodes(actor, seeds[k::len(obstacles)], design=apply_obstacle(design, obstacle),
                                  config=stage.env_config(), keep_arrays=True)
    return paths


def _fit(algo: TRPO, opt: torch.optim.Optimizer, xs: list[np.ndarray], ys: list[np.ndarray], epochs: int,
         gen: torch.Generator) -> float:
    """Mean-squared regression of the policy's mean on the teacher's actions; returns the final MSE."""
    x, y = torch.as_tensor(algo.norm(np.concatenate(xs))), torch.as_tensor(np.concatenate(ys))
    for _ in range(epochs):
        perm = torch.randperm(len(x), generator=gen)
        for i in range(0, len(x), 256):
            idx = perm[i:i + 256]
            loss = ((algo.policy.mean_net(x[idx]) - y[idx]) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
    with torch.no_grad():
        return float(((algo.policy.mean_net(x) - y) ** 2).mean())


class NoisyTeacher:
    """Drives with the teacher's action plus Gaussian noise, so the clone sees recoveries."""

    def __init__(self, teacher: Any, noise: float) -> None:
        self.teacher, self.noise = teacher, noise

    def start_path(self, seed: int) -> None:
        self.rng = stream_rng(seed, ACTOR_STREAM)

    def act(self, obs: np.ndarray) -> np.ndarray:
        a = self.teacher.act(obs)
        return np.clip(a + self.noise * self.rng.standard_normal(a.shape), -1, 1).astype(np.float32)


def train_base(out_dir: str | Path, curriculum: str | Path | None = None, config: TRPOConfig | None = None,
               workers: int = SAMPLING_WORKERS, base_design: Design | None = None,
               progress: Callable[[dict[str, Any]], None] | None = None, init: str | Path | None = None,
               stop_after: str | None = None, start_at: str | None = None,
               iterations: dict[str, int] | None = None) -> Path:
    """Train the curriculum into ``out_dir``, resuming from its checkpoint if one is there (a
    stage it finished runs on if the curriculum now gives it more iterations).

    A finished run (``curriculum_complete`` in the checkpoint, e.g. after model selection
    replaced it with an earlier stage's policy) is left as it is. ``init``: a checkpoint
    (e.g. a behaviour clone) to start from instead of the curriculum's imitation stages; its
    normaliser stays frozen, its critic is fitted on its own first batch, and its
    exploration noise starts at ``config.init_log_std``. ``stop_after``: a stage's name; the
    run ends once that stage is done (e.g. the behaviour clone alone), and resumes from there.
    ``start_at``: with ``init``, the stage to begin with, so one stage of the curriculum can be
    run on from a checkpoint of the stages before it without copying the stage into a file.
    ``iterations``: {stage: N}, those stages run for exactly N iterations.
    """
    stages = with_iterations(load_curriculum(curriculum), iterations or {})
    check_stage_name(stages, stop_after)  # refused before the output folder is made
    check_stage_name(stages, start_at, "--start-at")
    names = [s.name for s in stages]
    if start_at is not None and init is None:
        raise OptionError("--start-at", start_at, "a stage to start at together with --init, the checkpoint "
                          "of the stages before it")
    if start_at is not None and stop_after is not None and names.index(stop_after) < names.index(start_at):
        raise OptionError("--stop-after", stop_after, f"a stage at or after --start-at {start_at}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    base = base_design or Design()
    rows = _read_log(out)
    if (out / checkpoint.META).exists():
        if checkpoint.read_meta(out, "--out").get("curriculum_complete"):
            if iterations:  # selection made the folder one stage's policy: nothing to run on from
                raise OptionError("--iterations", ", ".join(f"{k}={v}" for k, v in iterations.items()),
                                  "a run not yet selected (this folder holds its selected stage's policy); "
                                  f"run a stage on from its checkpoint: copy {out / 'stages'}/NN-STAGE to a "
                                  "new folder and give that as --out, with --no-select")
            return out
        algo, meta = checkpoint.load(out, option="--out")
        if not isinstance(meta.get("stage_index"), int) or "stage_iteration" not in meta:
            raise CheckpointError("--out", str(out), "a train base folder (this checkpoint records no curriculum "
                                                     "progress: a fine-tune, or a copy of a policy)")
        stage_index, stage_iter = meta["stage_index"], meta["stage_iteration"]
        trained = meta.get("stage_names")  # a stage is resumed by its name, not its place
        if trained is not None and names[:stage_index + 1] != trained[:stage_index + 1]:
            raise OptionError("--curriculum", ", ".join(names),
                              f"the stages this run trained, in order, up to the one it is in "
                              f"({', '.join(trained[:stage_index + 1])}); stages may change after it, or "
                              "give a new --out")
        if stop_after is not None and names.index(stop_after) < stage_index:
            return out  # past the stage to stop after: nothing left to train
        # a finished stage whose curriculum now allows more iterations runs on (a longer stage
        # from the start would have drawn the same batches), so "train longer" is an edit
        done = meta.get("stage_done", False) and not (
            stage_index < len(stages) and _runs_on(stages[stage_index], stage_iter))
        elapsed = float(meta.get("wall_s", 0.0))
        rows = [r for r in rows if r["iteration"] < algo.iteration]  # drop rows past the checkpoint
    elif init is not None:
        algo, _ = checkpoint.load(init, option="--init")
        cfg = config or TRPOConfig()
        algo.config, algo.iteration = cfg, 0
        for group in algo.value_opt.param_groups:  # the optimiser came with the init's rate; a resume makes cfg's
            group["lr"] = cfg.value_lr
        algo.norm_frozen, algo.critic_trained = True, False
        with torch.no_grad():
            algo.policy.log_std.fill_(cfg.init_log_std)
        stage_index, stage_iter, done, elapsed = names.index(start_at) if start_at else 0, 0, False, 0.0
    else:
        algo = checkpoint.robot_trpo(config)
        stage_index, stage_iter, done, elapsed = 0, 0, False, 0.0
    t_start = time.perf_counter() - elapsed
    while stage_index < len(stages):
        if done:
            if stages[stage_index].name == stop_after:
                break
            stage_index, stage_iter, done = stage_index + 1, 0, False
            continue
        stage = stages[stage_index]
        if stage.kind == "imitate" and init is not None and algo.iteration == 0:
            stage_index += 1  # the init checkpoint stands in for the imitation
            continue
        design = stage.design(base)
        if stage.design_samples:
            algo = checkpoint.widened(algo)  # a policy from before the design block learns to read it
        with Sampler(design, stage.env_config(), n_workers=workers) as sampler:
            if stage.kind == "imitate":
                stats = imitate(algo, stage, design, sampler, algo.config.seed)
                done = True
                _save(algo, out, stages, stage_index, 1, True, t_start, extra=stats)
                if progress:
                    progress({"stage": stage.name, "stage_index": stage_index, "stages": len(stages), **stats})
                continue
            returns = [r["mean_return"] for r in rows if r["stage_index"] == stage_index]
            while stage_iter < stage.max_iterations and not stage.plateaued(returns):
                sampler.set_conditions(training_designs(design, stage, algo.config.seed, algo.iteration))
                stats = algo.train_iteration(sampler)
                paths = stats.pop("_paths")
                stage_iter += 1
                row = {"iteration": algo.iteration - 1, "stage": stage.name, "stage_index": stage_index,
                       "stage_iteration": stage_iter, "success_estimate": success_estimate(paths),
                       "wall_s": time.perf_counter() - t_start, **stats}
                rows.append(row)
                returns.append(row["mean_return"])
                _write_log(rows, out)
                _save(algo, out, stages, stage_index, stage_iter, False, t_start)
                if progress:
                    progress({**row, "stages": len(stages), "max_iterations": stage.max_iterations,
                              "time_left_s": _time_left(rows, stages, stage_index, stage_iter)})
            done = True
            _save(algo, out, stages, stage_index, stage_iter, True, t_start)
    if rows:
        learning_curve(out)
    return out


def _runs_on(stage: Stage, stage_iter: int) -> bool:
    return stage.kind == "trpo" and stage_iter < stage.max_iterations


def training_designs(design: Design, stage: Stage, seed: int, iteration: int) -> list[Design]:
    """The designs one iteration of a design stage is spread over: a function of seed and iteration,
    so a resumed run draws what the uninterrupted one would have. Without design samples: the
    stage's own design on each of its ``design_obstacles`` (none: the design alone)."""
    if not stage.design_samples:
        return [apply_obstacle(design, o) for o in stage.design_obstacles] or [design]
    rng = stream_rng(path_seed(seed, iteration), DESIGN_STREAM)
    return [draw_design(design, rng, stage.design_obstacles) for _ in range(stage.design_samples)]


def learning_curve(out_dir: str | Path) -> Path:
    """``learning_curve.png`` from ``log.parquet``: mean return and success by iteration, stages shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    rows = _read_log(out)
    batch = checkpoint.read_meta(out)["trpo"]["batch_actions"]
    fig, ax = plt.subplots(figsize=(9, 4))
    it = [r["iteration"] for r in rows]
    ax.plot(it, [r["mean_return"] for r in rows], color="#1e88e5", lw=1.2, label="mean return (batch)")
    ax.set_xlabel(f"TRPO iteration ({batch:,} actions each)")
    ax.set_ylabel("mean return")
    ax2 = ax.twinx()
    ax2.plot(it, [r["success_estimate"] for r in rows], color="#43a047", lw=0.8, alpha=0.8, label="success (batch)")
    ax2.set_ylim(0, 1)
    ax2.set_ylabel("success in the batch")
    start = 0
    for i, r in enumerate(rows + [None]):
        if r is None or (i and r["stage"] != rows[i - 1]["stage"]):
            prev = rows[i - 1]
            ax.axvspan(rows[start]["iteration"] - 0.5, prev["iteration"] + 0.5, alpha=0.08 if prev["stage_index"] % 2
                       else 0.0, color="k")
            ax.text((rows[start]["iteration"] + prev["iteration"]) / 2, ax.get_ylim()[0], prev["stage"], rotation=90,
                    fontsize=6, va="bottom", ha="center")
            start = i
    ax.legend(loc="upper left", fontsize=8)
    ax2.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    path = out / "learning_curve.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _time_left(rows: list[dict[str, Any]], stages: list[Stage], index: int, it: int) -> float:
    per = float(np.mean([r["sample_s"] + r["update_s"] for r in rows[-10:]])) if rows else 5.0
    remaining = stages[index].max_iterations - it + sum(s.max_iterations for s in stages[index + 1:]
                                                       if s.kind == "trpo")
    return per * remaining  # an upper bound: plateaus end stages early


def _save(algo: TRPO, out: Path, stages: list[Stage], index: int, it: int, done: bool, t_start: float,
          extra: dict[str, Any] | None = None) -> None:
    meta = {"stage_index": index, "stage": stages[index].name, "stage_iteration": it, "stage_done": done,
            "wall_s": time.perf_counter() - t_start, "stage_names": [s.name for s in stages], **(extra or {})}
    checkpoint.save(algo, out, meta)
    if done:  # keep every stage's final policy: small files, and they show what each stage did
        checkpoint.save(algo, out / "stages" / f"{index:02d}-{stages[index].name}", meta)
