"""Evaluation outputs: the paper's table, the primitive I map, pictures, clear refusals."""

from __future__ import annotations

import hashlib
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from point_mass import PointMass

from policies import checkpoint
from policies.trpo import TRPO
from roach_design.core.design import Design
from roach_design.core.errors import CheckpointError
from roach_design.evaluation.evaluate import (
    TABLE_OBSTACLES,
    evaluate,
    evaluate_table,
    primitive_i_map,
    summarize,
    write_result,
)
from roach_design.evaluation.stats import wilson_interval
from roach_design.sim.env import ACT_DIM, OBS_DIM
from roach_design.sim.sampling import Path as Episode
from roach_design.sim.scripted import ScriptedClimber
from search.spec import load_spec


def _png_ok(path) -> bool:
    return path.exists() and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 2000


def test_table_has_every_obstacle_and_the_papers_numbers(tmp_path) -> None:
    summaries = evaluate_table(ScriptedClimber(), Design(), episodes=2, seed=1, out_dir=tmp_path, workers=0,
                               horizon_s=4.0)
    assert list(summaries) == TABLE_OBSTACLES
    md = (tmp_path / "table.md").read_text()
    assert "| Pitched Up | Success |" in md and "0.52" in md and "slope:50" in md  # the paper's 5 cm figure
    assert "up to 4 s each" in md and "| (horizon) | unresolved |" in md
    csv = pd.read_csv(tmp_path / "table.csv")
    assert set(csv["obstacle"]) == set(TABLE_OBSTACLES) and len(csv) == 8 * 8 + 8
    # the last row: episodes censored at the horizon (no exit), from the episodes' own outcomes
    left = csv[csv["from"] == "(horizon)"].set_index("obstacle")["count"]
    for obstacle, s in summaries.items():
        ended = sum(s["outcome_counts"][k] for k in ("Success", "Flip Over", "Lateral"))
        assert left[obstacle] == s["episodes"] - ended
    assert left.sum() > 0  # 4 s is too short for the scripted climber to finish every episode
    for obstacle in TABLE_OBSTACLES:
        assert _png_ok(tmp_path / f"transitions_{obstacle.replace(':', '_')}.png")


def test_a_transitions_interval_takes_the_exits_of_one_episode_as_one_cluster() -> None:
    def episode(states: list[str]) -> Episode:
        return Episode(0, np.zeros((1, 1)), np.zeros((0, 1)), np.zeros(0), True,
                       {"states": states, "outcome": states[-1]})

    # 10 episodes that fall back from pitched up four times and then flip, 10 that climb at once:
    # 60 exits from Pitched Up, of which 10 climb, but only 20 episodes' worth of evidence
    loop = ["Aligned", "Pitched Up"] * 5 + ["Flip Over"]
    s = summarize([episode(loop)] * 10 + [episode(["Aligned", "Pitched Up", "Success"])] * 10, "II")
    t = next(t for t in s["transitions"] if (t["from"], t["to"]) == ("Pitched Up", "Success"))
    assert t["count"] == 10 and t["probability"] == pytest.approx(10 / 60)
    naive = wilson_interval(10, 60)
    assert t["ci95"][0] < naive[0] and t["ci95"][1] > naive[1]


def test_primitive_i_map_and_pictures(tmp_path) -> None:
    points = primitive_i_map(ScriptedClimber(), Design(), episodes=2, seed=0, out_dir=tmp_path, workers=0,
                             positions=[(-0.15, 0.0), (-0.3, 0.05)])
    assert [(p["x2"], p["y2"]) for p in points] == [(-0.15, 0.0), (-0.3, 0.05)]
    assert all(0 <= p["success_rate"] <= 1 for p in points)
    assert _png_ok(tmp_path / "primitive_I_map.png")
    result = evaluate(ScriptedClimber(), Design(), "III", episodes=3, seed=2, workers=0)
    files = write_result(result, tmp_path / "run")
    assert _png_ok(files["transitions"]) and _png_ok(files["time_to_success"])
    df = pd.read_parquet(files["episodes"])
    assert df["seed"].tolist() == [p.seed for p in result.paths] and df["states"].map(len).min() >= 1
    assert json.loads(files["summary"].read_text())["success_ci95"][0] <= result.summary["success_rate"]


def test_primitive_i_counts_alignment_as_its_goal() -> None:
    result = evaluate(ScriptedClimber(), Design(), "I", episodes=3, seed=0, start_xy=(-0.15, 0.0), workers=0)
    assert result.summary["goal"] == "Aligned"
    aligned = sum("Aligned" in p.info["states"] for p in result.paths)
    assert result.summary["successes"] == aligned


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "roach_design.cli", *args], capture_output=True, text=True, cwd=cwd)


def test_policy_folders_that_are_not_checkpoints_are_refused(tmp_path) -> None:
    res = _cli("evaluate", "--policy", str(tmp_path), "--episodes", "1", cwd=tmp_path)
    assert res.returncode == 2 and "checkpoint folder" in res.stderr and "Traceback" not in res.stderr
    torch.manual_seed(0)
    checkpoint.save(TRPO(PointMass.obs_dim, PointMass.act_dim), tmp_path / "pm")
    res = _cli("evaluate", "--policy", str(tmp_path / "pm"), "--episodes", "1", cwd=tmp_path)
    assert res.returncode == 2 and "40 observations" in res.stderr and "has 4" in res.stderr
    res = _cli("evaluate", "--controller", "scripted", "--obstacle", "wall:3", "--episodes", "1", cwd=tmp_path)
    assert res.returncode == 2 and "--obstacle" in res.stderr


def test_a_checkpoint_evaluates_the_same_in_one_process_and_on_two_workers(tmp_path) -> None:
    from roach_design.sim.env import ACT_DIM, OBS_DIM

    torch.manual_seed(0)
    checkpoint.save(TRPO(OBS_DIM, ACT_DIM), tmp_path / "ck")
    runs = [_cli("evaluate", "--policy", str(tmp_path / "ck"), "--scenario", "II", "--episodes", "3",
                 "--horizon", "2", "--seed", "4", "--workers", str(w), "--json", cwd=tmp_path) for w in (0, 2)]
    assert runs[0].returncode == 0, runs[0].stderr
    assert json.loads(runs[0].stdout) == json.loads(runs[1].stdout)
    assert np.isfinite(json.loads(runs[0].stdout)["success_rate"])


@pytest.mark.parametrize("scenario", ["full", "I", "II", "III"])
def test_each_scenario_runs(scenario) -> None:
    result = evaluate(ScriptedClimber(), Design(), scenario, episodes=1, seed=0, horizon_s=1.0, workers=0)
    assert result.summary["episodes"] == 1 and 1 <= result.paths[0].length <= 10


def test_primitive_i_start_inside_a_wall_is_refused() -> None:
    from roach_design.core.errors import OptionError

    with pytest.raises(OptionError, match="--start-y"):
        evaluate(ScriptedClimber(), Design(), "I", episodes=1, seed=0, start_xy=(-0.3, 0.1), workers=0)


def test_several_conditions_share_the_episodes_round_robin() -> None:
    """Episode i runs in condition i % n, on the seed it would have had alone."""
    from roach_design.core.task import apply_obstacle
    from roach_design.evaluation.evaluate import evaluate
    from roach_design.sim.scripted import ScriptedClimber

    conds = [apply_obstacle(Design(), "step:0.04"), apply_obstacle(Design(), "step:0.06")]
    mixed = evaluate(ScriptedClimber(), conds[0], "II", 4, 3, 3.0, workers=0, conditions=conds)
    alone = [evaluate(ScriptedClimber(), c, "II", 4, 3, 3.0, workers=0) for c in conds]
    for i, p in enumerate(mixed.paths):
        ref = alone[i % 2].paths[i]
        assert p.seed == ref.seed and np.array_equal(p.rewards, ref.rewards)
    assert "step:0.04 in" in mixed.summary["obstacle"] and "step:0.06 in" in mixed.summary["obstacle"]


def test_paired_compares_the_same_episodes_and_refuses_others() -> None:
    from roach_design.evaluation.evaluate import paired

    a = evaluate(ScriptedClimber(), Design(), "I", episodes=3, seed=0, start_xy=(-0.15, 0.0), horizon_s=3.0, workers=0)
    c = paired(a, a)
    assert c["difference"] == 0.0 and c["mcnemar_p"] == 1.0
    assert c["a_success"] == a.summary["success_rate"] > 0  # primitive I's goal is alignment, not the top
    other = evaluate(ScriptedClimber(), Design(), "I", episodes=3, seed=1, start_xy=(-0.15, 0.0), horizon_s=3.0,
                     workers=0)
    with pytest.raises(ValueError, match="same scenario, seed"):
        paired(a, other)


def test_compare_pools_seeds_into_one_paired_test(tmp_path) -> None:
    """``evaluate compare --seed 0 --seed 1``: each seed's comparison, then one test over all
    their episodes, whose discordant counts are the seeds' summed (what a reader pools)."""
    from click.testing import CliRunner

    from roach_design.cli import main
    from roach_design.sim.env import ACT_DIM, OBS_DIM

    torch.manual_seed(0)
    untrained = checkpoint.save(TRPO(OBS_DIM, ACT_DIM), tmp_path / "untrained")
    dirs = [str(Path(__file__).resolve().parents[1] / "policies" / "clone"), str(untrained)]
    args = ["evaluate", "compare", "--policy", dirs[0], "--against", dirs[1], "--scenario", "I", "--episodes", "2",
            "--workers", "0", "--json"]
    res = CliRunner().invoke(main, [*args, "--seed", "0", "--seed", "1"], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    out = json.loads(res.output)
    per = out["per_seed"]
    assert [r["seed"] for r in per] == [0, 1] and out["seed"] == [0, 1] and out["episodes"] == 4
    for key in ("policy_only", "against_only"):
        assert out[key] == sum(r[key] for r in per)
    assert out["policy_only"] > 0  # the clone aligns where an untrained policy does not: the counts are exercised
    assert out["difference"] == pytest.approx((out["policy_only"] - out["against_only"]) / 4)
    assert out["policy_success"] == pytest.approx(sum(r["policy_success"] for r in per) / 2)
    one = CliRunner().invoke(main, [*args, "--seed", "1"], catch_exceptions=False)
    assert json.loads(one.output)["difference"] == per[1]["difference"]  # a seed's episodes do not depend on the others
    again = CliRunner().invoke(main, [*args, "--seed", "1", "--seed", "1"])
    assert again.exit_code == 2 and "each seed once" in again.output
    assert out["obstacle"] == "step:0.05"  # the design's, unless --obstacle puts it on another
    high = CliRunner().invoke(main, [*args, "--seed", "1", "--obstacle", "step:0.06"], catch_exceptions=False)
    assert json.loads(high.output)["obstacle"] == "step:0.06"
    bad = CliRunner().invoke(main, [*args, "--obstacle", "stair:0.06"])
    assert bad.exit_code != 0 and "--obstacle" in bad.output and "stair:0.06" in bad.output


@pytest.mark.skipif(platform.machine() != "x86_64", reason="OpenBLAS's x86 kernel names")
def test_the_machine_is_written_beside_the_numbers(tmp_path) -> None:
    """OpenBLAS picks its kernels by CPU at run time and they round differently (README
    "Reproducing a number"), so a result records which ones ran, read from OpenBLAS itself."""
    res = evaluate(ScriptedClimber(), Design(), "I", episodes=1, seed=0, horizon_s=1.0, workers=0)
    write_result(res, tmp_path)
    m = json.loads((tmp_path / "summary.json").read_text())["machine"]
    assert m["cpu"] and m["openblas_core"] and m["mujoco"]
    code = "from roach_design.core.machine import machine; print(machine()['openblas_core'])"
    forced = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                            env={**os.environ, "OPENBLAS_CORETYPE": "Sandybridge"})
    assert forced.stdout.strip() == "Sandybridge"
    from click.testing import CliRunner

    from roach_design.cli import main

    bench = CliRunner().invoke(main, ["bench", "sim", "--actions", "50", "--workers", "0", "--json"],
                               catch_exceptions=False)
    assert json.loads(bench.output)["machine"] == m  # a bench's numbers name their machine too


def test_bench_finetune_fine_tunes_each_panel_design_with_the_seed_and_kl_it_is_given(tmp_path, monkeypatch) -> None:
    """`bench finetune --finetune-seed` is a second draw of a trial's fine-tune, `--max-kl` a trial with another
    trust region: both reach every fine-tune and nothing else of the task changes (the budget is cut below only
    to keep the test short)."""
    from dataclasses import replace

    from click.testing import CliRunner

    import roach_design.bench as bench_module
    from roach_design.cli import main

    torch.manual_seed(0)
    checkpoint.save(checkpoint.robot_trpo(), tmp_path / "base")
    panel = tmp_path / "panel.toml"
    panel.write_text('[[design]]\nname = "default"\n[[design]]\nname = "narrow"\n"arena.channel_width_m" = 0.12\n')
    tasks, real = [], bench_module.fine_tune

    def short(policy, design, task, out, **kw):
        tasks.append((design.arena.channel_width_m, task))
        return real(policy, design, replace(task, iterations=1, batch_actions=100, horizon_s=2.0), out, **kw)

    monkeypatch.setattr(bench_module, "fine_tune", short)
    res = CliRunner().invoke(main, ["bench", "finetune", "--panel", str(panel), "--policy", str(tmp_path / "base"),
                                    "--episodes", "1", "--seed", "4", "--finetune-seed", "7", "--max-kl", "0.03",
                                    "--workers", "0", "--json"], catch_exceptions=False)
    out = json.loads(res.output)
    trial_task = replace(bench_module.FineTuneTask(), seed=7, max_kl=0.03)
    assert tasks == [(Design().arena.channel_width_m, trial_task), (0.12, trial_task)]
    assert out["finetune"]["seed"] == 7 and out["seed"] == 4 and out["episodes"] == 1
    assert [r["design"] for r in out["designs"]] == ["default", "narrow"]
    assert out["mean_difference"] == np.mean([r["difference"] for r in out["designs"]])
    # per-episode outcomes, in seed order, for pairing two runs (bench compare)
    for r in out["designs"]:
        assert [r["zero_shot_outcomes"].count("1"), r["fine_tuned_outcomes"].count("1")] == [
            r["zero_shot"] * 1, r["fine_tuned"] * 1] and len(r["fine_tuned_outcomes"]) == 1
    same = bench_module.compare_panels(out, out)
    assert same["pooled"]["difference"] == 0.0 and same["pooled"]["episodes"] == 2
    # the weights by content, so draws of another policy at the same path are told apart (bench draws)
    assert out["policy_weights_sha256"] == hashlib.sha256((tmp_path / "base" / "weights.npz").read_bytes()).hexdigest()


def test_bench_finetune_with_a_spec_runs_each_design_as_that_studys_trials_do(tmp_path, monkeypatch) -> None:
    """`bench finetune --spec`: the spec's fine-tune (budget, KL, horizon, physics drawn per episode) and its
    arena conditions reach the fine-tune and both evaluations; a panel design the task makes equal to an
    earlier one is run once and named; a design at odds with a fixed field is refused; the run pairs and pools
    only with runs of the same task."""
    from dataclasses import replace

    from click.testing import CliRunner

    import roach_design.bench as bench_module
    from roach_design.cli import main

    torch.manual_seed(0)
    checkpoint.save(checkpoint.robot_trpo(), tmp_path / "base")
    spec = tmp_path / "spec.toml"
    spec.write_text('[task]\nscenario = "II"\nhorizon_s = 2.0\nobstacles = ["step:0.03", "step:0.05"]\n'
                    'channel_widths_m = [0.12, 0.2]\n[task.randomize]\nshell_friction = [0.2, 0.4]\n'
                    '[budget]\nfinetune_iterations = 1\nfinetune_batch_actions = 40\nfinetune_max_kl = 0.02\n'
                    '[space]\n"magnets.cover_m" = { low = 0.0, high = 0.003 }\n"robot.k_rel" = { value = 9.74 }\n'
                    f'[study]\nbase_policy = "{tmp_path / "base"}"\n')
    panel = tmp_path / "panel.toml"
    panel.write_text('[[design]]\nname = "default"\n[[design]]\nname = "narrow"\n"arena.channel_width_m" = 0.12\n'
                     '[[design]]\nname = "thin-plate"\n"magnets.cover_m" = 0.001\n')
    tasks, evals = [], []
    real_ft, real_eval = bench_module.fine_tune, bench_module.evaluate

    def ft(policy, design, task, out, **kw):
        tasks.append(task)
        return real_ft(policy, design, task, out, **kw)

    def ev(actor, design, scenario, episodes, seed, horizon_s, **kw):
        evals.append((design.magnets.cover_m, scenario, horizon_s, [bench_module.condition_name(c)
                                                                    for c in kw["conditions"]], kw["randomize"]))
        return real_eval(actor, design, scenario, episodes, seed, horizon_s, **kw)

    monkeypatch.setattr(bench_module, "fine_tune", ft)
    monkeypatch.setattr(bench_module, "evaluate", ev)
    args = ["bench", "finetune", "--panel", str(panel), "--episodes", "4",  # the spec's base policy
            "--seed", "2", "--finetune-seed", "7", "--spec", str(spec), "--workers", "0"]
    res = CliRunner().invoke(main, [*args, "--json"], catch_exceptions=False)
    out = json.loads(res.output)
    trial_task = replace(load_spec(spec).finetune_task(), seed=7)
    assert trial_task.max_kl == 0.02 and trial_task.randomize == (("shell_friction", 0.2, 0.4),)
    assert tasks == [trial_task, trial_task]  # the narrow channel is the task's: not fine-tuned again
    conditions = ["step:0.03 in 0.12 m", "step:0.03 in 0.2 m", "step:0.05 in 0.12 m", "step:0.05 in 0.2 m"]
    assert evals == [(c, "II", 2.0, conditions, trial_task.randomize) for c in (0.002, 0.002, 0.001, 0.001)]
    assert [r["design"] for r in out["designs"]] == ["default", "thin-plate"]
    assert out["task"] == {"fixed": {"robot.k_rel": 9.74}, "conditions": conditions, "same_as": {"narrow": "default"}}
    assert out["same_as"] == {"narrow": "default"}  # written with or without a spec
    assert out["spec"] == str(spec) and out["finetune"]["horizon_s"] == 2.0 and out["policy"] == str(tmp_path / "base")
    text = CliRunner().invoke(main, [*args, "--max-kl", "0.01"], catch_exceptions=False).output
    assert tasks[-1].max_kl == 0.01  # given, --max-kl overrides the spec's
    assert "narrow: the same as default under this task" in text and "4 conditions" in text
    assert "shell_friction 0.2-0.4" in text
    # a plain run of the same episodes is another task: neither paired nor pooled with this one
    plain = {**out, "seed": 3, "finetune": {**out["finetune"], "seed": 8}}
    plain.pop("task")
    with pytest.raises(bench_module.OptionError, match="task"):
        bench_module.compare_panels(out, {**plain, "seed": 2})
    with pytest.raises(bench_module.OptionError, match="task"):
        bench_module.pool_draws([out, plain], ["spec.json", "plain.json"])
    pooled = bench_module.pool_draws([out, {**plain, "task": out["task"]}], ["a.json", "b.json"])
    assert (pooled["spec"], pooled["task"]) == (str(spec), out["task"])  # the draws say whose trials they are
    panel.write_text('[[design]]\nname = "stiff"\n"robot.k_rel" = 12.0\n')
    refused = CliRunner().invoke(main, [*args])
    assert refused.exit_code == 2 and "stiff: robot.k_rel" in refused.output and "9.74" in refused.output


def test_the_panel_mean_difference_carries_its_paired_interval() -> None:
    """A panel mean of +x is a result only if its interval says so: pooled over the designs'
    episodes (the same number per design, so the pooled difference is the designs' mean)."""
    from roach_design.bench import panel_mean

    rows = [{"fine_tuned_outcomes": "1111111111", "zero_shot_outcomes": "1111100000"},  # +50 points
            {"fine_tuned_outcomes": "0000000000", "zero_shot_outcomes": "1000000000"}]  # -10 points
    m = panel_mean(rows)
    assert m["difference"] == pytest.approx(0.2) and m["episodes"] == 20 and (m["a_only"], m["b_only"]) == (5, 1)
    assert m["ci95"][0] < 0.2 < m["ci95"][1] and m["mcnemar_p"] == pytest.approx(0.21875)  # 5 of 6 discordant
    assert panel_mean(rows, "zero_shot_outcomes", "fine_tuned_outcomes")["difference"] == pytest.approx(-0.2)


def _panel_run(kl: float, tuned: dict[str, str], zero: str = "1100110011", seed: int = 2) -> dict:
    return {"policy": "policies/base", "episodes": len(zero), "seed": seed, "mean_difference": 0.0,
            "finetune": {"seed": 1, "max_kl": kl, "iterations": 4, "batch_actions": 2000},
            "designs": [{"design": d, "zero_shot_outcomes": zero, "fine_tuned_outcomes": t} for d, t in tuned.items()]}


def test_bench_compare_pairs_two_panel_runs_per_episode_and_refuses_runs_on_other_episodes(tmp_path) -> None:
    """B's fine-tuned minus A's on the same episodes, per design and pooled; the zero-shot outcomes prove the
    episodes are the same ones, so runs of another seed, panel or policy are refused before any number."""
    from click.testing import CliRunner

    from roach_design.cli import main
    from roach_design.evaluation.stats import paired_difference

    a = _panel_run(0.01, {"default": "1100110011", "nose": "0000110000"})
    b = _panel_run(0.03, {"default": "1110110011", "nose": "1111110000"})
    files = {}
    for name, run in {"a": a, "b": b, "seed3": _panel_run(0.03, {"default": "1" * 10}, seed=3),
                      "other_zero": _panel_run(0.03, {"default": "1" * 10, "nose": "1" * 10}, zero="1" * 10),
                      "old": {**a, "designs": [{"design": "default"}]}}.items():
        files[name] = tmp_path / f"{name}.json"
        files[name].write_text(json.dumps(run))
    res = CliRunner().invoke(main, ["bench", "compare", str(files["a"]), str(files["b"]), "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.output)
    nose = paired_difference([c == "1" for c in "1111110000"], [c == "1" for c in "0000110000"])
    assert [r["design"] for r in out["designs"]] == ["default", "nose"]
    assert out["designs"][0]["difference"] == pytest.approx(0.1) and out["designs"][1]["difference"] == 0.4
    assert out["designs"][1]["mcnemar_p"] == nose["mcnemar_p"] and out["pooled"]["episodes"] == 20
    assert out["pooled"]["difference"] == pytest.approx(0.25)
    text = CliRunner().invoke(main, ["bench", "compare", str(files["a"]), str(files["b"])]).output
    assert "KL 0.01" in text and "KL 0.03" in text and "pooled" in text
    # what else tells the runs apart is named: every other fine-tune field in which they differ, a script's
    # change included (docs/experiments/finetune_gae.py records its lambda there, as mix starts record theirs)
    files["b_mix"] = tmp_path / "b_mix.json"
    lam = "0.9 (docs/experiments/finetune_gae.py)"
    files["b_mix"].write_text(json.dumps({**b, "finetune": {**b["finetune"], "scenario": "mix", "gae_lambda": lam}}))
    res = CliRunner().invoke(main, ["bench", "compare", str(files["a"]), str(files["b_mix"])])
    head = res.output.splitlines()[:2]
    unset = "gae_lambda not recorded, scenario not recorded"  # fields A's run did not write
    assert head[0].endswith(f"(fine-tune seed 1, KL 0.01, 4 x 2000, {unset})"), res.output
    assert head[1].endswith(f"(fine-tune seed 1, KL 0.03, 4 x 2000, gae_lambda {lam}, scenario mix)"), res.output
    res = CliRunner().invoke(main, ["bench", "compare", str(files["a"]), str(files["b_mix"]), "--json"])
    out = json.loads(res.output)
    assert out["b"]["finetune"]["gae_lambda"] == lam and "gae_lambda" not in out["a"]["finetune"]
    files["list"] = tmp_path / "list.json"
    files["list"].write_text("[1, 2]")
    for name, field in (("seed3", "seed"), ("other_zero", "zero_shot_outcomes"), ("old", "fine_tuned_outcomes"),
                        ("list", "'designs' list")):
        res = CliRunner().invoke(main, ["bench", "compare", str(files["a"]), str(files[name])])
        assert res.exit_code == 2 and field in res.output and "Traceback" not in res.output, res.output
    # where both runs name their weights, those are the policy: a copy at another path pairs, other weights do not
    for name, run in {"a_x": {**a, "policy_weights_sha256": "x"}, "b_y": {**b, "policy_weights_sha256": "y"},
                      "b_copy": {**b, "policy": "copy/of/base", "policy_weights_sha256": "x"}}.items():
        files[name] = tmp_path / f"{name}.json"
        files[name].write_text(json.dumps(run))
    res = CliRunner().invoke(main, ["bench", "compare", str(files["a_x"]), str(files["b_copy"]), "--json"])
    assert res.exit_code == 0 and json.loads(res.output)["pooled"]["difference"] == pytest.approx(0.25), res.output
    res = CliRunner().invoke(main, ["bench", "compare", str(files["a_x"]), str(files["b_y"])])
    assert res.exit_code == 2 and "b_y.json: policy_weights_sha256" in res.output, res.output


def _draw(seed: int, ft_seed: int, diffs: list[float], kl: float = 0.01, **extra) -> dict:
    task = {"seed": ft_seed, "max_kl": kl, "iterations": 4, "batch_actions": 2000}
    return {"policy": "policies/base", "episodes": 10, "seed": seed, "finetune": task,
            "designs": [{"design": f"d{i}", "difference": d} for i, d in enumerate(diffs)], **extra}


def test_bench_draws_pools_fresh_draws_with_a_t_interval_and_refuses_dependent_ones(tmp_path) -> None:
    """One run's interval holds its episodes, not its fine-tune seed: the panel mean over fresh draws, with
    Student's t interval over them, holds both. Draws sharing a seed are not independent and are refused, as
    are draws of another fine-tune, panel or policy, each by name and before any number."""
    from click.testing import CliRunner
    from scipy.stats import t

    from roach_design.bench import panel_mean
    from roach_design.cli import main

    up = {"fine_tuned_outcomes": "1" * 10 + "0" * 40, "zero_shot_outcomes": "0" * 50}  # +10 of 50: +0.2
    down = {"fine_tuned_outcomes": "0" * 50, "zero_shot_outcomes": "1" * 6 + "0" * 44}  # -6 of 50: -0.12
    runs = {"a": _draw(1, 0, [0.0, 0.0]), "b": _draw(2, 1, [0.0, 0.04]),
            "c": _draw(4, 3, [0.2, -0.12], designs=[{"design": "d0", "difference": 0.2, **up},
                                                     {"design": "d1", "difference": -0.12, **down}]),
            "same_seed": _draw(2, 5, [0.0, 0.0]), "same_ft_seed": _draw(5, 1, [0.0, 0.0]),
            "kl": _draw(6, 6, [0.0, 0.0], kl=0.03), "panel": _draw(7, 7, [0.0]),
            "lambda": {**_draw(17, 17, [0.0, 0.0]), "finetune": {**_draw(17, 17, [])["finetune"], "gae_lambda": "0.9"}},
            "policy_x": _draw(8, 8, [0.0, 0.0], policy_weights_sha256="x"),
            "policy_y": _draw(9, 9, [0.0, 0.0], policy_weights_sha256="y"),
            "copy_x": _draw(12, 12, [0.0, 0.02], policy="copy/of/base", policy_weights_sha256="x"),
            "path": _draw(13, 13, [0.0, 0.0], policy="another/policy"),
            **{f"flat_{i}": _draw(14 + i, 14 + i, [0.1, 0.0]) for i in range(3)},
            "no_difference": {**_draw(10, 10, [0.0, 0.0]), "designs": [{"design": "d0"}, {"design": "d1"}]},
            "no_seed": {k: v for k, v in _draw(11, 11, [0.0, 0.0]).items() if k != "seed"}}
    files = {}
    for name, run in runs.items():
        run["episodes"] = 50  # so -0.12 is a count of episodes, as c's outcomes say
        files[name] = tmp_path / f"{name}.json"
        files[name].write_text(json.dumps(run))
    files["not_json"], files["a_list"] = tmp_path / "not_json.json", tmp_path / "a_list.json"
    files["not_json"].write_text("seed = 1\n")
    files["a_list"].write_text("[1, 2]")
    res = CliRunner().invoke(main, ["bench", "draws", *(str(files[k]) for k in "abc"), "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.output)
    # panel means 0, +2 and +4 points: mean +2, sd 2, t interval over 2 degrees of freedom
    assert [d["mean_difference"] for d in out["draws"]] == pytest.approx([0.0, 0.02, 0.04])
    half = t.ppf(0.975, 2) * 0.02 / 3**0.5
    assert out["mean"]["mean"] == pytest.approx(0.02) and out["mean"]["sd"] == pytest.approx(0.02)
    assert out["mean"]["ci95"] == pytest.approx([0.02 - half, 0.02 + half])
    assert out["mean"]["p"] == pytest.approx(2 * t.sf(0.02 / (0.02 / 3**0.5), 2))
    assert [d["design"] for d in out["designs"]] == ["d0", "d1"] and out["designs"][0]["mean"] == pytest.approx(0.2 / 3)
    # within a draw, the interval over its episodes where the run kept its outcomes
    assert out["draws"][0]["mean_ci95"] is None
    assert out["draws"][2]["mean_ci95"] == panel_mean(runs["c"]["designs"])["ci95"]
    text = CliRunner().invoke(main, ["bench", "draws", *(str(files[k]) for k in "abc")]).output
    assert "panel mean over 3 draws +2.0%" in text and "(t, 2 df)" in text
    # the same weights at another path are the same policy; without digests the path decides
    res = CliRunner().invoke(main, ["bench", "draws", str(files["policy_x"]), str(files["copy_x"]), "--json"])
    assert res.exit_code == 0 and json.loads(res.output)["mean"]["mean"] == pytest.approx(0.005), res.output
    # draws that agree exactly on a non-zero difference show no spread, not certainty: no interval, no p
    # (three 0.1s average to 0.1 less an ulp in floats: a t test would give p ~ 1e-16)
    flat = [str(files[f"flat_{i}"]) for i in range(3)]
    out = json.loads(CliRunner().invoke(main, ["bench", "draws", *flat, "--json"]).output)
    assert out["designs"][0]["ci95"] is None and out["designs"][0]["p"] is None and out["mean"]["ci95"] is None
    assert out["designs"][1]["ci95"] == [0.0, 0.0] and out["designs"][1]["p"] == 1.0  # all exactly 0: no difference
    text = CliRunner().invoke(main, ["bench", "draws", *flat]).output
    assert "no spread: none" in text and "[no spread: none] (t, 2 df);" in text, text
    for names, field in ((["a", "b", "same_seed"], "same_seed.json: seed"),
                         (["a", "b", "same_ft_seed"], "same_ft_seed.json: finetune.seed"),
                         (["a", "kl"], "kl.json: finetune.max_kl"), (["a", "panel"], "panel.json: designs"),
                         (["a", "lambda"], "lambda.json: finetune.gae_lambda"),
                         (["policy_x", "a", "policy_y"], "policy_y.json: policy_weights_sha256"),
                         (["a", "path"], "path.json: policy"),
                         (["a", "no_difference"], "designs.d0.difference"), (["a", "no_seed"], "no_seed.json: seed"),
                         (["a"], "'runs' = 1"),
                         # the argument, the file as its value, and the reader's own words (as '--spec' reports)
                         (["a", "not_json"], f"'RUN.json' = '{files['not_json']}' is not allowed: the JSON "
                                             "'bench finetune --json' prints (Expecting value"),
                         (["a_list", "a"], f"'RUN.json' = '{files['a_list']}' is not allowed: the JSON object"),
                         ):
        res = CliRunner().invoke(main, ["bench", "draws", *(str(files[k]) for k in names)])
        assert res.exit_code == 2 and field in res.output and "Traceback" not in res.output, res.output


def test_an_interval_over_draws_is_never_narrower_than_the_draws_own_episodes(tmp_path) -> None:
    """Two draws whose panel means agree to the last bit but one (their sums run in another order)
    have a sample sd of ~1e-17; a t interval on it alone gave p ~ 1e-16 for +0.8 points. A draw's
    value varies at least as much as its own episodes make it, so the spread used is floored there
    (as the modified Hartung-Knapp interval floors its variance, Roever, Knapp & Friede 2015); above the floor it is the
    plain t interval over the draws."""
    from click.testing import CliRunner
    from scipy.stats import t

    from roach_design.bench import panel_mean, pool_draws
    from roach_design.cli import main
    from roach_design.evaluation.stats import mean_over_draws, se_of

    assert 0.1 + 0.2 != 0.3 and mean_over_draws([0.1 + 0.2, 0.3])["ci95"] is None  # agreeing draws, no noise known
    floored = mean_over_draws([0.1 + 0.2, 0.3], [0.02, 0.02])
    half = t.ppf(0.975, 1) * 0.02 / 2**0.5
    assert floored["ci95"] == pytest.approx([0.3 - half, 0.3 + half]) and floored["within_sd"] == pytest.approx(0.02)
    assert floored["p"] == pytest.approx(2 * t.sf(0.3 / (0.02 / 2**0.5), 1))
    assert mean_over_draws([0.0, 0.1], [0.01, 0.01])["ci95"] == mean_over_draws([0.0, 0.1])["ci95"]  # above the floor

    def design(i: int, gain: int) -> dict:  # a design whose fine-tune climbs `gain` more of 10 episodes
        return {"design": f"d{i}", "difference": gain / 10, "fine_tuned_outcomes": "1" * gain + "0" * (10 - gain),
                "zero_shot_outcomes": "0" * 10}

    runs = [_draw(1, 0, [], designs=[design(0, 1), design(1, 2), design(2, 3)]),
            _draw(2, 1, [], designs=[design(0, 3), design(1, 2), design(2, 1)])]
    means = [sum(r["difference"] for r in run["designs"]) / 3 for run in runs]
    assert means[0] != means[1] and means[0] == pytest.approx(means[1])  # apart by an ulp
    out = pool_draws(runs, ["a.json", "b.json"])
    se = se_of(panel_mean(runs[0]["designs"])["ci95"])
    half = t.ppf(0.975, 1) * se / 2**0.5
    assert out["mean"]["ci95"] == pytest.approx([0.2 - half, 0.2 + half]) and 0.05 < out["mean"]["p"] < 1
    files = []
    for k, run in enumerate(runs):
        files.append(tmp_path / f"{k}.json")
        files[-1].write_text(json.dumps(run))
    text = CliRunner().invoke(main, ["bench", "draws", *map(str, files)]).output
    assert "below the draws' own episode noise" in text, text


def test_select_stage_keeps_a_stage_and_refuses_a_broken_one_before_any_episode(tmp_path, monkeypatch) -> None:
    """The selected stage's weights become the folder's checkpoint, with every score recorded;
    a broken stage checkpoint is named before any stage is evaluated."""
    from policies.curriculum import load_curriculum
    from roach_design.evaluation import selection

    out = tmp_path / "run"
    for seed, name in ((0, "a"), (1, "b")):
        torch.manual_seed(seed)
        checkpoint.save(TRPO(OBS_DIM, ACT_DIM), out / "stages" / name)
    checkpoint.save(TRPO(OBS_DIM, ACT_DIM), out)
    res = selection.select_stage(out, load_curriculum(), episodes=2, workers=0)
    assert set(res["scores"]) == {"a", "b"} and res["selected"] in ("a", "b")
    meta = checkpoint.read_meta(out)
    assert meta["selected_stage"] == res["selected"] and meta["curriculum_complete"]
    assert json.loads((out / "stages" / "validation.json").read_text())["selected"] == res["selected"]
    with np.load(out / checkpoint.WEIGHTS) as kept, np.load(out / "stages" / res["selected"] / checkpoint.WEIGHTS) as s:
        assert all(np.array_equal(kept[k], s[k]) for k in s.files)

    (out / "stages" / "b" / checkpoint.WEIGHTS).write_bytes(b"")
    monkeypatch.setattr(selection, "evaluate", lambda *a, **k: pytest.fail("an episode ran before the check"))
    with pytest.raises(CheckpointError, match=r"'--out' = '.*stages/b/weights.npz'"):
        selection.select_stage(out, load_curriculum(), episodes=2, workers=0)


def test_select_stage_breaks_a_tie_by_curriculum_order_and_never_for_a_stray_folder(tmp_path, monkeypatch) -> None:
    """40 validation episodes score in steps of 2.5 points, so ties happen: the later stage of the
    curriculum wins one, and a folder of no stage of this curriculum (an earlier one's) never does."""
    from types import SimpleNamespace

    from policies.curriculum import load_curriculum
    from roach_design.evaluation import selection

    stages = load_curriculum()
    first, last = f"00-{stages[0].name}", f"{len(stages) - 1:02d}-{stages[-1].name}"
    out = tmp_path / "run"
    for name in (first, last, "99-left-over"):  # the last by name, of no stage of this curriculum
        checkpoint.save(TRPO(OBS_DIM, ACT_DIM), out / "stages" / name)
    checkpoint.save(TRPO(OBS_DIM, ACT_DIM), out)
    monkeypatch.setattr(selection, "evaluate", lambda *a, **k: SimpleNamespace(
        summary={"success_rate": 0.5, "success_ci95": [0.3, 0.7]}))
    res = selection.select_stage(out, stages, episodes=2, workers=0)
    assert res["selected"] == last and list(res["scores"]) == ["99-left-over", first, last]
