"""``evaluate``: seeded episodes, the paper's Table 4.1 and primitive I's map."""

from __future__ import annotations

import json
from pathlib import Path

import click

from roach_design.cli.common import (
    EPISODES,
    HORIZON,
    SEED,
    WORKERS,
    Finite,
    actor_options,
    design_option,
    given,
    load_actor,
    load_design,
    obstacle_option,
    out_dir_option,
)
from roach_design.core.limits import SAMPLING_WORKERS
from roach_design.core.machine import machine
from roach_design.core.task import PAPER_BACK_START_XY_M, obstacle_name
from roach_design.evaluation.evaluate import (
    DEFAULT_EPISODES,
    DEFAULT_SEED,
    TABLE_HORIZON_S,
    evaluate,
    evaluate_table,
    paired,
    primitive_i_map,
    write_result,
)


@click.group("evaluate", invoke_without_command=True)
@click.pass_context
@actor_options
@click.option("--scenario", default="full", show_default=True, type=click.Choice(["full", "I", "II", "III"]))
@obstacle_option
@click.option("--start-x", type=Finite(-1.0, 1.0), default=None,
              help=f"primitive I: back robot's x2 (m) [default {PAPER_BACK_START_XY_M[0]}]")
@click.option("--start-y", type=Finite(-1.0, 1.0), default=None,
              help=f"primitive I: back robot's y2 (m) [default {PAPER_BACK_START_XY_M[1]}]")
@click.option("--episodes", default=DEFAULT_EPISODES, show_default=True, type=EPISODES)
@click.option("--horizon", type=HORIZON, default=None, help="seconds (default 30 full, 10 I, 15 II/III)")
@click.option("--seed", default=DEFAULT_SEED, show_default=True, type=SEED)
@click.option("--workers", default=SAMPLING_WORKERS, show_default=True, type=WORKERS)
@out_dir_option(required=False, help="folder for the results")
@click.option("--json", "as_json", is_flag=True, help="print the summary as JSON")
def evaluate_cmd(ctx, policy_dir, controller, design_path, scenario, obstacle, start_x, start_y, episodes, horizon,
                 seed, workers, out_dir, as_json) -> None:
    """Run seeded episodes on both cores: outcomes, success rate, transition probabilities.

    Sub-commands: ``table`` (the paper's Table 4.1) and ``map`` (primitive I, Figure 4.2).
    """
    if ctx.invoked_subcommand is not None:
        _refuse_group_options(ctx)
        return
    design = load_design(design_path, obstacle)
    actor = load_actor(policy_dir, controller)
    start_xy = None
    if start_x is not None or start_y is not None:
        x0, y0 = PAPER_BACK_START_XY_M
        start_xy = (start_x if start_x is not None else x0, start_y if start_y is not None else y0)
    result = evaluate(actor, design, scenario, episodes, seed, horizon, start_xy, workers)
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
    if s["transitions"]:  # Table 4.1's entries: each way out of a state, over the exits the episodes make
        click.echo("  transitions (of the exits from each state; an episode may leave one more than once):")
        for tr in s["transitions"]:
            lo, hi = tr["ci95"]
            click.echo(f"    {tr['from'] + ' -> ' + tr['to']:<24} {tr['probability']:.3f} [{lo:.2f}, {hi:.2f}]"
                       f"  ({tr['count']} exit{'' if tr['count'] == 1 else 's'})")


def _refuse_group_options(ctx: click.Context) -> None:
    """Options before a sub-command belong to the group, which click would drop: the sub-command
    would run on its defaults, so stop and say where they go."""
    sub = ctx.command.get_command(ctx, ctx.invoked_subcommand)
    before = [p.opts[0] for p in ctx.command.params if given(ctx, p.name)]
    if not before:
        return
    theirs = {o for p in sub.params for o in getattr(p, "opts", ())}
    movable, foreign = [o for o in before if o in theirs], [o for o in before if o not in theirs]
    advice = []
    if movable:
        advice.append(f"put {', '.join(movable)} after it (roach-design evaluate {sub.name} {' '.join(movable)} ...)")
    if foreign:
        advice.append(f"'{sub.name}' has no {', '.join(foreign)}")
    raise click.UsageError(f"{', '.join(before)} given before '{sub.name}', which reads only the options after it: "
                           + "; ".join(advice))


def _batch_options(f):
    for opt in reversed([
        click.option("--episodes", default=DEFAULT_EPISODES, show_default=True, type=EPISODES,
                     help="episodes per obstacle or position"),
        click.option("--seed", default=DEFAULT_SEED, show_default=True, type=SEED),
        click.option("--workers", default=SAMPLING_WORKERS, show_default=True, type=WORKERS),
        out_dir_option(),
    ]):
        f = opt(f)
    return actor_options(f)


@evaluate_cmd.command("table")
@_batch_options
@click.option("--horizon", type=HORIZON, default=TABLE_HORIZON_S, show_default=True,
              help="seconds an episode may take (an episode still pitched up at its end is left out of the rows)")
def evaluate_table_cmd(policy_dir, controller, design_path, episodes, seed, workers, out_dir, horizon) -> None:
    """The paper's Table 4.1: slopes of 20-50 deg and steps of 3-6 cm, beside its numbers."""
    design = load_design(design_path)
    evaluate_table(load_actor(policy_dir, controller), design, episodes, seed, out_dir, workers, horizon)
    click.echo((Path(out_dir) / "table.md").read_text())


@evaluate_cmd.command("compare")
@click.option("--policy", "policy_dir", required=True, type=click.Path(), help="the policy under test")
@click.option("--against", "against_dir", required=True, type=click.Path(), help="the policy it is compared with")
@design_option()
@click.option("--scenario", default="full", show_default=True, type=click.Choice(["full", "I", "II", "III"]))
@obstacle_option
@click.option("--episodes", default=200, show_default=True, type=EPISODES, help="episodes per seed")
@click.option("--seed", "seeds", default=(DEFAULT_SEED,), show_default=True, type=SEED, multiple=True,
              help="repeat to pool seeds: --seed 0 --seed 1 --seed 2 (each seed's episodes are distinct)")
@click.option("--workers", default=SAMPLING_WORKERS, show_default=True, type=WORKERS)
@click.option("--json", "as_json", is_flag=True)
def evaluate_compare_cmd(policy_dir, against_dir, design_path, scenario, obstacle, episodes, seeds, workers,
                         as_json) -> None:
    """Two policies on the same seeded episodes: each success rate, and the paired difference.

    With several seeds, each seed's comparison is printed and then the pooled one: one
    paired test over all their episodes (its discordant counts are what it pools).
    """
    if len(set(seeds)) != len(seeds):
        raise click.BadParameter(f"{list(seeds)}: each seed once (a repeated seed repeats its episodes)",
                                 param_hint="'--seed'")
    design = load_design(design_path, obstacle)
    a_actor, b_actor = load_actor(policy_dir, None), load_actor(against_dir, None)
    runs = [(evaluate(a_actor, design, scenario, episodes, s, workers=workers),
             evaluate(b_actor, design, scenario, episodes, s, workers=workers)) for s in seeds]

    def row(c: dict, seed: int | list[int]) -> dict:
        return {"scenario": scenario, "obstacle": obstacle_name(design), "episodes": c["episodes"], "seed": seed,
                "policy": policy_dir,
                "against": against_dir, "policy_success": c["a_success"], "policy_ci95": c["a_ci95"],
                "against_success": c["b_success"], "against_ci95": c["b_ci95"], "difference": c["difference"],
                "paired_ci95": c["paired_ci95"], "mcnemar_p": c["mcnemar_p"],
                "policy_only": c["a_only"], "against_only": c["b_only"]}

    rows = [row(paired(a, b), s) for s, (a, b) in zip(seeds, runs, strict=True)]
    if len(seeds) > 1:
        rows.append(row(paired([a for a, _ in runs], [b for _, b in runs]), list(seeds)))
    if as_json:
        out = rows[0] if len(rows) == 1 else {**rows[-1], "per_seed": rows[:-1]}
        click.echo(json.dumps({**out, "machine": machine()}))
        return
    for out in rows:
        where = f"seed {out['seed']}" if isinstance(out["seed"], int) else \
            "pooled over seeds " + ", ".join(map(str, out["seed"]))
        click.echo(f"{where}, {out['episodes']} episodes on {out['obstacle']}:")
        for name, key in ((policy_dir, "policy"), (against_dir, "against")):
            lo, hi = out[f"{key}_ci95"]
            click.echo(f"  {name}: {out[f'{key}_success']:.1%} (95% CI {lo:.1%} to {hi:.1%})")
        lo, hi = out["paired_ci95"]
        click.echo(f"  difference {out['difference']:+.1%} (paired 95% CI {lo:+.1%} to {hi:+.1%}, McNemar p = "
                   f"{out['mcnemar_p']:.2g}; discordant: {out['policy_only']} episodes succeeded only for "
                   f"{policy_dir}, {out['against_only']} only for {against_dir})")


@evaluate_cmd.command("map")
@_batch_options
def evaluate_map_cmd(policy_dir, controller, design_path, episodes, seed, workers, out_dir) -> None:
    """Primitive I's success map over the back robot's start positions (Figure 4.2)."""
    design = load_design(design_path)
    points = primitive_i_map(load_actor(policy_dir, controller), design, episodes, seed, out_dir, workers)
    for p in points:
        click.echo(f"  ({p['x2']:+.2f}, {p['y2']:+.2f})  {p['success_rate']:.2f}")
