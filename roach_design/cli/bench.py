"""``bench``: speed and memory targets, measured as ratios within one run."""

from __future__ import annotations

import inspect
import json
from dataclasses import replace
from pathlib import Path

import click

from policies.checkpoint import check
from policies.finetune_task import FineTuneTask
from policies.trpo import TRPOConfig
from roach_design.bench import (
    BATCH_TARGET_S,
    RATIO_TARGET,
    bench_contacts,
    bench_controller,
    bench_finetune,
    bench_mechanism,
    bench_premise,
    bench_pruning,
    bench_scale,
    bench_sim,
    bench_trial,
    bench_trpo,
    bench_trpo_gym,
    compare_panels,
    load_panel,
    pool_draws,
)
from roach_design.cli.common import BATCH, EPISODES, SEED, TRIALS, WORKERS, finetune_max_kl_option, given
from roach_design.core import checks
from roach_design.core.errors import OptionError
from roach_design.core.limits import MAX_BATCH_ACTIONS, MAX_EPISODES, MAX_ITERATIONS, MAX_SEED, SAMPLING_WORKERS
from roach_design.core.machine import machine
from search.spec import load_spec


def _json(res: dict, indent: int | None = None) -> str:
    """A bench result with the machine it ran on: its numbers hold for that machine class."""
    return json.dumps({**res, "machine": machine()}, indent=indent)


@click.group()
def bench() -> None:
    """Speed and memory benchmarks (ratios measured in one run)."""


@bench.command("sim")
@click.option("--actions", default=TRPOConfig.batch_actions, show_default=True, type=BATCH,
              help="actions in the sampled batch")
@click.option("--workers", default=SAMPLING_WORKERS, show_default=True, type=WORKERS, help="worker processes")
@click.option("--seed", default=0, show_default=True, type=SEED)
@click.option("--json", "as_json", is_flag=True, help="print one JSON object")
def bench_sim_cmd(actions: int, workers: int, seed: int, as_json: bool) -> None:
    """Raw mj_step vs environment sampling throughput with a policy in the loop."""
    res = bench_sim(actions, workers, seed)
    if as_json:
        click.echo(_json(res))
        return
    click.echo(f"raw mj_step      {res['raw_steps_per_s']:>10,.0f} physics steps/s ({workers} workers)")
    click.echo(f"env + policy     {res['env_steps_per_s']:>10,.0f} physics steps/s")
    click.echo(f"ratio            {res['ratio']:>10.2f}   (target >= {RATIO_TARGET})")
    click.echo(f"{res['batch_actions_target']:,}-action batch {res['batch_wall_s_per_batch']:8.2f} s   "
               f"(target <= {BATCH_TARGET_S} s)")


@bench.command("trpo")
@click.option("--workers", default=SAMPLING_WORKERS, show_default=True, type=WORKERS)
@click.option("--seed", default=0, show_default=True, type=SEED)
@click.option("--gym", "gym_id", default=None, help="a Gymnasium task, e.g. InvertedDoublePendulum-v5: "
              "this TRPO beside sb3-contrib's (pip install '.[peer]')")
@click.option("--steps", default=100_000, show_default=True, type=click.IntRange(2048, 10_000_000))
@click.option("--seeds", default=3, show_default=True, type=click.IntRange(1, 20))
@click.option("--json", "as_json", is_flag=True)
def bench_trpo_cmd(workers: int, seed: int, gym_id: str | None, steps: int, seeds: int, as_json: bool) -> None:
    """One TRPO iteration on our environment (sampling vs update time), or --gym: against sb3-contrib."""
    if gym_id is not None:
        try:
            import gymnasium
            import sb3_contrib  # noqa: F401
        except ImportError as exc:
            need = f"--gym needs the optional peer packages ({exc.name}): pip install '.[peer]'"
            raise click.UsageError(need) from None
        try:  # before any training: an unknown id would otherwise end in gymnasium's traceback
            gymnasium.spec(gym_id)
        except gymnasium.error.Error as exc:
            raise click.BadParameter(f"{gym_id!r}: a registered Gymnasium task id, e.g. InvertedDoublePendulum-v5 "
                                     f"or Hopper-v5 ({exc})", param_hint="'--gym'") from None
        res = bench_trpo_gym(gym_id, steps, seeds)
        if as_json:
            click.echo(_json(res))
            return
        for r in res["seeds"]:
            click.echo(f"seed {r['seed']}: ours {r['ours_return']:8.1f} in {r['ours_s']:5.0f} s "
                       f"({r['ours_actions']:,} actions)   sb3-contrib {r['peer_return']:8.1f} in "
                       f"{r['peer_s']:5.0f} s ({r['peer_actions']:,})   "
                       f"(ours with its obs normaliser {r['ours_norm_return']:8.1f} in {r['ours_norm_s']:5.0f} s)")
        click.echo(f"mean: ours {res['ours_return']:.1f}, sb3-contrib {res['peer_return']:.1f} (ratio "
                   f"{res['return_ratio']:.2f}, target >= 0.9); wall time ratio {res['time_ratio']:.2f} (target <= 1); "
                   f"ours with its obs normaliser {res['ours_norm_return']:.1f}")
        return
    res = bench_trpo(workers, seed)
    if as_json:
        click.echo(_json(res))
        return
    click.echo(f"sampling {res['sample_s']:.2f} s, update {res['update_s']:.3f} s "
               f"({res['update_fraction']:.1%} of the iteration; target < 10%)")


@bench.command("trial")
@click.option("--spec", "spec_path", default="studies/magnets-and-tether.toml", show_default=True)
@click.option("--json", "as_json", is_flag=True)
def bench_trial_cmd(spec_path: str, as_json: bool) -> None:
    """One trial at the spec's budget: build, fine-tune and evaluation time, trials per hour."""
    res = bench_trial(spec_path)
    if as_json:
        click.echo(_json(res))
        return
    click.echo(f"build {res['build_s']:.1f} s, fine-tune {res['finetune_s']:.1f} s, evaluation {res['eval_s']:.1f} s:"
               f" {res['total_s']:.1f} s a trial, {res['trials_per_hour']:.0f} trials/hour (target <= 90 s)")
    click.echo(f"confirmation of one design {res['confirm_s']:.0f} s: {res['confirmed_designs_per_hour']:.1f} "
               "confirmed designs/hour")


@bench.command("finetune")
@click.option("--panel", default="studies/panel.toml", show_default=True, type=click.Path(dir_okay=False))
@click.option("--policy", "policy_dir", default="policies/base", show_default=True, type=click.Path())
@click.option("--episodes", default=200, show_default=True, type=EPISODES)
@click.option("--seed", default=0, show_default=True, type=SEED)
@click.option("--finetune-seed", default=FineTuneTask.seed, show_default=True, type=SEED,
              help="seed of each design's fine-tune (its budget and horizon stay a trial's); "
                   "--seed picks the episodes")
@finetune_max_kl_option
@click.option("--spec", "spec_path", type=click.Path(dir_okay=False),
              help="a study spec: fine-tune and evaluate as its trials do (its base policy, budget, seed, KL, "
                   "fixed fields, arena conditions and per-episode physics); --policy, --finetune-seed and "
                   "--max-kl, if given, override")
@click.option("--workers", default=SAMPLING_WORKERS, show_default=True, type=WORKERS)
@click.option("--json", "as_json", is_flag=True)
@click.pass_context
def bench_finetune_cmd(ctx, panel, policy_dir, episodes, seed, finetune_seed, max_kl, spec_path, workers,
                       as_json) -> None:
    """Does the per-design fine-tune help? Zero-shot vs fine-tuned on a panel of designs, paired."""

    load_panel(panel)
    task = FineTuneTask(seed=finetune_seed, max_kl=max_kl)
    policy_field = "--policy"
    if spec_path is not None:
        spec = load_spec(spec_path)
        task = replace(spec.finetune_task(), **({"seed": finetune_seed} if given(ctx, "finetune_seed") else {}),
                       **({"max_kl": max_kl} if given(ctx, "max_kl") else {}))
        if not given(ctx, "policy_dir"):  # the trials' base policy, named by the spec's field if it is broken
            policy_dir, policy_field = str(spec.base_policy_dir), "study.base_policy"
    check(policy_dir, policy_field)
    res = bench_finetune(panel, policy_dir, episodes, seed, workers, task, spec=spec_path)
    if as_json:
        click.echo(_json(res))
        return
    click.echo(f"{'design':<22} {'zero-shot':>9} {'tuned':>7} {'diff':>7}  {'paired 95% CI':<17} {'p':>7} {'s':>5}")
    for r in res["designs"]:
        click.echo(f"{r['design']:<22} {r['zero_shot']:9.1%} {r['fine_tuned']:7.1%} {r['difference']:+7.1%}  "
                   f"{r['ci95'][0]:+.1%} to {r['ci95'][1]:+.1%}  {r['mcnemar_p']:7.3f} {r['finetune_s']:5.0f}")
    if "task" in res:
        t, f = res["task"], res["finetune"]
        drawn = ", ".join(f"{n} {lo:g}-{hi:g}" for n, lo, hi in f["randomize"])
        click.echo(f"as {res['spec']}'s trials: {f['iterations']} x {f['batch_actions']:,} actions, "
                   f"{f['scenario']} task, {f['horizon_s']:g} s, {len(t['conditions'])} conditions "
                   f"({'; '.join(t['conditions'])})" + (f", physics drawn per episode ({drawn})" if drawn else ""))
    for name, other in res["same_as"].items():  # the panel mean is over the designs run, not these
        why = "under this task (the fields it changes are the task's)" if "task" in res else "(the same fields)"
        click.echo(f"{name}: the same as {other} {why}, so not run again")
    click.echo(f"{res['episodes']} episodes of seed {res['seed']} a design, fine-tune seed {res['finetune']['seed']}, "
               f"KL {res['finetune']['max_kl']:g}: "
               f"mean difference {res['mean_difference']:+.1%} [{res['mean_ci95'][0]:+.1%}, "
               f"{res['mean_ci95'][1]:+.1%}], McNemar p {res['mean_mcnemar_p']:.2g} (target >= +5 points), "
               "significantly worse: "
               f"{', '.join(res['significantly_worse']) or 'none'}; slowest fine-tune {res['max_finetune_s']:.0f} s "
               f"(target <= 60 s)")
    shared = min(res["finetune"]["iterations"], res["episodes"]) if res["seed"] == res["finetune"]["seed"] else 0
    if shared:  # path_seed(s, i) == path_seed(s, i, 0, 0): roach_design.core.seeding
        click.echo(f"note: --seed equals the fine-tune seed, so episodes 0-{shared - 1} start where each fine-tune "
                   "iteration's first training path started; another --seed keeps every episode apart from training")


def _read_runs(paths: list[str], where: str) -> list[dict]:
    """Files 'bench finetune --json' wrote, each checked for the shape its readers rely on;
    ``where`` names the argument, the file is the value (as '--spec' reports a bad file)."""
    runs = []
    for path in paths:
        try:
            run = json.loads(Path(path).read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise OptionError(where, path, f"the JSON 'bench finetune --json' prints ({exc})") from exc
        shaped = isinstance(run, dict) and isinstance(run.get("designs"), list)
        if not (shaped and isinstance(run.get("finetune"), dict)):
            raise OptionError(where, path, "the JSON object 'bench finetune --json' prints, with its "
                              f"'designs' list and 'finetune' task (this file holds a {type(run).__name__})")
        _check_run(path, run)
        runs.append(run)
    return runs


def _budget(f: dict) -> str:
    kl = f"KL {f['max_kl']:g}" if "max_kl" in f else "KL not recorded"
    return f"seed {f['seed']}, {kl}, {f['iterations']} x {f['batch_actions']}"


def _check_run(path: str, run: dict) -> None:
    """What the readers rely on, field by field, so a hand-edited run is refused by the
    field (named under its file, as the pooling names them) and not met as a traceback."""
    def at(field: str) -> str:
        return f"{path}: {field}"

    checks.text(at("policy"), run.get("policy"), error=OptionError)
    checks.integer(at("seed"), run.get("seed"), 0, MAX_SEED, OptionError)
    episodes = checks.integer(at("episodes"), run.get("episodes"), 1, MAX_EPISODES, OptionError)
    f = run["finetune"]
    checks.integer(at("finetune.seed"), f.get("seed"), 0, MAX_SEED, OptionError)
    checks.integer(at("finetune.iterations"), f.get("iterations"), 0, MAX_ITERATIONS, OptionError)
    checks.integer(at("finetune.batch_actions"), f.get("batch_actions"), 1, MAX_BATCH_ACTIONS, OptionError)
    if "max_kl" in f:  # absent from runs made before the fine-tune had a trust region of its own
        checks.number(at("finetune.max_kl"), f["max_kl"], 0.0, 1.0, low_open=True, error=OptionError)
    for i, d in enumerate(run["designs"]):
        if not (isinstance(d, dict) and isinstance(d.get("design"), str)):
            raise OptionError(at(f"designs[{i}]"), d, "an object with its 'design' name")
        for key in ("zero_shot", "fine_tuned", "difference"):  # the rates, where written (outcomes suffice)
            if key in d:
                checks.number(at(f"designs.{d['design']}.{key}"), d[key], -1.0, 1.0, error=OptionError)
        for key in ("zero_shot_outcomes", "fine_tuned_outcomes"):
            v = d.get(key)
            if v is not None and not (isinstance(v, str) and len(v) == episodes and set(v) <= {"0", "1"}):
                raise OptionError(at(f"designs.{d['design']}.{key}"), v,
                                  f"a string of {episodes} 0s and 1s, one an episode")
        if "difference" in d and d.get("zero_shot_outcomes") and d.get("fine_tuned_outcomes"):
            # a draw's mean reads the difference, its interval the outcomes: they must be one fact
            kept = (d["fine_tuned_outcomes"].count("1") - d["zero_shot_outcomes"].count("1")) / episodes
            if abs(kept - d["difference"]) > 1e-9:
                raise OptionError(at(f"designs.{d['design']}.difference"), d["difference"],
                                  f"the difference its outcomes give ({kept:+.4f})")


@bench.command("compare")
@click.argument("a_path", metavar="A.json", type=click.Path(exists=True, dir_okay=False))
@click.argument("b_path", metavar="B.json", type=click.Path(exists=True, dir_okay=False))
@click.option("--json", "as_json", is_flag=True)
def bench_compare_cmd(a_path: str, b_path: str, as_json: bool) -> None:
    """Two 'bench finetune --json' runs on the same episodes, paired: B's fine-tuned minus A's."""
    res = compare_panels(*_read_runs([a_path], "A.json"), *_read_runs([b_path], "B.json"), a_name=a_path, b_name=b_path)
    if as_json:
        click.echo(json.dumps(res))
        return
    fa, fb = res["a"]["finetune"], res["b"]["finetune"]
    shown = ("seed", "max_kl", "iterations", "batch_actions")
    differ = [k for k in sorted(set(fa) | set(fb)) if k not in shown and fa.get(k) != fb.get(k)]
    # what else tells them apart; a field a run lacks is one its fine-tune left as it was and did not write
    label = {k: ", ".join([_budget(res[k]["finetune"]),
                           *(f"{n} {res[k]['finetune'].get(n, 'not recorded')}" for n in differ)])
             for k in "ab"}
    click.echo(f"A = {a_path} (fine-tune {label['a']})\nB = {b_path} (fine-tune {label['b']})")
    click.echo(f"{'design':<22} {'A tuned':>8} {'B tuned':>8} {'B - A':>7}  {'paired 95% CI':<17} {'p':>7}")
    for r in res["designs"] + [{"design": "pooled", **res["pooled"]}]:
        rates = (f"{r['a_fine_tuned']:8.1%} {r['b_fine_tuned']:8.1%}" if "a_fine_tuned" in r
                 else f"{'':8} {'':8}")
        click.echo(f"{r['design']:<22} {rates} {r['difference']:+7.1%}  "
                   f"{r['ci95'][0]:+.1%} to {r['ci95'][1]:+.1%}  {r['mcnemar_p']:7.3f}")
    click.echo(f"{res['episodes']} episodes of seed {res['seed']} a design, paired per episode; pooled over "
               f"{res['pooled']['episodes']} episodes")


@bench.command("draws")
@click.argument("paths", metavar="RUN.json...", nargs=-1, required=True,
                type=click.Path(exists=True, dir_okay=False))
@click.option("--json", "as_json", is_flag=True)
def bench_draws_cmd(paths: tuple[str, ...], as_json: bool) -> None:
    """Several 'bench finetune --json' runs of one fine-tune, each with its own --seed and --finetune-seed:
    the panel mean over the draws with a t interval, which holds the fine-tune seed's spread as well
    as the episodes' (one run's interval holds its episodes only)."""
    res = pool_draws(_read_runs(list(paths), "RUN.json"), list(paths))
    if as_json:
        click.echo(json.dumps(res))
        return
    task = ", ".join(f"{k} {v}" for k, v in res["finetune"].items() if k in ("max_kl", "iterations", "batch_actions"))
    click.echo(f"{len(paths)} draws of one fine-tune ({task}) from {res['policy']}, "
               f"{res['episodes']} episodes a design" + (f", as {res['spec']}'s trials" if "spec" in res else ""))
    click.echo(f"{'run':<60} {'seed':>4} {'ft seed':>7} {'panel mean':>10}  within the draw")
    for d in res["draws"]:
        within = f"[{d['mean_ci95'][0]:+.1%}, {d['mean_ci95'][1]:+.1%}]" if d["mean_ci95"] else "(no outcomes)"
        click.echo(f"{d['run']:<60} {d['seed']:>4} {d['finetune_seed']:>7} {d['mean_difference']:+10.1%}  {within}")

    def t_ci(r: dict, sep: str = " to ") -> str:  # None: draws that agree exactly, whose spread gives none
        return "no spread: none" if r["ci95"] is None else f"{r['ci95'][0]:+.1%}{sep}{r['ci95'][1]:+.1%}"

    def within(r: dict) -> str:  # the draws' own episode noise, the floor of the spread the interval uses
        return "-" if r.get("within_sd") is None else f"{r['within_sd']:.1%}"

    click.echo(f"{'design':<22} {'mean over draws':>15}  {'t 95% CI':<19} {'sd between draws':>16} "
               f"{'within a draw':>13}")
    for r in res["designs"] + [{"design": "panel mean", **res["mean"]}]:
        click.echo(f"{r['design']:<22} {r['mean']:+15.1%}  {t_ci(r):<18} {r['sd']:16.1%} {within(r):>13}")
    m = res["mean"]
    p = "" if m["p"] is None else f", p {m['p']:.2g}"
    floored = (f", below the draws' own episode noise {m['within_sd']:.1%}, which the interval uses instead"
               if m.get("within_sd") is not None and m["within_sd"] > m["sd"] else "")
    click.echo(f"panel mean over {m['draws']} draws {m['mean']:+.1%} [{t_ci(m, ', ')}] "
               f"(t, {m['draws'] - 1} df){p}; between-draw sd {m['sd']:.1%}{floored} (target >= +5 points)")


@bench.command("scale")
@click.option("--spec", "spec_path", default="studies/quickstart.toml", show_default=True)
@click.option("--trials", default=4, show_default=True, type=TRIALS, help="trials per configuration")
@click.option("--json", "as_json", is_flag=True)
def bench_scale_cmd(spec_path: str, trials: int, as_json: bool) -> None:
    """Trials per hour with 1 and 2 workers on this machine, and their ratio."""
    res = bench_scale(spec_path, trials)
    if as_json:
        click.echo(_json(res))
        return
    click.echo(f"1 worker  {res['trials_per_hour_1']:7.0f} trials/hour")
    click.echo(f"2 workers {res['trials_per_hour_2']:7.0f} trials/hour  (ratio {res['ratio']:.2f})")


@bench.command("pruning")
@click.option("--spec", "spec_path", default="studies/quickstart.toml", show_default=True)
@click.option("--trials", default=30, show_default=True, type=TRIALS)
@click.option("--top", default=3, show_default=True, type=click.IntRange(1, 100))
def bench_pruning_cmd(spec_path: str, trials: int, top: int) -> None:
    """Would pruning have thrown away a top design? Every pruned design re-run to the end."""
    load_spec(spec_path)
    click.echo(_json(bench_pruning(spec_path, trials, top), indent=1))


@bench.command("contacts")
@click.option("--episodes", default=20, show_default=True, type=EPISODES)
@click.option("--seed", default=0, show_default=True, type=SEED)
def bench_contacts_cmd(episodes: int, seed: int) -> None:
    """Leg penetration into floor and step, shell-shell overlap (p50, p99, max) in scripted climbs."""
    click.echo(_json(bench_contacts(episodes, seed), indent=1))


@bench.command("premise")
@click.option("--episodes", default=200, show_default=True, type=EPISODES)
@click.option("--seed", default=0, show_default=True, type=SEED)
def bench_premise_cmd(episodes: int, seed: int) -> None:
    """A lone robot and the unconnected pair on the 5 cm step: both should (almost) never climb."""
    click.echo(_json(bench_premise(episodes, seed), indent=1))


def _scripted_search(name: str, run, doc: str) -> None:
    """One command per scripted-climber search: the same options, their defaults read from ``run``."""
    default = {k: p.default for k, p in inspect.signature(run).parameters.items()}

    @bench.command(name, help=doc)
    @click.option("--trials", default=default["trials"], show_default=True, type=TRIALS)
    @click.option("--episodes", default=default["episodes"], show_default=True, type=EPISODES,
                  help="screening episodes per trial")
    @click.option("--confirm-episodes", default=default["confirm_episodes"], show_default=True, type=EPISODES)
    @click.option("--seed", default=default["seed"], show_default=True, type=SEED)
    def cmd(trials: int, episodes: int, confirm_episodes: int, seed: int) -> None:
        click.echo(_json(run(trials, episodes, confirm_episodes, seed), indent=1))


_scripted_search("mechanism", bench_mechanism,
                 "The search behind the default mechanism: TPE with the scripted climber, then a paired confirmation.")
_scripted_search("controller", bench_controller,
                 "The scripted climber's gains: TPE on the default design, then a paired confirmation.")
