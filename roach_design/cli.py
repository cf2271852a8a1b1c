"""The ``roach-design`` command line."""

from __future__ import annotations

import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # before dm_control is imported: no screen here

import click  # noqa: E402

from roach_design.design import Design, DesignError  # noqa: E402


def _load_design(path: str | None) -> Design:
    return Design.load(path) if path else Design()


class _Group(click.Group):
    """Turns a bad design into one clear line and exit code 2, never a traceback."""

    def invoke(self, ctx: click.Context):  # type: ignore[override]
        try:
            return super().invoke(ctx)
        except DesignError as exc:
            click.echo(f"error: {exc}", err=True)
            sys.exit(2)


@click.group(cls=_Group)
@click.version_option(package_name="roach-design")
def main() -> None:
    """Design-space exploration for cooperating VelociRoACH millirobots."""


@main.command("export-mjcf")
@click.option("--design", "design_path", type=click.Path(dir_okay=False), help="design TOML (default: paper design)")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="output folder")
def export_mjcf(design_path: str | None, out_dir: str) -> None:
    """Write scene.xml, design.toml and build_sheet.md for hardware builders."""
    from roach_design.export import export_design

    design = _load_design(design_path)
    paths = export_design(design, Path(out_dir))
    for kind, p in paths.items():
        click.echo(f"{kind}: {p}")


@main.command("design")
@click.option("--design", "design_path", type=click.Path(dir_okay=False), help="design TOML to check")
def design_cmd(design_path: str | None) -> None:
    """Validate a design file and print it in full (defaults filled in)."""
    click.echo(_load_design(design_path).to_toml(), nl=False)


def _actor(policy_dir: str | None, controller: str | None, design: Design):
    if (policy_dir is None) == (controller is None):
        raise click.UsageError("give exactly one of --policy DIR or --controller scripted")
    if controller is not None:
        if controller != "scripted":
            raise DesignError("--controller", controller, "scripted")
        from roach_design.scripted import ScriptedClimber

        return ScriptedClimber()
    from policies.checkpoint import load_actor

    return load_actor(policy_dir, design)


@main.group("evaluate", invoke_without_command=True)
@click.pass_context
@click.option("--policy", "policy_dir", type=click.Path(), help="checkpoint folder of a trained policy")
@click.option("--controller", type=str, help="a built-in controller: scripted")
@click.option("--design", "design_path", type=click.Path(dir_okay=False), help="design TOML (default: paper design)")
@click.option("--scenario", default="full", show_default=True, help="full, I, II or III")
@click.option("--obstacle", default=None, help="step:0.05 (m) or slope:30 (deg) or flat; default: the design's")
@click.option("--start-x", type=float, default=None, help="primitive I: back robot's x2 (m)")
@click.option("--start-y", type=float, default=None, help="primitive I: back robot's y2 (m)")
@click.option("--episodes", default=100, show_default=True)
@click.option("--horizon", type=float, default=None, help="seconds (default 30 full, 10 I, 15 II/III)")
@click.option("--seed", default=0, show_default=True)
@click.option("--workers", default=2, show_default=True)
@click.option("--out", "out_dir", type=click.Path(file_okay=False), default=None, help="folder for the results")
@click.option("--json", "as_json", is_flag=True, help="print the summary as JSON")
def evaluate_cmd(ctx, policy_dir, controller, design_path, scenario, obstacle, start_x, start_y, episodes, horizon,
                 seed, workers, out_dir, as_json) -> None:
    """Run seeded episodes on both cores: outcomes, success rate, transition probabilities.

    Sub-commands: ``table`` (the paper's Table 4.1) and ``map`` (primitive I, Figure 4.2).
    """
    import json

    if ctx.invoked_subcommand is not None:
        return

    from roach_design.evaluation import evaluate, write_result

    design = _load_design(design_path)
    actor = _actor(policy_dir, controller, design)
    start_xy = None
    if start_x is not None or start_y is not None:
        start_xy = (start_x if start_x is not None else -0.3, start_y if start_y is not None else 0.0)
    result = evaluate(actor, design, scenario, episodes, seed, horizon, obstacle, start_xy, workers)
    if out_dir:
        write_result(result, out_dir)
    s = result.summary
    if as_json:
        click.echo(json.dumps(s))
        return
    lo, hi = s["success_ci95"]
    click.echo(f"{scenario} on {s['obstacle']}: success {s['success_rate']:.1%} "
               f"(95% CI {lo:.1%} to {hi:.1%}) over {s['episodes']} episodes")
    for state, frac in s["outcome_fractions"].items():
        if frac:
            click.echo(f"  {state:<11} {frac:6.1%}")
    t = s["time_to_success_s"]
    if t["count"]:
        click.echo(f"  time to success {t['mean']:.1f} s (sd {t['std'] or 0:.1f} s, {t['count']} episodes)")


def _common_eval_options(f):
    for opt in reversed([
        click.option("--policy", "policy_dir", type=click.Path(), help="checkpoint folder of a trained policy"),
        click.option("--controller", type=str, help="a built-in controller: scripted"),
        click.option("--design", "design_path", type=click.Path(dir_okay=False), help="design TOML"),
        click.option("--episodes", default=100, show_default=True, help="episodes per obstacle or position"),
        click.option("--seed", default=0, show_default=True),
        click.option("--workers", default=2, show_default=True),
        click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False)),
    ]):
        f = opt(f)
    return f


@evaluate_cmd.command("table")
@_common_eval_options
@click.option("--horizon", type=float, default=None, help="seconds per episode (default 15)")
def evaluate_table_cmd(policy_dir, controller, design_path, episodes, seed, workers, out_dir, horizon) -> None:
    """The paper's Table 4.1: slopes of 20-50 deg and steps of 3-6 cm, beside its numbers."""
    from roach_design.evaluation import evaluate_table

    design = _load_design(design_path)
    evaluate_table(_actor(policy_dir, controller, design), design, episodes, seed, out_dir, workers, horizon)
    click.echo((Path(out_dir) / "table.md").read_text())


@evaluate_cmd.command("map")
@_common_eval_options
def evaluate_map_cmd(policy_dir, controller, design_path, episodes, seed, workers, out_dir) -> None:
    """Primitive I's success map over the back robot's start positions (Figure 4.2)."""
    from roach_design.evaluation import primitive_i_map

    design = _load_design(design_path)
    points = primitive_i_map(_actor(policy_dir, controller, design), design, episodes, seed, out_dir, workers)
    for p in points:
        click.echo(f"  ({p['x2']:+.2f}, {p['y2']:+.2f})  {p['success_rate']:.2f}")


@main.command("render")
@click.option("--policy", "policy_dir", type=click.Path(), help="checkpoint folder of a trained policy")
@click.option("--controller", type=str, help="a built-in controller: scripted")
@click.option("--design", "design_path", type=click.Path(dir_okay=False), help="design TOML")
@click.option("--scenario", default="II", show_default=True, help="full, I, II or III")
@click.option("--obstacle", default=None, help="step:0.05 or slope:30 or flat")
@click.option("--horizon", type=float, default=None, help="seconds")
@click.option("--seed", default=0, show_default=True)
@click.option("--width", default=640, show_default=True)
@click.option("--height", default=360, show_default=True)
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False), help="FILE.mp4, .gif or .png")
def render_cmd(policy_dir, controller, design_path, scenario, obstacle, horizon, seed, width, height, out_path):
    """Render one episode offscreen (EGL or OSMesa), the camera following the pair."""
    from roach_design.evaluation import apply_obstacle, env_config_for
    from roach_design.render import render_episode

    design = apply_obstacle(_load_design(design_path), obstacle)
    res = render_episode(design, _actor(policy_dir, controller, design), env_config_for(scenario, horizon), seed,
                         out_path, width, height)
    click.echo(f"{res['path']}: {res['frames']} frames, outcome {res['outcome']}")


@main.group()
def train() -> None:
    """Train the base curriculum policy or fine-tune it on a design."""


@train.command("base")
@click.option("--curriculum", type=click.Path(dir_okay=False), default=None, help="curriculum TOML")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False))
@click.option("--seed", default=0, show_default=True)
@click.option("--workers", default=2, show_default=True)
@click.option("--batch", "batch_actions", default=5000, show_default=True, help="actions per TRPO batch")
@click.option("--init-log-std", default=-1.0, show_default=True)
@click.option("--select/--no-select", default=True, show_default=True,
              help="end by keeping the stage whose policy climbs best on validation episodes")
def train_base_cmd(curriculum, out_dir, seed, workers, batch_actions, init_log_std, select) -> None:
    """Run (or resume) the curriculum; per-iteration log in OUT/log.parquet."""
    from rich.console import Console

    from policies.train import TRPOConfig, train_base

    console = Console(stderr=True)

    def show(row: dict) -> None:
        if "mean_return" not in row:
            console.print(f"[bold]{row['stage']}[/] ({row['stage_index'] + 1}/{row['stages']}): "
                          + ", ".join(f"{k} {v:.3g}" for k, v in row.items() if isinstance(v, float)))
            return
        console.print(f"{row['stage']:<24} {row['stage_index'] + 1:>2}/{row['stages']}  it {row['stage_iteration']:>3}"
                      f"/{row['max_iterations']:<3} return {row['mean_return']:8.2f}  success "
                      f"{row['success_estimate']:5.1%}  kl {row['kl']:.3f}  "
                      f"{row['sample_s'] + row['update_s']:4.1f} s/it  left <= {row['time_left_s'] / 60:5.1f} min")

    cfg = TRPOConfig(seed=seed, batch_actions=batch_actions, init_log_std=init_log_std)
    train_base(out_dir, curriculum, cfg, workers=workers, progress=show, select=select)
    click.echo(f"checkpoint: {out_dir}")


@train.command("select")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="a train base folder")
@click.option("--curriculum", type=click.Path(dir_okay=False), default=None)
@click.option("--episodes", default=40, show_default=True)
@click.option("--workers", default=2, show_default=True)
def train_select_cmd(out_dir, curriculum, episodes, workers) -> None:
    """Keep the stage whose policy climbs best on validation episodes (run by train base)."""
    from policies.curriculum import load_curriculum
    from policies.train import select_stage

    res = select_stage(out_dir, load_curriculum(curriculum), episodes=episodes, workers=workers)
    for name, score in res["scores"].items():
        click.echo(f"{name:<32} {score['success_rate']:6.1%}" + ("  <- selected" if name == res["selected"] else ""))


@train.command("finetune")
@click.option("--policy", "policy_dir", required=True, type=click.Path(), help="checkpoint to start from")
@click.option("--design", "design_path", type=click.Path(dir_okay=False), help="design TOML")
@click.option("--iterations", default=10, show_default=True)
@click.option("--seed", default=0, show_default=True)
@click.option("--batch", "batch_actions", default=None, type=int, help="actions per batch (default: checkpoint's)")
@click.option("--workers", default=2, show_default=True)
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False))
def train_finetune_cmd(policy_dir, design_path, iterations, seed, batch_actions, workers, out_dir) -> None:
    """A short TRPO fine-tune of a checkpoint on a changed design."""
    from policies.checkpoint import read_meta
    from policies.train import fine_tune

    read_meta(policy_dir)  # a clear error before any work if this is not a checkpoint
    design = _load_design(design_path)
    _, log = fine_tune(policy_dir, design, iterations, seed, out_dir, workers=workers,
                       batch_actions=batch_actions,
                       report=lambda i, r: click.echo(f"it {i:>3} return {r['mean_return']:8.2f} "
                                                      f"success {r['success_estimate']:5.1%}", err=True))
    click.echo(f"checkpoint: {out_dir}")


@main.group()
def study() -> None:
    """Design studies: Optuna over the mechanism, results in Parquet."""


@study.command("create")
@click.argument("name")
@click.option("--spec", "spec_path", required=True, type=click.Path(dir_okay=False), help="study spec TOML")
@click.option("--storage", default=None, help="Optuna storage URL (default: SQLite under runs/studies/NAME)")
@click.option("--load-if-exists", is_flag=True, help="reuse an existing study of that name")
def study_create(name, spec_path, storage, load_if_exists) -> None:
    """Create a study from a spec."""
    import optuna

    from search.study import create, run_dir

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    create(name, spec_path, storage, load_if_exists)
    click.echo(f"study {name}: run folder {run_dir(name)}")


class _Progress:
    """Live display: trials done, best so far, the current trial's stage."""

    def __init__(self, total: int) -> None:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        self.progress = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                                 TimeElapsedColumn(), transient=False)
        self.task = self.progress.add_task("starting", total=total)
        self.best = "best: -"

    def on_stage(self, number: int, stage: str) -> None:
        self.progress.update(self.task, description=f"trial {number}: {stage:<9}  {self.best}")

    def on_trial(self, study, trial) -> None:
        import optuna

        try:
            best = study.best_trials if len(study.directions) > 1 else [study.best_trial]
            self.best = "best: " + ", ".join(f"#{t.number} {t.values[0]:.1%}" for t in best[:3])
        except ValueError:
            pass
        state = trial.state.name.lower()
        value = f" {trial.values[0]:.1%}" if trial.state == optuna.trial.TrialState.COMPLETE else ""
        self.progress.console.print(f"trial {trial.number} {state}{value}"
                                    + (f" ({trial.user_attrs['fail_reason']})" if "fail_reason" in trial.user_attrs
                                       else ""))
        self.progress.advance(self.task)


def _stopped(name: str, storage: str | None) -> None:
    click.echo("stopped: the running trial is marked failed and runs again on the next 'study run'", err=True)
    _print_status(name, storage, False)
    sys.exit(130)


@study.command("run")
@click.argument("name")
@click.option("--trials", "n_trials", required=True, type=int, help="trials to run (more, on a study that has some)")
@click.option("--workers", default=1, show_default=True, help="trial processes (1: one trial at a time on both cores)")
@click.option("--timeout", type=float, default=None, help="stop starting trials after this many seconds")
@click.option("--storage", default=None)
def study_run(name, n_trials, workers, timeout, storage) -> None:
    """Run trials with a live progress display; resumes a study where it stopped."""
    import optuna

    from search.study import run

    optuna.logging.set_verbosity(optuna.logging.ERROR)  # the progress display reports each trial
    prog = _Progress(n_trials) if workers <= 1 else None
    try:
        if prog:
            with prog.progress:
                run(name, n_trials, workers, timeout, storage, prog)
        else:
            run(name, n_trials, workers, timeout, storage)
    except KeyboardInterrupt:
        _stopped(name, storage)
    _print_status(name, storage, False)


@study.command("worker")
@click.argument("name")
@click.option("--storage", default=None, help="the study's storage URL (e.g. postgresql+psycopg://...)")
@click.option("--trials", "n_trials", type=int, default=None, help="trials for this worker (default: until stopped)")
@click.option("--timeout", type=float, default=None)
@click.option("--sampling-workers", default=0, show_default=True, help="sampling processes per trial (0: in-process)")
@click.option("--heartbeat", "heartbeat_s", type=float, default=None, help="seconds between heartbeats (default 10)")
def study_worker(name, storage, n_trials, timeout, sampling_workers, heartbeat_s) -> None:
    """One worker of a distributed study: start as many as you like, on any machines."""
    from search.study import worker

    try:
        worker(name, storage, n_trials, timeout, sampling_workers, heartbeat_s)
    except KeyboardInterrupt:
        _stopped(name, storage)


def _print_status(name, storage, as_json) -> None:
    import json

    from search.study import status

    s = status(name, storage)
    if as_json:
        click.echo(json.dumps(s, default=str))
        return
    click.echo(f"study {name} ({s['storage']}): {s['trials']} trials " + ", ".join(f"{k.lower()} {v}"
                                                                                  for k, v in s["states"].items()))
    for b in s.get("best", []):
        ci = b["success_ci95"] or [float("nan")] * 2
        click.echo(f"  best #{b['trial']}: success {b['values'][0]:.1%} (95% CI {ci[0]:.1%} to {ci[1]:.1%})"
                   + (f", secondary {b['values'][1]:.3g}" if len(b["values"]) > 1 else ""))
        for k, v in b["params"].items():
            click.echo(f"      {k} = {v:.4g}" if isinstance(v, float) else f"      {k} = {v}")
    if "importances" in s:
        click.echo("  parameter importance:")
        for k, v in s["importances"].items():
            click.echo(f"      {k:<32} {v:.3f}")
    for f in s.get("failures", []):
        click.echo(f"  failed #{f['trial']}: {f['reason']}")


@study.command("status")
@click.argument("name")
@click.option("--storage", default=None)
@click.option("--json", "as_json", is_flag=True)
def study_status(name, storage, as_json) -> None:
    """Trials by state, the best trial and its interval, parameter importances."""
    _print_status(name, storage, as_json)


@study.command("dashboard")
@click.argument("name")
@click.option("--port", default=8080, show_default=True)
@click.option("--storage", default=None)
def study_dashboard(name, port, storage) -> None:
    """optuna-dashboard on 127.0.0.1 with the trials' artifacts."""
    from search.study import dashboard

    click.echo(f"optuna-dashboard for {name} on http://127.0.0.1:{port}/ (Ctrl-C to stop)")
    dashboard(name, port, storage)


@study.command("report")
@click.argument("name")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False))
@click.option("--storage", default=None)
def study_report(name, out_dir, storage) -> None:
    """History, importances, slices, Pareto front (PNG + HTML), success per parameter, best render."""
    from search.report import report

    files = report(name, out_dir, storage)
    click.echo(f"report: {files['index']} ({len(files)} files)")


@study.command("export-best")
@click.argument("name")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False))
@click.option("--storage", default=None)
def study_export_best(name, out_dir, storage) -> None:
    """The best design's scene.xml, design.toml, build_sheet.md, policy and evaluation."""
    from search.study import export_best

    for folder in export_best(name, out_dir, storage):
        click.echo(f"exported {folder}")


@main.group()
def bench() -> None:
    """Speed and memory benchmarks (ratios measured in one run)."""


@bench.command("sim")
@click.option("--actions", default=5000, show_default=True, help="actions in the sampled batch")
@click.option("--workers", default=2, show_default=True, help="worker processes")
@click.option("--seed", default=0, show_default=True)
@click.option("--json", "as_json", is_flag=True, help="print one JSON object")
def bench_sim_cmd(actions: int, workers: int, seed: int, as_json: bool) -> None:
    """Raw mj_step vs environment sampling throughput with a policy in the loop."""
    import json

    from roach_design.bench import bench_sim

    res = bench_sim(actions, workers, seed)
    if as_json:
        click.echo(json.dumps(res))
        return
    click.echo(f"raw mj_step      {res['raw_steps_per_s']:>10,.0f} physics steps/s ({workers} workers)")
    click.echo(f"env + policy     {res['env_steps_per_s']:>10,.0f} physics steps/s")
    click.echo(f"ratio            {res['ratio']:>10.2f}   (target >= 0.8)")
    click.echo(f"5,000-action batch {res['batch_wall_s_per_5000_actions']:8.2f} s   (target < 3 s)")


@bench.command("trpo")
@click.option("--workers", default=2, show_default=True)
@click.option("--seed", default=0, show_default=True)
@click.option("--json", "as_json", is_flag=True)
def bench_trpo_cmd(workers: int, seed: int, as_json: bool) -> None:
    """One TRPO iteration on our environment: sampling time vs update time."""
    import json

    from roach_design.bench import bench_trpo

    res = bench_trpo(workers, seed)
    if as_json:
        click.echo(json.dumps(res))
        return
    click.echo(f"sampling {res['sample_s']:.2f} s, update {res['update_s']:.3f} s "
               f"({res['update_fraction']:.1%} of the iteration; target < 10%)")


@bench.command("trial")
@click.option("--spec", "spec_path", default="studies/magnets-and-tether.toml", show_default=True)
@click.option("--json", "as_json", is_flag=True)
def bench_trial_cmd(spec_path: str, as_json: bool) -> None:
    """One trial at the spec's budget: build, fine-tune and evaluation time, trials per hour."""
    import json

    from roach_design.bench import bench_trial

    res = bench_trial(spec_path)
    if as_json:
        click.echo(json.dumps(res))
        return
    click.echo(f"build {res['build_s']:.1f} s, fine-tune {res['finetune_s']:.1f} s, evaluation {res['eval_s']:.1f} s:"
               f" {res['total_s']:.1f} s a trial, {res['trials_per_hour']:.0f} trials/hour (target <= 90 s)")


@bench.command("scale")
@click.option("--spec", "spec_path", default="studies/quickstart.toml", show_default=True)
@click.option("--trials", default=4, show_default=True, help="trials per configuration")
@click.option("--json", "as_json", is_flag=True)
def bench_scale_cmd(spec_path: str, trials: int, as_json: bool) -> None:
    """Trials per hour with 1 and 2 workers on this machine, and their ratio."""
    import json

    from roach_design.bench import bench_scale

    res = bench_scale(spec_path, trials)
    if as_json:
        click.echo(json.dumps(res))
        return
    click.echo(f"1 worker  {res['trials_per_hour_1']:7.0f} trials/hour")
    click.echo(f"2 workers {res['trials_per_hour_2']:7.0f} trials/hour  (ratio {res['ratio']:.2f})")


@bench.command("pruning")
@click.option("--spec", "spec_path", default="studies/quickstart.toml", show_default=True)
@click.option("--trials", default=8, show_default=True)
@click.option("--good", default=0.5, show_default=True, help="success rate that makes a design good")
def bench_pruning_cmd(spec_path: str, trials: int, good: float) -> None:
    """Pruning on vs off: trials per hour and good designs per hour, same spec and seed."""
    import json

    from roach_design.bench import bench_pruning

    click.echo(json.dumps(bench_pruning(spec_path, trials, good), indent=1))


if __name__ == "__main__":
    main()
