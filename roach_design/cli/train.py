"""``train``: the base curriculum, model selection, and the per-design fine-tune."""

from __future__ import annotations

import re
from pathlib import Path

import click
from rich.console import Console

from policies.checkpoint import META, WEIGHTS, check, read_meta
from policies.curriculum import check_stage_name, load_curriculum, with_iterations
from policies.finetune import FineTuneTask, fine_tune, finished
from policies.train import train_base
from policies.trpo import TRPOConfig
from roach_design.cli.common import (
    BATCH,
    EPISODES,
    HORIZON,
    ITERATIONS,
    MAX_KL,
    SEED,
    WORKERS,
    Finite,
    check_writable_dir,
    design_option,
    finetune_max_kl_option,
    given,
    load_design,
    option_name,
)
from roach_design.core.errors import OptionError
from roach_design.core.limits import SAMPLING_WORKERS
from roach_design.evaluation.selection import VALIDATION_EPISODES, select_stage
from roach_design.sim.sampling import Sampler
from roach_design.sim.tasks import SCENARIO_STARTS
from search.spec import load_spec


@click.group()
def train() -> None:
    """Train the base curriculum policy or fine-tune it on a design."""


def _stage_iterations(items: tuple[str, ...]) -> dict[str, int]:
    out = {}
    for item in items:
        name, sep, n = item.partition("=")
        if not sep or not re.fullmatch(r"[0-9]+", n.strip()):  # isdigit() takes '²' too
            raise OptionError("--iterations", item, "STAGE=N, a stage's name and a whole number of iterations")
        out[name.strip()] = int(n)
    return out


@train.command("base")
@click.option("--curriculum", type=click.Path(dir_okay=False), default=None, help="curriculum TOML")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False))
@click.option("--seed", default=TRPOConfig.seed, show_default=True, type=SEED)
@click.option("--workers", default=SAMPLING_WORKERS, show_default=True, type=WORKERS)
@click.option("--batch", "batch_actions", default=TRPOConfig.batch_actions, show_default=True, type=BATCH,
              help="actions per TRPO batch")
@click.option("--init-log-std", default=TRPOConfig.init_log_std, show_default=True, type=Finite(-10.0, 2.0))
@click.option("--max-kl", default=TRPOConfig.max_kl, show_default=True, type=MAX_KL,
              help="TRPO's trust region (mean KL per update)")
@click.option("--select/--no-select", default=True, show_default=True,
              help="end by keeping the stage whose policy climbs best on validation episodes")
@click.option("--init", "init_dir", type=click.Path(file_okay=False), default=None,
              help="start from this checkpoint (e.g. a behaviour clone) instead of the imitation stages")
@click.option("--stop-after", default=None, metavar="STAGE",
              help="end once this stage is done (no model selection), e.g. imitate-scripted for the clone alone")
@click.option("--start-at", default=None, metavar="STAGE",
              help="with --init: begin at this stage, e.g. climb-edge from a checkpoint of the stages before it")
@click.option("--iterations", "stage_iterations", multiple=True, metavar="STAGE=N",
              help="run this TRPO stage for exactly N iterations (repeatable); on a finished run's folder "
                   "not yet selected (--no-select), its last stage runs on to N")
@click.pass_context
def train_base_cmd(ctx, curriculum, out_dir, seed, workers, batch_actions, init_log_std, max_kl, select, init_dir,
                   stop_after, start_at, stage_iterations) -> None:
    """Run (or resume) the curriculum; per-iteration log in OUT/log.parquet."""
    console = Console(stderr=True)
    iterations = _stage_iterations(stage_iterations)
    stages = with_iterations(load_curriculum(curriculum), iterations)  # a bad file is refused before any work
    check_stage_name(stages, stop_after)
    check_writable_dir("--out", out_dir)
    if init_dir is not None:
        check(init_dir, "--init")
    if (Path(out_dir) / META).exists():  # resuming: the checkpoint there must load, and keeps its settings
        _check_resume(ctx, check(out_dir, "--out")["trpo"], {"seed": seed, "batch_actions": batch_actions,
                                                             "init_log_std": init_log_std, "max_kl": max_kl})

    def show(row: dict) -> None:
        if "mean_return" not in row:
            console.print(f"[bold]{row['stage']}[/] ({row['stage_index'] + 1}/{row['stages']}): "
                          + ", ".join(f"{k} {v:.3g}" for k, v in row.items() if isinstance(v, float)))
            return
        console.print(f"{row['stage']:<24} {row['stage_index'] + 1:>2}/{row['stages']}  it {row['stage_iteration']:>3}"
                      f"/{row['max_iterations']:<3} return {row['mean_return']:8.2f}  success "
                      f"{row['success_estimate']:5.1%}  kl {row['kl']:.3f}  "
                      f"{row['sample_s'] + row['update_s']:4.1f} s/it  left <= {row['time_left_s'] / 60:5.1f} min")

    cfg = TRPOConfig(seed=seed, batch_actions=batch_actions, init_log_std=init_log_std, max_kl=max_kl)
    train_base(out_dir, curriculum, cfg, workers=workers, progress=show, init=init_dir, stop_after=stop_after,
               start_at=start_at, iterations=iterations)
    if select and stop_after is None and not read_meta(out_dir).get("curriculum_complete"):
        select_stage(out_dir, stages, workers=workers)
    click.echo(f"checkpoint: {out_dir}")


def _check_resume(ctx: click.Context, trained: dict[str, object], values: dict[str, object]) -> None:
    """A resumed run keeps its own settings (``trained``, its checkpoint's): an option given that
    differs from them would be dropped without a word, so it is refused (the same value is fine:
    a resume command may repeat; so may --init and --start-at, the command that was killed)."""
    for key, value in values.items():
        if given(ctx, key) and key in trained and trained[key] != value:
            raise OptionError(option_name(ctx, key), value, f"this run's own {trained[key]!r} (a resumed run "
                                                            "keeps its settings), or a new --out")


@train.command("select")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="a train base folder")
@click.option("--curriculum", type=click.Path(dir_okay=False), default=None)
@click.option("--episodes", default=VALIDATION_EPISODES, show_default=True, type=EPISODES)
@click.option("--workers", default=SAMPLING_WORKERS, show_default=True, type=WORKERS)
def train_select_cmd(out_dir, curriculum, episodes, workers) -> None:
    """Keep the stage whose policy climbs best on validation episodes (run by train base)."""
    stages = load_curriculum(curriculum)
    check(out_dir, "--out")
    res = select_stage(out_dir, stages, episodes=episodes, workers=workers)  # checks every stage before any work
    for name, score in res["scores"].items():
        click.echo(f"{name:<32} {score['success_rate']:6.1%}" + ("  <- selected" if name == res["selected"] else ""))


@train.command("finetune")
@click.option("--policy", "policy_dir", required=True, type=click.Path(), help="checkpoint to start from")
@design_option()
@click.option("--iterations", default=FineTuneTask.iterations, show_default=True, type=ITERATIONS)
@click.option("--batch", "batch_actions", default=FineTuneTask.batch_actions, show_default=True, type=BATCH,
              help="actions per TRPO batch")
@click.option("--scenario", default=FineTuneTask.scenario, show_default=True, type=click.Choice(list(SCENARIO_STARTS)),
              help="start of the training episodes")
@click.option("--horizon", "horizon_s", default=FineTuneTask.horizon_s, show_default=True, type=HORIZON,
              help="seconds per training episode")
@click.option("--seed", default=FineTuneTask.seed, show_default=True, type=SEED)
@finetune_max_kl_option
@click.option("--workers", default=SAMPLING_WORKERS, show_default=True, type=WORKERS)
@click.option("--spec", "spec_path", type=click.Path(dir_okay=False),
              help="fine-tune as this study spec's trials do: its budget, seed, KL, start, horizon, arena "
                   "conditions and per-episode physics (the task options are then the spec's)")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False))
@click.pass_context
def train_finetune_cmd(ctx, policy_dir, design_path, iterations, batch_actions, scenario, horizon_s, seed, max_kl,
                       workers, spec_path, out_dir) -> None:
    """A short TRPO fine-tune of a checkpoint on a design: the same task a study trial runs.

    With a trial's design.toml and --spec its study's spec (or, for a spec of one arena and
    no drawn physics, the spec's budget and seed as options), this reproduces the trial's
    fine-tuned weights bit for bit.
    """
    check(policy_dir)  # a clear error before any work if this is not a whole checkpoint for the robots
    if Path(out_dir).resolve() == Path(policy_dir).resolve():
        raise OptionError("--out", out_dir, "a folder other than --policy (the source checkpoint is kept)")
    check_writable_dir("--out", out_dir)
    design = load_design(design_path)
    conditions = [design]
    if spec_path is not None:
        for name in ("iterations", "batch_actions", "scenario", "horizon_s", "seed", "max_kl"):
            if given(ctx, name):
                raise OptionError("--spec", spec_path, f"no {option_name(ctx, name)} beside it (the spec's trials "
                                                       "set their task; give one or the other)")
        spec = load_spec(spec_path)
        task, conditions = spec.finetune_task(), spec.conditions(design)
        design = conditions[0]  # a trial's design.toml is its first condition already
    else:
        task = FineTuneTask(iterations=iterations, batch_actions=batch_actions, scenario=scenario,
                            horizon_s=horizon_s, seed=seed, max_kl=max_kl)
    if finished(out_dir, policy_dir, design, task):  # the same command again: its result is there
        click.echo(f"checkpoint: {out_dir} (this fine-tune, already done)")
        return
    if any((Path(out_dir) / f).exists() for f in (META, WEIGHTS)):  # another checkpoint is never overwritten
        raise OptionError("--out", out_dir, "a new or empty folder (this one holds another checkpoint, which the "
                                            "fine-tune would overwrite)")
    with Sampler(design, task.env_config(), n_workers=workers, conditions=conditions) as sampler:  # a trial's pool
        fine_tune(policy_dir, design, task, out_dir, sampler=sampler,
                  report=lambda i, r: click.echo(f"it {i:>3} return {r['mean_return']:8.2f} "
                                                 f"success {r['success_estimate']:5.1%}", err=True))
    click.echo(f"checkpoint: {out_dir}")
