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
def train_base_cmd(curriculum, out_dir, seed, workers, batch_actions, init_log_std) -> None:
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
    train_base(out_dir, curriculum, cfg, workers=workers, progress=show)
    click.echo(f"checkpoint: {out_dir}")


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


if __name__ == "__main__":
    main()
