"""Studies: spec validation, a real (tiny) study end to end, Parquet rows exactly once, export."""

from __future__ import annotations

import contextlib
import json
import re
import shutil
import subprocess
import sys
from dataclasses import replace

import numpy as np
import optuna
import pandas as pd
import pyarrow.dataset as ds
import pytest
import torch
from optuna.distributions import FloatDistribution
from optuna.trial import create_trial

from policies import checkpoint
from policies.checkpoint import trained_on
from policies.trpo import TRPO, TRPOConfig
from roach_design.bench import load_panel
from roach_design.core.design import Design
from roach_design.core.errors import SpecError, StudyError
from roach_design.sim.env import ACT_DIM, OBS_DIM
from search import study as studies
from search.report import importance_target, machine_lines
from search.spec import load_spec, parse_spec, task_lines
from search.store import MACHINE_COLUMNS, ResultStore, machine_columns, machine_text

GOOD = """
[task]
scenario = "II"
horizon_s = 2.0
[budget]
finetune_iterations = 1
finetune_batch_actions = 60
eval_episodes = 3
[sampler]
kind = "random"
[space]
"magnets.cover_m" = { low = 0.0005, high = 0.003, log = true }
"robot.body_width_m" = { choices = [0.04, 0.06] }
"magnets.lateral_offset_m" = { choices = [0.01, 0.02] }
"robot.k_rel" = { value = 9.74 }
[baseline]
"magnets.lateral_offset_m" = 0.01
[confirm]
top_k = 1
episodes = 4
"""


def test_shipped_specs_load() -> None:
    for name in ("quickstart", "magnets-and-tether"):
        spec = load_spec(f"studies/{name}.toml")
        assert any(p.path == "robot.k_rel" and p.fixed and p.value == 9.74 for p in spec.space)
    real = load_spec("studies/magnets-and-tether.toml")
    searched = {p.path for p in real.space if not p.fixed}
    assert {"magnets.diameter_m", "magnets.lateral_offset_m", "magnets.cover_m",
            "tether.front_anchor_x_m", "tether.max_tension_n"} <= searched
    assert not any(p.startswith("arena.") for p in searched)  # the arena is the task, not searched
    conditions = real.conditions(real.design({}))
    assert len(conditions) == 9 and {d.arena.channel_width_m for d in conditions} == {0.12, 0.20, 0.30}


@pytest.mark.parametrize("bad, key", [
    ('"robot.wings" = { low = 1, high = 2 }', "space.robot.wings"),
    ('"magnets.cover_m" = { low = 0.001, high = 9.0 }', "space.magnets.cover_m.high"),
    ('"magnets.cover_m" = { low = 0.004, high = 0.002 }', "space.magnets.cover_m.low"),
    ('"magnets.lateral_offset_m" = { low = 0.0, high = 0.04 }', "space.magnets.lateral_offset_m.high"),
    ('"magnets.cover_m" = { low = 0.001, hgh = 0.002 }', "space.magnets.cover_m"),
    ('"arena.obstacle" = { choices = ["step", "wall"] }', "space.arena.obstacle"),
])
def test_bad_specs_name_the_key(bad, key) -> None:
    with pytest.raises(SpecError) as err:
        parse_spec("[space]\n" + bad + "\n")
    assert key in str(err.value)
    with pytest.raises(SpecError, match="budget.eval_episodes"):
        parse_spec(GOOD.replace("eval_episodes = 3", "eval_episodes = 0"))
    with pytest.raises(SpecError, match="sampler.kind"):
        parse_spec(GOOD.replace('kind = "random"', 'kind = "grid"'))
    with pytest.raises(SpecError, match="budgt"):
        parse_spec("[budgt]\nx = 1\n" + GOOD)


def test_a_spec_with_several_mistakes_lists_every_one() -> None:
    bad = (GOOD.replace("eval_episodes = 3", "eval_episodes = 0\nbogus = 1").replace('"random"', '"grid"')
           .replace("[baseline]\n", '[baseline]\n"magnets.grade" = "N99"\n')
           .replace("[space]\n", '[space]\n"robot.wings" = { low = 1, high = 2 }\n') + "[nosuch]\nx = 1\n")
    with pytest.raises(SpecError) as err:
        parse_spec(bad)
    assert sorted(e.path for e in err.value.errors()) == sorted([
        "nosuch", "space.robot.wings", "baseline.magnets.grade", "budget.eval_episodes", "budget.bogus",
        "sampler.kind"])
    assert all(type(e) is SpecError for e in err.value.errors())


def test_a_baseline_is_a_trial_of_the_spec() -> None:
    """A [baseline] value of a field the spec does not search would be dropped from the trial, so it
    is refused; a searched value is checked against the spec's fixed fields, as its trial builds it."""
    with pytest.raises(SpecError) as err:
        parse_spec(GOOD.replace("[baseline]\n", '[baseline]\n"tether.length_m" = 0.8\n"robot.k_rel" = 5.0\n'))
    assert sorted(e.path for e in err.value.errors()) == ["baseline.robot.k_rel", "baseline.tether.length_m"]
    assert "a field that [space] searches" in str(err.value)
    wide = (GOOD.replace('"robot.body_width_m" = { choices = [0.04, 0.06] }', '"robot.body_width_m" = { value = 0.08 }')
            .replace('{ choices = [0.01, 0.02] }', "{ low = 0.01, high = 0.03 }")
            .replace('"magnets.lateral_offset_m" = 0.01', '"magnets.lateral_offset_m" = 0.028'))
    assert parse_spec(wide).baseline_params()["magnets.lateral_offset_m"] == 0.028  # fits an 8 cm body


def test_a_searched_arena_is_each_designs_own() -> None:
    """With search_arena, an arena field in [space], fixed or searched, is the arena the trial runs
    in and its row records; a task list of the same field beside it would be ignored, so it is refused."""
    arena = GOOD.replace("horizon_s = 2.0\n", "horizon_s = 2.0\nsearch_arena = true\n")
    fixed = parse_spec(arena.replace("[space]\n", '[space]\n"arena.step_height_m" = { value = 0.03 }\n'))
    assert [d.arena.step_height_m for d in fixed.conditions(fixed.design(fixed.baseline_params()))] == [0.03]
    both = arena.replace("search_arena = true\n", 'search_arena = true\nobstacles = ["slope:20"]\n'
                         'channel_widths_m = [0.2]\n').replace(
        "[space]\n", '[space]\n"arena.step_height_m" = { low = 0.03, high = 0.06 }\n')
    with pytest.raises(SpecError) as err:
        parse_spec(both)
    assert [e.path for e in err.value.errors()] == ["task.obstacles"]
    assert "no list beside [space]'s arena.step_height_m" in str(err.value)
    assert len(parse_spec(both.replace('obstacles = ["slope:20"]\n', "")).conditions(Design())) == 1


def test_a_range_is_checked_at_the_ends_of_the_fields_it_depends_on() -> None:
    """A magnet's offset range fits the body at some searched diameter or it is refused; choices are
    checked as ranges are; a fixed value that does not build is named as the spec's field."""
    space = GOOD.split("[space]\n")[0] + "[space]\n"
    ok = space + ('"magnets.diameter_m" = { low = 0.004, high = 0.006 }\n'
                  '"magnets.lateral_offset_m" = { low = 0.02, high = 0.027 }\n'
                  '[baseline]\n"magnets.diameter_m" = 0.005\n"magnets.lateral_offset_m" = 0.022\n')
    assert parse_spec(ok).space  # 27 mm fits beside a 4 mm magnet on the 6 cm body
    with pytest.raises(SpecError) as err:
        parse_spec(ok.replace("high = 0.027", "high = 0.029"))
    assert [e.path for e in err.value.errors()] == ["space.magnets.lateral_offset_m.high"]
    assert "at some end of the searched magnets.diameter_m" in str(err.value)
    with pytest.raises(SpecError) as err:
        parse_spec(space + '"magnets.lateral_offset_m" = { choices = [0.013, 0.04] }\n')
    assert [e.path for e in err.value.errors()] == ["space.magnets.lateral_offset_m.choices[1]"]
    with pytest.raises(SpecError) as err:
        parse_spec(space + '"magnets.cover_m" = { low = 0.0005, high = 0.003 }\n'
                           '"magnets.lateral_offset_m" = { value = 0.04 }\n')
    assert [e.path for e in err.value.errors()] == ["space.magnets.lateral_offset_m"]


def test_a_spec_with_several_cross_field_mistakes_lists_every_one() -> None:
    bad = (GOOD.replace('"magnets.lateral_offset_m" = 0.01', '"magnets.lateral_offset_m" = 0.015')
           .replace("episodes = 4", "episodes = 5")
           .replace("horizon_s = 2.0\n", 'horizon_s = 2.0\nobstacles = ["step:0.5"]\n')
           .replace("[space]\n", '[space]\n"arena.channel_width_m" = { low = 0.1, high = 0.2 }\n'))
    with pytest.raises(SpecError) as err:
        parse_spec(bad)
    assert sorted(e.path for e in err.value.errors()) == [
        "baseline.magnets.lateral_offset_m", "confirm.episodes", "space.arena.channel_width_m", "task.obstacles[0]"]
    # an obstacle is named where and as it was written, with the range its number must lie in
    assert "'task.obstacles[0]' = 'step:0.5' is not allowed: a step between 0.005 and 0.08 m" in str(err.value)
    one = GOOD.replace("horizon_s = 2.0\n", 'horizon_s = 2.0\nobstacle = "step:0.05"\n')
    with pytest.raises(SpecError, match=r"'task.obstacle' = 'step:0.5' is not allowed"):
        parse_spec(one.replace('"step:0.05"', '"step:0.5"'))
    # two spellings of one setting: refused, not the later one silently taken
    with pytest.raises(SpecError, match=r"'task.obstacles' = \['step:0.03'\] is not allowed: task.obstacle or "
                                        r"task.obstacles, not both"):
        parse_spec(one.replace('"step:0.05"\n', '"step:0.05"\nobstacles = ["step:0.03"]\n'))
    assert parse_spec(one).obstacles == ("step:0.05",)
    # a searched field or a baseline value written twice, as a quoted key and in its table
    twice = (GOOD + '[space.magnets]\ncover_m = { low = 0.0, high = 0.003 }\n'
             '[baseline.magnets]\nlateral_offset_m = 0.02\n')
    with pytest.raises(SpecError) as err:
        parse_spec(twice)
    assert [e.path for e in err.value.errors()] == ["space.magnets.cover_m", "baseline.magnets.lateral_offset_m"]
    assert 'written twice, as "magnets.cover_m" and in [space.magnets]' in str(err.value)


def test_a_panel_with_several_bad_designs_lists_every_one(tmp_path) -> None:
    panel = tmp_path / "panel.toml"
    panel.write_text('[[design]]\nname = "a"\n"magnets.cover_m" = -1.0\n"robot.wings" = 1\n'
                     '[[design]]\nname = "ok"\n[[design]]\n"arena.walls" = true\n')
    with pytest.raises(SpecError) as err:
        load_panel(panel)
    assert [e.path for e in err.value.errors()] == ["design[0].robot.wings", "design[0].magnets.cover_m",
                                                    "design[2].name"]


@pytest.fixture
def tiny_study(tmp_path, monkeypatch):
    monkeypatch.setenv(studies.RUNS_ENV, str(tmp_path / "runs"))
    torch.manual_seed(0)
    checkpoint.save(TRPO(OBS_DIM, ACT_DIM), tmp_path / "base")
    spec = tmp_path / "spec.toml"
    spec.write_text(f'[study]\nbase_policy = "{tmp_path / "base"}"\nseed = 3\n' + GOOD)
    return spec


def test_a_study_runs_end_to_end_with_rows_exactly_once(tiny_study, tmp_path) -> None:
    studies.create("tiny", tiny_study)
    with pytest.raises(StudyError, match="load-if-exists"):
        studies.create("tiny", tiny_study)
    studies.create("tiny", tiny_study, load_if_exists=True)
    st = studies.run("tiny", 6, sampling_workers=0)
    states = [t.state for t in st.trials]
    complete = [t for t in st.trials if t.state == optuna.trial.TrialState.COMPLETE]
    failed = [t for t in st.trials if t.state == optuna.trial.TrialState.FAIL]
    assert len(states) == 6 and complete and failed  # 4 cm wide robots cannot carry magnets 2 cm out
    assert all("lateral_offset_m" in t.user_attrs["fail_reason"] for t in failed)
    root = studies.run_dir("tiny") / "results"
    trials = ds.dataset(root / "trials", format="parquet").to_table().to_pandas()
    assert sorted(trials["trial"]) == list(range(6))  # one row a trial, none twice
    assert set(trials.loc[trials["state"] == "FAIL", "trial"]) == {t.number for t in failed}
    fail_rows = trials[trials["state"] == "FAIL"]  # the refused values are kept beside the reason
    for t in failed:
        row = fail_rows[fail_rows["trial"] == t.number].iloc[0]
        assert "lateral_offset_m" in row["fail_reason"]
        assert all(row[k] == v for k, v in t.params.items())
    done = trials[trials["state"] == "COMPLETE"]
    assert done["success_rate"].between(0, 1).all() and (done["ci_low"] <= done["ci_high"]).all()
    assert done["robot.k_rel"].eq(9.74).all()
    # every row, a refused design's too, names the machine it was measured on
    here = machine_columns(trained_on())
    assert here["machine_cpu"] and here["machine_torch_threads"] == torch.get_num_threads()
    assert all((trials[c] == v).all() for c, v in here.items() if v is not None)
    assert all(t.user_attrs["machine"] == here for t in st.trials)  # and the dashboard shows it
    episodes = pd.read_parquet(root / "episodes")
    assert len(episodes) == 3 * len(complete) and set(episodes["trial"]) == {t.number for t in complete}
    # common random numbers: every trial met the same starts
    seeds = episodes.groupby("trial")["seed"].apply(tuple)
    assert seeds.nunique() == 1
    for t in complete:
        assert {"success_ci95", "outcome_fractions", "timings_s"} <= set(t.user_attrs)
        uploaded = [json.loads(v)["filename"] for k, v in t.system_attrs.items() if k.startswith("artifacts:")]
        assert {"scene.xml", "build_sheet.md", "weights.npz"} <= set(uploaded)
        # the build sheet a reviewer opens in the dashboard: every file it names is there beside it
        sheet = (studies.run_dir("tiny") / "trials" / f"{t.number:06d}" / "design" / "build_sheet.md").read_text()
        named = set(re.findall(r"`([\w.-]+\.(?:png|xml|toml))`", sheet))
        assert "views.png" in named and named <= set(uploaded)
        # and it says what its number is: a screen, with the command that makes a result
        assert "screening only" in sheet and f"success {t.values[0]:.1%}" in sheet and "study confirm tiny" in sheet
        assert "over its task: the `II` start, episodes of up to 2 s, in one arena: step:0.05 in 0.2 m" in sheet

    assert st.trials[0].user_attrs["baseline"] and st.trials[0].params == load_spec(tiny_study).baseline_params()
    s = studies.status("tiny")
    assert s["states"]["COMPLETE"] == len(complete) and s["best"]["confirmed"] is False
    with pytest.raises(StudyError, match="confirm"):  # screening alone is not a result
        studies.export_best("tiny", tmp_path / "best")

    res = studies.confirm("tiny", sampling_workers=0)
    s = studies.status("tiny")
    assert s["best"]["confirmed_episodes"] == 4 and 0 <= s["best"]["confirmed_success_rate"] <= 1
    assert s["baseline"]["trial"] == 0 and len(s["improvement_ci95"]) == 2
    assert (s["best"]["confirmed_finetune_iterations"], s["best"]["confirmed_finetune_batch_actions"]) == (1, 60)
    assert s["improvement_ci95"][0] <= s["improvement"] <= s["improvement_ci95"][1]
    assert {c["trial"] for c in s["confirmed"]} == {0, res["confirmed"][-1]["trial"]}  # baseline + top 1
    rows = pd.read_parquet(studies.run_dir("tiny") / "results" / "confirmations")
    screening_seeds = set(episodes["seed"])
    assert not screening_seeds & set(rows["seed"])  # fresh seeds
    per_design = rows.groupby("design_hash")["seed"].apply(tuple)
    assert per_design.nunique() == 1 and rows["finetune_seed"].nunique() == 2  # paired, two fine-tune seeds
    assert all((rows[c] == v).all() for c, v in here.items() if v is not None)
    again = studies.confirm("tiny", sampling_workers=0)  # confirmed designs are not run twice
    assert again["best"] == res["best"]
    out = studies.export_best("tiny", tmp_path / "best")[0]
    for f in ("scene.xml", "design.toml", "build_sheet.md", "evaluation.json", "policy/weights.npz"):
        assert (out / f).exists()
    best = s["best"]
    assert Design.load(out / "design.toml").magnets.cover_m == pytest.approx(best["params"]["magnets.cover_m"])
    exported = json.loads((out / "evaluation.json").read_text())
    assert exported["confirmed"]["trial"] == best["trial"]
    assert exported["confirmed"]["machine"] == json.loads(json.dumps(trained_on()))  # where the number was made
    assert f"Measured on {machine_text(here)}; on another CPU" in (out / "build_sheet.md").read_text()
    # a replaced spec with other confirmation settings: the old records are not paired with new ones
    longer = tmp_path / "longer.toml"
    longer.write_text(tiny_study.read_text().replace("episodes = 4", "episodes = 8"))
    studies.create("tiny", longer, load_if_exists=True, replace_spec=True)
    studies.confirm("tiny", sampling_workers=0)
    s = studies.status("tiny")
    assert s["best"]["confirmed_episodes"] == s["baseline"]["confirmed_episodes"] == 8
    rows = pd.read_parquet(studies.run_dir("tiny") / "results" / "confirmations")
    assert rows.groupby("design_hash").size().eq(8).all() and rows["trial"].nunique() == len(s["confirmed"])


def test_the_confirmation_may_fine_tune_longer_than_a_trial(tiny_study, tmp_path, monkeypatch) -> None:
    """A design far from the base policy's competence needs more samples than a trial has
    (the nose anchor: +21 points after 40 x 5,000 actions); [confirm] can give them, the
    baseline the same, and the screening's budget stays the default. A confirmation killed
    after a long fine-tune resumes without redoing it, and only a fine-tune of the same
    design and task counts as done."""
    from policies import finetune
    from policies.finetune import FINETUNE_LOG
    from search.confirm import confirm_design

    text = tiny_study.read_text()
    assert load_spec(tiny_study).confirm_finetune_task() == load_spec(tiny_study).finetune_task()
    spec = parse_spec(text.replace("[confirm]\n", "[confirm]\nfinetune_iterations = 3\nfinetune_batch_actions = 40\n"))
    task = spec.confirm_finetune_task()
    assert task == replace(spec.finetune_task(), iterations=3, batch_actions=40)  # the rest is the trial's
    stages: list[str] = []
    res = confirm_design(spec, spec.baseline_params(), tmp_path / "c", sampling_workers=0, on_stage=stages.append)
    assert "fine-tune 2/2, iteration 3/3" in stages and stages[-1] == "evaluate 2/2"  # a long fine-tune shows progress
    assert (res["finetune_iterations"], res["finetune_batch_actions"]) == (3, 40) and res["episodes"] == 4
    for j in range(spec.confirm_finetune_seeds):
        log = json.loads((tmp_path / "c" / f"finetune-seed-{j}" / "policy" / FINETUNE_LOG).read_text())
        assert len(log) == 3 and all(row["actions"] >= 40 for row in log)
    real, calls = finetune.fine_tune, []  # the confirmation imports it when it runs
    monkeypatch.setattr(finetune, "fine_tune", lambda *a, **k: calls.append(a[2]) or real(*a, **k))
    again = confirm_design(spec, spec.baseline_params(), tmp_path / "c", sampling_workers=0)
    assert calls == [] and again["successes"] == res["successes"]  # done fine-tunes are kept, same numbers
    longer = parse_spec(text.replace("[confirm]\n",
                                     "[confirm]\nfinetune_iterations = 4\nfinetune_batch_actions = 40\n"))
    confirm_design(longer, longer.baseline_params(), tmp_path / "c", sampling_workers=0)
    assert [t.iterations for t in calls] == [4, 4]  # another budget is another fine-tune
    checkpoint.save(TRPO(OBS_DIM, ACT_DIM, TRPOConfig(seed=1)), longer.base_policy_dir)  # replaced in place
    confirm_design(longer, longer.baseline_params(), tmp_path / "c", sampling_workers=0)
    assert len(calls) == 4  # is another base: fine-tuned again
    zero = parse_spec(text.replace("[confirm]\n", "[confirm]\nfinetune_iterations = 0\n"))
    assert confirm_design(zero, zero.baseline_params(), tmp_path / "z", sampling_workers=0)["policy"] == \
        str(zero.base_policy_dir.resolve())  # zero-shot confirmation: the base policy itself
    for key, bad in (("finetune_iterations", -1), ("finetune_batch_actions", 0), ("finetune_iterations", 2.5)):
        with pytest.raises(SpecError, match=f"confirm.{key}"):
            parse_spec(text.replace("[confirm]\n", f"[confirm]\n{key} = {bad}\n"))


def test_cli_study_commands(tiny_study, tmp_path) -> None:
    env = {**__import__("os").environ, studies.RUNS_ENV: str(tmp_path / "runs")}

    def cli(*args):
        return subprocess.run([sys.executable, "-m", "roach_design.cli", "study", *args], capture_output=True,
                              text=True, cwd=tmp_path, env=env)

    assert cli("create", "c1", "--spec", str(tiny_study)).returncode == 0
    again = cli("create", "c1", "--spec", str(tiny_study))
    assert again.returncode == 2 and "load-if-exists" in again.stderr and "Traceback" not in again.stderr
    missing = cli("status", "nope")
    assert missing.returncode == 2 and "nope" in missing.stderr
    bad = cli("status", "c1", "--storage", "postgresql+psycopg://user:secret@127.0.0.1:1/db")
    assert bad.returncode == 2 and "secret" not in bad.stderr and "127.0.0.1:1" in bad.stderr


def test_train_finetune_reproduces_a_trials_weights_bit_for_bit(tiny_study, tmp_path) -> None:
    """One fine-tune task: the CLI, given a trial's design and its spec's values, trains the same weights."""
    import numpy as np

    spec = tmp_path / "one.toml"
    spec.write_text(tiny_study.read_text().replace('"robot.body_width_m" = { choices = [0.04, 0.06] }\n', "")
                    .replace('"magnets.lateral_offset_m" = { choices = [0.01, 0.02] }\n', "")
                    .replace('"magnets.lateral_offset_m" = 0.01\n', "")  # no longer searched: no baseline value
                    .replace("[budget]", "[budget]\nfinetune_max_kl = 0.02"))  # not the default: it must travel
    studies.create("repro", spec)
    trial = studies.run("repro", 1, sampling_workers=0).trials[0]  # in-process sampling
    assert trial.state == optuna.trial.TrialState.COMPLETE
    trial_dir = studies.run_dir("repro") / "trials" / f"{trial.number:06d}"
    s = load_spec(spec)
    out = tmp_path / "by-hand"
    res = subprocess.run([sys.executable, "-m", "roach_design.cli", "train", "finetune", "--policy", s.base_policy,
                          "--design", str(trial_dir / "design" / "design.toml"), "--iterations",
                          str(s.finetune_iterations), "--batch", str(s.finetune_batch_actions),
                          "--scenario", s.scenario, "--horizon", str(s.horizon_s), "--seed", str(s.seed),
                          "--max-kl", str(s.finetune_max_kl), "--workers", "2", "--out", str(out)],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    with np.load(trial_dir / "policy" / "weights.npz") as a, np.load(out / "weights.npz") as b:
        assert sorted(a.files) == sorted(b.files)
        for k in a.files:
            assert np.array_equal(a[k], b[k]), k
    # a trial over several arenas and drawn physics: its spec gives the task, conditions and draws
    spread = tmp_path / "spread.toml"
    spread.write_text(spec.read_text().replace("horizon_s = 2.0\n", 'horizon_s = 2.0\nobstacles = ["step:0.04", '
                                               '"step:0.05"]\n[task.randomize]\nfloor_friction = [0.7, 1.3]\n'))
    studies.create("spread", spread)
    t2 = studies.run("spread", 1, sampling_workers=0).trials[0]
    d2 = studies.run_dir("spread") / "trials" / f"{t2.number:06d}"
    by_spec = subprocess.run([sys.executable, "-m", "roach_design.cli", "train", "finetune", "--policy", s.base_policy,
                              "--design", str(d2 / "design" / "design.toml"), "--spec", str(spread), "--workers", "2",
                              "--out", str(tmp_path / "by-spec")], capture_output=True, text=True)
    assert by_spec.returncode == 0, by_spec.stderr
    with np.load(d2 / "policy" / "weights.npz") as a, np.load(tmp_path / "by-spec" / "weights.npz") as b:
        assert all(np.array_equal(a[k], b[k]) for k in a.files)
    again = subprocess.run(res.args, capture_output=True, text=True)  # the same command: its result is there
    assert again.returncode == 0 and "already done" in again.stdout, again.stderr
    same = subprocess.run([sys.executable, "-m", "roach_design.cli", "train", "finetune", "--policy", str(out),
                           "--out", str(out)], capture_output=True, text=True)
    assert same.returncode == 2 and "--out" in same.stderr and "Traceback" not in same.stderr


def test_an_error_that_is_not_the_designs_stops_the_study_with_its_reason(tiny_study, monkeypatch) -> None:
    from policies import finetune

    studies.create("broken", tiny_study)

    def disk_full(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(finetune, "fine_tune", disk_full)  # the trial imports it when it runs
    with pytest.raises(StudyError, match="No space left on device"):
        studies.run("broken", 5, sampling_workers=0)
    st, _ = studies.load("broken")
    stopped = [t for t in st.trials if "stopped the study" in t.user_attrs.get("fail_reason", "")]
    assert len(stopped) == 1 and stopped[0].number == len(st.trials) - 1  # stopped there, not 5 FAILs
    reasons = {f["trial"]: f["reason"] for f in studies.status("broken")["failures"]}
    assert "No space left" in reasons[stopped[0].number]
    monkeypatch.undo()
    monkeypatch.setenv(studies.RUNS_ENV, str(studies.runs_root().parent))
    studies._requeue_interrupted(st)  # a trial with a reason is not retried on every run
    assert len(st.get_trials(states=(optuna.trial.TrialState.WAITING,))) == 0


def test_an_error_after_a_trial_was_told_is_not_mistaken_for_a_take_over(tiny_study) -> None:
    """A ValueError raised once Optuna has told a trial (here by a progress callback) is this
    process's own: it propagates, and the told trial keeps its rows and its state."""
    studies.create("told", tiny_study)

    class Progress(contextlib.nullcontext):  # a display that draws nothing
        def on_stage(self, number: int, stage: str) -> None:
            pass

        def on_trial(self, study, trial) -> None:
            raise ValueError("a progress bar that broke")

    with pytest.raises(ValueError, match="a progress bar that broke"):
        studies.run("told", 3, sampling_workers=0, progress=Progress())
    st, _ = studies.load("told")
    assert [t.state for t in st.trials] == [optuna.trial.TrialState.COMPLETE]  # the baseline, told, then the error
    trials = ds.dataset(studies.run_dir("told") / "results" / "trials", format="parquet").to_table().to_pandas()
    assert list(trials["trial"]) == [0]  # its rows stand


def test_a_trial_taken_over_between_an_artifacts_file_and_its_record_leaves_no_stray_file(
        tiny_study, monkeypatch) -> None:
    """Optuna writes an artifact's file, then records it on the trial; another worker fails
    the trial in between (its heartbeat went stale): the file no trial names is removed, the
    ones recorded before stay with the failed trial, and the worker goes on."""
    from search import objective

    studies.create("taken", tiny_study)
    calls = []

    def upload_late(*, artifact_store, file_path, study_or_trial):
        calls.append(file_path)
        if len(calls) == 2:  # the other worker's fail_stale_trials, while this one uploads
            study_or_trial.storage.set_trial_state_values(study_or_trial._trial_id, optuna.trial.TrialState.FAIL)
        return optuna.artifacts.upload_artifact(artifact_store=artifact_store, file_path=file_path,
                                                study_or_trial=study_or_trial)

    monkeypatch.setattr(objective, "upload_artifact", upload_late)
    st = studies.run("taken", 2, sampling_workers=0)
    assert [t.state for t in st.trials][0] == optuna.trial.TrialState.FAIL
    assert optuna.trial.TrialState.COMPLETE in [t.state for t in st.trials[1:]]  # the worker went on
    named = {m.artifact_id for t in st.trials for m in optuna.artifacts.get_all_artifact_meta(t, storage=st._storage)}
    on_disk = {p.name for p in (studies.run_dir("taken") / "artifacts").iterdir()}
    assert len(optuna.artifacts.get_all_artifact_meta(st.trials[0], storage=st._storage)) == 1  # recorded first
    assert on_disk == named
    assert not (studies.run_dir("taken") / "trials" / "000000").exists()  # nor its working folder
    trials = ds.dataset(studies.run_dir("taken") / "results" / "trials", format="parquet").to_table().to_pandas()
    assert 0 not in set(trials["trial"])  # its rows were dropped


def test_a_truncated_base_policy_stops_run_before_any_trial(tiny_study, tmp_path) -> None:
    studies.create("trunc", tiny_study)
    w = tmp_path / "base" / "weights.npz"
    w.write_bytes(w.read_bytes()[:100])
    with pytest.raises(StudyError, match="study.base_policy"):
        studies.run("trunc", 2, sampling_workers=0)
    assert all(t.state == optuna.trial.TrialState.WAITING for t in studies.load("trunc")[0].trials)  # none ran


def test_export_best_refuses_when_the_policy_is_gone(tiny_study, tmp_path) -> None:
    import shutil

    studies.create("gone", tiny_study)
    studies.run("gone", 2, sampling_workers=0)
    studies.confirm("gone", sampling_workers=0)
    shutil.rmtree(studies.run_dir("gone") / "confirm")
    with pytest.raises(StudyError, match="policy"):
        studies.export_best("gone", tmp_path / "best")
    assert not (tmp_path / "best").exists()


def test_the_best_of_several_confirmed_designs_is_judged_with_holms_adjustment() -> None:
    """The best is picked on the episodes it is then compared on: 11 against 2 discordant
    pairs (McNemar p = 0.022) is a result for one candidate, not for the best of three."""
    from search.confirm import CONFIRM_ATTR, summary

    base = [True] * 20 + [False] * 20
    best = [True] * 18 + [False] * 2 + [True] * 11 + [False] * 9  # 2 lost, 11 won against the baseline
    tie = list(base)

    def record(trial: int, ok: list[bool]) -> dict:
        return {"trial": trial, "baseline": trial == 0, "successes": ok, "success_rate": sum(ok) / len(ok)}

    for others, expected in (([], "better"), ([tie, tie], "not distinguishable")):
        study = optuna.create_study()
        designs = [base, best, *others]
        study.set_user_attr(CONFIRM_ATTR, {f"h{i}": record(i, ok) for i, ok in enumerate(designs)})
        s = summary(study)
        assert s["best"]["trial"] == 1 and s["mcnemar_p"] == pytest.approx(0.0225, abs=1e-4)
        assert s["compared"] == len(designs) - 1 and s["holm_p"] == pytest.approx(min(1, s["compared"] * 0.0225),
                                                                                 abs=1e-3)
        assert s["verdict"] == expected


def test_a_sheet_names_the_arenas_and_physics_its_rates_are_over_and_the_one_its_scene_holds() -> None:
    """A rate over 4-6 cm steps in three channels is not the rate of the one arena in scene.xml:
    the sheet lists the conditions in the order episodes meet them (episode i, condition i mod n)
    and says which one the scene and its Arena table hold."""
    spec = parse_spec(GOOD.replace('horizon_s = 2.0\n', 'horizon_s = 2.0\nobstacles = ["step:0.04", "slope:20"]\n'
                                   'channel_widths_m = [0.12, 0.30]\n[task.randomize]\nfloor_friction = [0.7, 1.3]\n'))
    design = spec.design(spec.baseline_params())
    text = "\n".join(task_lines(spec, design))
    order = ["step:0.04 in 0.12 m", "step:0.04 in 0.3 m", "slope:20 in 0.12 m", "slope:20 in 0.3 m"]
    assert [(d.arena.obstacle, d.arena.channel_width_m) for d in spec.conditions(design)] == [
        ("step", 0.12), ("step", 0.30), ("slope", 0.12), ("slope", 0.30)]
    assert "episode i in condition i mod 4 of these 4:" in text
    rows = [line.strip("| ").split(" | ") for line in text.splitlines() if line[:3] in ("| 0", "| 1", "| 2", "| 3")]
    assert rows == [["0", order[0] + " (scene.xml)"], *([str(i), o] for i, o in enumerate(order) if i)]
    assert "the `II` start, episodes of up to 2 s" in text and "floor_friction 0.7 to 1.3" in text
    assert "hold the first condition (step:0.04 in 0.12 m)" in text
    assert "scene.xml" not in "\n".join(task_lines(spec, design, scene=False))  # a report has no scene
    one = "\n".join(task_lines(parse_spec(GOOD), design))
    assert "in one arena: step:0.05 in 0.2 m (obstacle in channel width)." in one and "first condition" not in one


def test_the_exported_sheet_says_whether_the_best_was_shown_better_than_the_baseline(tiny_study, tmp_path) -> None:
    """A builder reads the build sheet, not the study: it carries the confirmed rates, the paired
    difference and its verdict; a best design inside the noise is exported with the baseline
    beside it, a best design shown better alone. The confirmed episodes are rewritten here to
    the two cases (the tiny study's own policies climb nothing)."""
    from search.confirm import CONFIRM_ATTR

    studies.create("ev", tiny_study)
    studies.run("ev", 4, sampling_workers=0)
    studies.confirm("ev", sampling_workers=0)
    study, _ = studies.load("ev")
    records = dict(study.user_attrs[CONFIRM_ATTR])
    (base_hash,) = [h for h, r in records.items() if r["baseline"]]
    (best_hash,) = [h for h, r in records.items() if not r["baseline"]]

    def rewrite(best: list[bool], base: list[bool]) -> None:
        for h, ok in ((best_hash, best), (base_hash, base)):
            records[h] = {**records[h], "successes": ok, "episodes": len(ok), "success_rate": sum(ok) / len(ok),
                          "ci95": [0.0, 1.0]}
        study.set_user_attr(CONFIRM_ATTR, records)

    rewrite([True] * 6 + [False] * 4 + [True] * 5 + [False] * 5, [True] * 9 + [False] * 11)  # +10 points: noise
    out = tmp_path / "close"
    assert studies.export_best("ev", out) == [out, out / "baseline"]
    sheet = (out / "build_sheet.md").read_text()
    assert "**not distinguishable from the baseline**" in sheet and "+10.0 points" in sheet
    assert "`baseline/`" in sheet and "it climbed 6 of its 10 episodes" in sheet  # the first fine-tune's half
    assert "in one arena: step:0.05 in 0.2 m (obstacle" in sheet and "| step height | 50 mm |" in sheet
    evaluation = json.loads((out / "evaluation.json").read_text())
    assert evaluation["verdict"] == "not distinguishable" and evaluation["confirmed"]["trial"] != 0
    assert json.loads((out / "baseline" / "evaluation.json").read_text())["confirmed"]["trial"] == 0
    assert Design.load(out / "baseline" / "design.toml") == load_spec(tiny_study).design(
        load_spec(tiny_study).baseline_params())
    assert "not shown better than this design" in (out / "baseline" / "build_sheet.md").read_text()

    rewrite([True] * 20, [False] * 20)  # 20 discordant pairs, all one way; exported over the last export
    assert studies.export_best("ev", out) == [out]
    sheet = (out / "build_sheet.md").read_text()
    assert "**better than the baseline**" in sheet and "+100.0 points" in sheet and "baseline/" not in sheet
    assert not (out / "baseline").exists()  # the earlier export's baseline would claim what this one does not


@pytest.mark.filterwarnings("ignore:PedAnovaImportanceEvaluator computes")  # the target is already low-is-better
def test_a_pareto_studys_importance_plot_ranks_what_makes_a_design_succeed() -> None:
    """Success needs x high; failure comes from y low. Optuna's default evaluator ranks what
    reaches low target values, so handed success itself it would put y first."""
    rng = np.random.default_rng(0)
    study = optuna.create_study(directions=["maximize", "minimize"])
    dist = {"x": FloatDistribution(0.0, 1.0), "y": FloatDistribution(0.0, 1.0)}
    for x, y in rng.uniform(size=(300, 2)):
        success = 0.5 + 0.4 * (x > 0.8) - 0.4 * (y < 0.1) + 0.01 * rng.standard_normal()
        study.add_trial(create_trial(params={"x": x, "y": y}, distributions=dist, values=[success, 1.0]))
    ranked = optuna.importance.get_param_importances(study, target=importance_target(["maximize", "minimize"]))
    assert list(ranked)[0] == "x", ranked
    assert importance_target(["maximize"]) is None  # a single objective: the study's own direction


def test_a_study_report_names_the_machines_its_trials_ran_on(tmp_path) -> None:
    """A study re-run on another machine class differs from the first rounding that differs:
    the report groups the trials by the machine their rows name, older rows counted apart."""
    here = machine_columns(trained_on())
    other = {**here, "machine_numpy_simd": here["machine_numpy_simd"] + ",AVX512F", "machine_openblas_core": "SkylakeX"}
    store = ResultStore(tmp_path)
    for i, where in enumerate([here, other, here, {c: None for c in MACHINE_COLUMNS}]):
        store.write_trial({"trial": i, "state": "COMPLETE", **where})
    trials = store.read_trials().to_pandas()
    assert list(trials["machine_openblas_core"][:3]) == [here["machine_openblas_core"], "SkylakeX",
                                                         here["machine_openblas_core"]]
    assert trials["machine_cpu"].isna().tolist() == [False, False, False, True]
    lines = machine_lines(trials)
    simd = here["machine_numpy_simd"].replace(",", ", ")
    assert lines[1].startswith(f"  - 2 trials on {here['machine_cpu']}: numpy {here['machine_numpy']} (SIMD "
                               f"{simd}, OpenBLAS {here['machine_openblas_core']})")
    assert lines[2].startswith("  - 1 trial on") and ", AVX512F, OpenBLAS SkylakeX" in lines[2]
    assert lines[3] == "  - 1 trial without a machine record (a row written before it)" and len(lines) == 4


def test_a_pruner_sees_each_trial_at_the_iterations_it_has_done(tmp_path, monkeypatch) -> None:
    """Optuna's step is the fine-tune iterations done (1, 2, ...), so n_warmup_steps = k lets a
    trial be stopped only once k iterations are done, and the dashboard's curve starts at 1."""
    monkeypatch.setenv(studies.RUNS_ENV, str(tmp_path / "runs"))
    torch.manual_seed(0)
    checkpoint.save(TRPO(OBS_DIM, ACT_DIM), tmp_path / "base")
    spec = tmp_path / "spec.toml"
    spec.write_text(f'[study]\nbase_policy = "{tmp_path / "base"}"\nseed = 3\n' + GOOD.replace(
        "finetune_iterations = 1", "finetune_iterations = 2").replace(
        '[space]', '[pruner]\nkind = "median"\nn_startup_trials = 1\nn_warmup_steps = 2\nepisodes = 20\n[space]'))
    assert load_spec(spec).make_pruner()._n_warmup_steps == 2
    st = studies.run(studies.create("pruned", spec).study_name, 2, sampling_workers=0)
    done = [t for t in st.trials if t.state != optuna.trial.TrialState.FAIL]
    assert done and all(sorted(t.intermediate_values) == [1, 2] for t in done)


def test_the_same_space_written_in_another_order_is_the_same_spec(tiny_study, tmp_path) -> None:
    """--load-if-exists refuses another spec, but [space]'s fields reordered are the same search."""
    studies.create("order", tiny_study)
    text = tiny_study.read_text()
    a, b = '"robot.body_width_m" = { choices = [0.04, 0.06] }\n', '"robot.k_rel" = { value = 9.74 }\n'
    moved = tmp_path / "moved.toml"
    moved.write_text(text.replace(a, "").replace(b, b + a))
    assert moved.read_text() != text
    studies.create("order", moved, load_if_exists=True)
    changed = tmp_path / "changed.toml"
    changed.write_text(text.replace("[0.04, 0.06]", "[0.05, 0.06]"))
    with pytest.raises(StudyError, match=r"changed: .*robot\.body_width_m"):
        studies.create("order", changed, load_if_exists=True)


def test_a_lost_trial_noticed_twice_runs_once_and_leaves_no_row_of_its_own(tiny_study) -> None:
    """Two workers starting together both requeue an interrupted trial: the first retry runs, the
    second fails at once with why. A trial killed after its rows were written but before Optuna
    recorded its end loses those rows when it is retried, so only the retry's stand."""
    studies.create("twice", tiny_study)
    st = studies.run("twice", 1, sampling_workers=0)  # the baseline
    root = studies.run_dir("twice") / "results" / "trials"
    lost = st.ask(fixed_distributions=st.trials[0].distributions | {})
    shutil.copy(root / "part-000000.parquet", root / f"part-{lost.number:06d}.parquet")  # rows written, then killed
    st.tell(lost, state=optuna.trial.TrialState.FAIL)
    frozen = st.trials[lost.number]
    assert frozen.params and not frozen.user_attrs.get("fail_reason")
    for _ in range(2):  # two workers, neither seeing the other's retry yet
        st.enqueue_trial(frozen.params, user_attrs={"retry_of": lost.number, "baseline": False})
    st = studies.run("twice", 2, sampling_workers=0)
    first, second = (t for t in st.trials if studies.retry_of(t) == lost.number)
    assert first.state == optuna.trial.TrialState.COMPLETE and second.state == optuna.trial.TrialState.FAIL
    assert f"a second retry of trial {lost.number}, which trial {first.number} retries" in \
        second.user_attrs["fail_reason"]
    rows = ds.dataset(root, format="parquet").to_table().to_pandas()
    assert sorted(rows["trial"]) == [0, first.number, second.number]  # none left for the lost trial


def test_a_study_run_from_another_folder_adds_to_its_own_results(tiny_study, tmp_path, monkeypatch) -> None:
    """With --storage from another folder, the rows go to the run folder create recorded, not to
    a second set under that folder's runs/; $ROACH_DESIGN_RUNS, when set, still decides."""
    studies.create("away", tiny_study)
    home = studies.run_dir("away").resolve()
    url = (home / "storage.txt").read_text().strip()
    monkeypatch.delenv(studies.RUNS_ENV)
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(tmp_path / "elsewhere")
    st = studies.run("away", 1, storage=url, sampling_workers=0)
    assert studies.study_folder(st, "away") == home and (home / "results" / "trials" / "part-000000.parquet").exists()
    assert not (tmp_path / "elsewhere" / "runs").exists()
    monkeypatch.setenv(studies.RUNS_ENV, str(tmp_path / "other"))
    assert studies.study_folder(st, "away") == tmp_path / "other" / "studies" / "away"


def test_a_confirmations_episodes_start_apart_from_every_training_path_and_the_screen() -> None:
    """What makes a confirmation fresh: none of its episode seeds is a training path's seed of any
    fine-tune (the screen's or its own) nor a screening episode's, for the committed study's spec.
    (A screen evaluates on its fine-tune's seed: path_seed(s, i) == path_seed(s, i, 0, 0).)"""
    from roach_design.core.seeding import path_seed
    from roach_design.sim.sampling import BATCH_SHARDS
    from search.confirm import eval_seed

    spec = load_spec("studies/magnets-and-tether.toml")
    task, per = spec.confirm_finetune_task(), spec.confirm_episodes // spec.confirm_finetune_seeds

    def training(seed: int, t) -> set[int]:  # every seed Sampler.collect can give a path
        paths = -(-t.batch_actions // BATCH_SHARDS)
        return {path_seed(seed, i, w, k) for i in range(t.iterations) for w in range(BATCH_SHARDS)
                for k in range(paths)}

    confirm = {path_seed(eval_seed(spec, j), i) for j in range(spec.confirm_finetune_seeds) for i in range(per)}
    trained = training(spec.seed, spec.finetune_task()).union(
        *(training(spec.confirm_finetune_seed(j), task) for j in range(spec.confirm_finetune_seeds)))
    screen = {path_seed(spec.seed, i) for i in range(spec.eval_episodes)}
    assert len(confirm) == spec.confirm_episodes and not confirm & (trained | screen)
    assert path_seed(spec.seed, 1) == path_seed(spec.seed, 1, 0, 0) and path_seed(spec.seed, 1) in screen & trained
