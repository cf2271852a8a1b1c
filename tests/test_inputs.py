"""Every broken input a user can hand a command is refused before any work: exit 2, one line a mistake.

The corpus below is the suite's own collection of broken files (garbage bytes, empty,
huge numbers, wrong types, truncated archives) and bad options. Each is fed through
every command that reads it, in-process, with the simulator made to fail loudly if it
is ever started: a case passes only if the command stops with exit code 2 and an error
message before any episode runs. A few cases also run as real processes, to check what
reaches the terminal.
"""

from __future__ import annotations

import io
import json
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from policies import checkpoint
from policies.curriculum import load_curriculum
from policies.trpo import TRPO, TRPOConfig
from roach_design.cli import main
from roach_design.core.errors import SpecError
from roach_design.sim import env as env_module
from roach_design.sim import sampling
from roach_design.sim.env import ACT_DIM, OBS_DIM
from search.spec import load_spec
from search.storage import absolute_sqlite

GARBAGE = bytes(range(256)) * 8
PANEL = Path(__file__).resolve().parents[1] / "studies" / "panel.toml"
HUGE = "1" + "0" * 400

DESIGNS = {
    "garbage": GARBAGE,
    "not-toml": b"[magnets\ncover_m = 0.001\n",
    "huge-int": f"[magnets]\ncover_m = {HUGE}\n".encode(),
    "string-number": b'[magnets]\ncover_m = "0.001"\n',
    "nan": b"[magnets]\ncover_m = nan\n",
    "inf": b"[magnets]\ncover_m = inf\n",
    "list": b"[magnets]\ncover_m = [1, 2]\n",
    "bad-choice": b"[magnets]\ngrade = 42\n",
    "quoted-bool": b'[arena]\nwalls = "false"\n',
    "unknown-table": b"[nosuch]\nx = 1\n",
    "out-of-range": b"[arena]\nchannel_width_m = 0.03\n",
}

SPEC_OK = """
[study]
base_policy = "{base}"
[budget]
finetune_iterations = 1
finetune_batch_actions = 60
eval_episodes = 2
[space]
"magnets.cover_m" = {{ low = 0.0005, high = 0.003 }}
"""

SPEC_BROKEN = {
    "garbage": GARBAGE,
    "empty": b"",
    "no-space": b"[budget]\neval_episodes = 4\n",
    "huge-int": SPEC_OK.replace("eval_episodes = 2", f"eval_episodes = {HUGE}").encode(),
    "huge-budget": SPEC_OK.replace("eval_episodes = 2", "eval_episodes = 1000000000000").encode(),
    "huge-batch": SPEC_OK.replace("finetune_batch_actions = 60", "finetune_batch_actions = 1000000000000").encode(),
    "zero-kl": SPEC_OK.replace("eval_episodes = 2", "eval_episodes = 2\nfinetune_max_kl = 0.0").encode(),
    "float-count": SPEC_OK.replace("eval_episodes = 2", "eval_episodes = 2.5").encode(),
    "empty-choices": SPEC_OK.replace("{{ low = 0.0005, high = 0.003 }}", "{{ choices = [] }}").encode(),
    "step-zero": SPEC_OK.replace("high = 0.003 }}", "high = 0.003, step = 0 }}").encode(),
    "quoted-log": SPEC_OK.replace("high = 0.003 }}", 'high = 0.003, log = "false" }}').encode(),
    "string-bound": SPEC_OK.replace("low = 0.0005", 'low = "a"').encode(),
    "low-above-high": SPEC_OK.replace("low = 0.0005", "low = 0.0029").replace("high = 0.003", "high = 0.001").encode(),
    "string-startup": (SPEC_OK + '[sampler]\nn_startup_trials = "5"\n').encode(),
    "string-seed": SPEC_OK.replace("[study]", '[study]\nseed = "0"').encode(),
    "negative-seed": SPEC_OK.replace("[study]", "[study]\nseed = -1").encode(),
    "bool-horizon": (SPEC_OK + "[task]\nhorizon_s = true\n").encode(),
    "inf-horizon": (SPEC_OK + "[task]\nhorizon_s = inf\n").encode(),
    "table-not-table": b"study = 5\n[space]\n\"magnets.cover_m\" = { low = 0.0005, high = 0.003 }\n",
    "unknown-key": (SPEC_OK + "[budget2]\nx = 1\n").encode(),
}

CURRICULA = {
    "garbage": GARBAGE,
    "empty": b"",
    "huge-int": f'[[stage]]\nname = "a"\nmax_iterations = {HUGE}\n'.encode(),
    "string-int": b'[[stage]]\nname = "a"\nhorizon_actions = "100"\n',
    "negative": b'[[stage]]\nname = "a"\nmax_iterations = -1\n',
    "no-name": b"[[stage]]\nreward = \"r4\"\n",
    "bad-kind": b'[[stage]]\nname = "a"\nkind = "x"\n',
    "quoted-bool": b'[[stage]]\nname = "a"\nwalls = "yes"\n',
    "string-not-list": b'[[stage]]\nname = "a"\nimitation_obstacles = "step:0.05"\n',
    "stage-not-table": b"stage = 5\n",
    "stages-not-tables": b"stage = [1, 2]\n",
    "nan-weight": b'[[stage]]\nname = "a"\nheight_weight = nan\n',
    "mix-weights-short": b'[[stage]]\nname = "a"\nstart = "mix"\nmix_weights = [1, 2]\n',
    "mix-weights-negative": b'[[stage]]\nname = "a"\nstart = "mix"\nmix_weights = [1, 1, -1, 1]\n',
    "mix-weights-zero": b'[[stage]]\nname = "a"\nstart = "mix"\nmix_weights = [0, 0, 0, 0]\n',
    "mix-weights-text": b'[[stage]]\nname = "a"\nstart = "mix"\nmix_weights = ["II"]\n',
    "same-name-twice": b'[[stage]]\nname = "a"\n[[stage]]\nname = "a"\n',
    "name-with-a-path": b'[[stage]]\nname = "a/../../b"\n',
    "empty-name": b'[[stage]]\nname = ""\n',
    "min-above-max": b'[[stage]]\nname = "a"\nmin_iterations = 60\nmax_iterations = 50\n',
    "step-too-high": b'[[stage]]\nname = "a"\nstep_height_m = 0.15\n',
}


@pytest.fixture
def no_work(monkeypatch):
    """Starting the simulator at all fails the case: validation must come first."""
    def refuse(*a, **k):
        raise AssertionError("work started before the input was checked")

    monkeypatch.setattr(sampling.Sampler, "__init__", refuse)
    monkeypatch.setattr(env_module.ClimbEnv, "__init__", refuse)


@pytest.fixture
def base(tmp_path):
    torch.manual_seed(0)
    return checkpoint.save(TRPO(OBS_DIM, ACT_DIM), tmp_path / "base")


def _broken_checkpoints(tmp_path, base) -> dict[str, str]:
    out = {}
    real = (base / checkpoint.WEIGHTS).read_bytes()
    meta = (base / checkpoint.META).read_text()
    cases = {
        "zero-byte-npz": (b"", meta), "garbage-npz": (GARBAGE, meta), "truncated-npz": (real[: len(real) // 2], meta),
        "garbage-json": (real, GARBAGE), "list-json": (real, b"[]"),
        "missing-trpo": (real, json.dumps({**json.loads(meta), "trpo": None})),
        "string-dims": (real, json.dumps({**json.loads(meta), "obs_dim": "29"})),
    }
    arrays = dict(np.load(base / checkpoint.WEIGHTS))
    arrays["policy.log_std"] = arrays["policy.log_std"] * np.nan  # a diverged run's weights
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    cases["nan-weights"] = (buf.getvalue(), meta)
    buf = io.BytesIO()
    np.savez(buf, **{**arrays, "policy.log_std": np.array([object()])})  # needs pickle to load
    cases["pickled-npz"] = (buf.getvalue(), meta)
    for name, (weights, meta_text) in cases.items():
        d = tmp_path / "ck" / name
        d.mkdir(parents=True)
        (d / checkpoint.WEIGHTS).write_bytes(weights)
        meta_path = d / checkpoint.META
        meta_path.write_bytes(meta_text) if isinstance(meta_text, bytes) else meta_path.write_text(meta_text)
        out[name] = str(d)
    other = checkpoint.save(TRPO(5, 2), tmp_path / "ck" / "other-sizes")  # a whole checkpoint, for another task
    out["other-sizes"] = str(other)
    mixed = tmp_path / "ck" / "weights-of-another-size"
    mixed.mkdir()
    (mixed / checkpoint.WEIGHTS).write_bytes((other / checkpoint.WEIGHTS).read_bytes())
    (mixed / checkpoint.META).write_text(meta)
    out["weights-of-another-size"] = str(mixed)
    # a later save's weights beside the metadata before them: a kill between the two files
    later = checkpoint.save(TRPO(OBS_DIM, ACT_DIM, TRPOConfig(seed=1)), tmp_path / "ck" / "later")
    torn = tmp_path / "ck" / "weights-newer-than-metadata"
    torn.mkdir()
    (torn / checkpoint.WEIGHTS).write_bytes((later / checkpoint.WEIGHTS).read_bytes())
    (torn / checkpoint.META).write_text(meta)
    out["weights-newer-than-metadata"] = str(torn)
    return out


def _refused(args: list[str]) -> str:
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 2, f"{args}: exit {res.exit_code}\n{res.output}\n{res.exception!r}"
    assert isinstance(res.exception, SystemExit), f"{args}: {res.exception!r}"
    assert "error" in res.output.lower(), f"{args}: {res.output}"
    assert "Traceback" not in res.output
    return res.output


def test_every_broken_design_file_is_refused_by_every_command(tmp_path, base, no_work) -> None:
    for name, blob in DESIGNS.items():
        f = tmp_path / f"design-{name}.toml"
        f.write_bytes(blob)
        out = str(tmp_path / "out" / name)
        for args in (["design", "--design", f], ["export-mjcf", "--design", f, "--out", out],
                     ["magnets", "--design", f],
                     ["evaluate", "--controller", "scripted", "--design", f, "--episodes", "1"],
                     ["render", "--controller", "scripted", "--design", f, "--out", f"{out}.png"],
                     ["train", "finetune", "--policy", str(base), "--design", f, "--out", out]):
            _refused([str(a) for a in args])
    _refused(["design", "--design", str(tmp_path)])  # a folder, not a file
    assert not (tmp_path / "out").exists()  # nothing was written for a refused input


def test_every_broken_spec_is_refused(tmp_path, base, no_work, monkeypatch) -> None:
    monkeypatch.setenv("ROACH_DESIGN_RUNS", str(tmp_path / "runs"))
    for name, blob in SPEC_BROKEN.items():
        f = tmp_path / f"spec-{name}.toml"
        f.write_bytes(blob.replace(b"{base}", str(base).encode()) if b"{base}" in blob else blob)
        _refused(["study", "create", f"s-{name}", "--spec", str(f)])
        _refused(["bench", "trial", "--spec", str(f)])


def test_every_broken_curriculum_is_refused(tmp_path, no_work) -> None:
    for name, blob in CURRICULA.items():
        f = tmp_path / f"cur-{name}.toml"
        f.write_bytes(blob)
        _refused(["train", "base", "--curriculum", str(f), "--out", str(tmp_path / "t")])
        _refused(["train", "select", "--curriculum", str(f), "--out", str(tmp_path / "t")])


def _curriculum_mistakes(tmp_path, text: str) -> SpecError:
    f = tmp_path / "cur.toml"
    f.write_text(text)
    with pytest.raises(SpecError) as err:
        load_curriculum(f)
    return err.value


def test_a_curriculum_with_several_mistakes_lists_every_one(tmp_path) -> None:
    err = _curriculum_mistakes(tmp_path, '[defaults]\nhorizon_actions = "100"\n[[stage]]\nname = "a"\n'
                               'max_iterations = -1\nwings = 2\n[[stage]]\nreward = "r4"\n[[stage]]\nname = "c"\n'
                               'kind = "x"\n[nosuch]\n')
    assert [e.path for e in err.errors()] == ["nosuch", "defaults.horizon_actions", "stage[0].wings",
                                              "stage[0].max_iterations", "stage[1].name", "stage[2].kind"]


def test_a_defaults_mistake_is_named_in_defaults_once(tmp_path) -> None:
    """A [defaults] value that fails in every stage taking it is one mistake of [defaults], with the
    stages it reached, not one of each stage's; a stage that sets the field itself answers for it."""
    err = _curriculum_mistakes(tmp_path, '[defaults]\nobstacle = "stairs"\nmin_iterations = 60\n[[stage]]\n'
                               'name = "a"\nmax_iterations = 50\n[[stage]]\nname = "b"\nmax_iterations = 50\n'
                               '[[stage]]\nname = "c"\nobstacle = "wall"\nmin_iterations = 1\n')
    assert sorted(e.path for e in err.errors()) == ["defaults.min_iterations", "defaults.obstacle",
                                                    "stage[2].obstacle"]
    assert "(stages 0, 1 take it from [defaults])" in str(err)


def test_a_stage_mistake_names_the_stage_field(tmp_path) -> None:
    """Not the Design's or the environment's field that the stage's value reached."""
    err = _curriculum_mistakes(tmp_path, '[[stage]]\nname = "a"\nstep_height_m = 0.15\nreward = "r9"\n'
                               '[[stage]]\nname = "b"\nstart = "IV"\nreward = "r9"\n[[stage]]\nname = "a"\n')
    assert [e.path for e in err.errors()] == ["stage[0].step_height_m", "stage[0].reward", "stage[1].start",
                                              "stage[1].reward", "stage[2].name"]  # each stage's every mistake
    assert "0.005 to 0.08" in str(err)  # the Design's own range, the one the stage is held to


def test_a_spec_mistake_names_the_spec_field(tmp_path, base) -> None:
    """A channel width the task sets, and a broken base policy the bench reads from the spec."""
    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC_OK.format(base=base) + "[task]\nchannel_widths_m = [0.01]\n")
    with pytest.raises(SpecError, match=r"'task.channel_widths_m' = 0.01"):
        load_spec(spec)
    spec.write_text(SPEC_OK.format(base=tmp_path / "no-such-policy"))
    res = CliRunner().invoke(main, ["bench", "finetune", "--spec", str(spec), "--panel", str(PANEL)])
    assert res.exit_code == 2 and "'study.base_policy'" in res.output, res.output


def test_a_hand_edited_bench_run_is_refused_with_what_it_lacks(tmp_path) -> None:
    row = {"design": "default", "zero_shot": 0.5, "fine_tuned": 0.5, "difference": 0.0,
           "zero_shot_outcomes": "10", "fine_tuned_outcomes": "01"}
    good = {"policy": "policies/base", "seed": 1, "episodes": 2,
            "finetune": {"seed": 0, "max_kl": 0.01, "iterations": 1, "batch_actions": 60},
            "designs": [row]}
    broken = {"no-seed": {**good, "seed": None}, "designs-an-int": {**good, "designs": 3},
              "row-an-int": {**good, "designs": [3]}, "no-name": {**good, "designs": [{**row, "design": None}]},
              "short-outcomes": {**good, "designs": [{**row, "fine_tuned_outcomes": "0"}]},
              "letters": {**good, "designs": [{**row, "fine_tuned_outcomes": "xx"}]},
              "empty-finetune": {**good, "finetune": {}},
              "difference-not-its-outcomes": {**good, "designs": [{**row, "difference": 0.5}]}}
    ok, other = tmp_path / "ok.json", tmp_path / "other-draw.json"
    ok.write_text(json.dumps(good))
    other.write_text(json.dumps({**good, "seed": 2, "finetune": {**good["finetune"], "seed": 1}}))
    for args in (["compare", str(ok), str(ok)], ["draws", str(ok), str(other)]):  # the good ones are read
        assert CliRunner().invoke(main, ["bench", *args], catch_exceptions=False).exit_code == 0
    for name, run in broken.items():
        f = tmp_path / f"{name}.json"
        f.write_text(json.dumps(run))
        _refused(["bench", "compare", str(ok), str(f)])
        _refused(["bench", "draws", str(ok), str(f)])


def test_a_relative_sqlite_path_is_kept_absolute(tmp_path, base, monkeypatch) -> None:
    """So the study is found again from any folder, not only the one it was created in."""
    monkeypatch.setenv("ROACH_DESIGN_RUNS", str(tmp_path / "runs"))
    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC_OK.format(base=base))
    (tmp_path / "here").mkdir()
    monkeypatch.chdir(tmp_path / "here")
    res = CliRunner().invoke(main, ["study", "create", "rel", "--spec", str(spec), "--storage", "sqlite:///rel.db"])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "runs" / "studies" / "rel" / "storage.txt").read_text().strip() == \
        f"sqlite:///{tmp_path / 'here' / 'rel.db'}"
    monkeypatch.chdir(tmp_path)
    assert CliRunner().invoke(main, ["study", "status", "rel"]).exit_code == 0
    # re-created without --storage: the study's own storage.txt, not a new empty one in the default file
    res = CliRunner().invoke(main, ["study", "create", "rel", "--spec", str(spec), "--load-if-exists"])
    assert res.exit_code == 0, res.output
    folder = tmp_path / "runs" / "studies" / "rel"
    assert (folder / "storage.txt").read_text().strip() == f"sqlite:///{tmp_path / 'here' / 'rel.db'}"
    assert not (folder / "study.db").exists()
    for name in ("ite", "lite", "sql"):  # a file name that is also part of the scheme stays the file's
        assert absolute_sqlite(f"sqlite:///{name}?timeout=5") == f"sqlite:///{tmp_path / name}?timeout=5"


def test_a_default_file_missing_from_another_folder_names_that_folder(tmp_path, no_work, monkeypatch) -> None:
    """The studies/*.toml and policies/base defaults exist at the repository root only: from elsewhere the
    error says which folder the path the user never typed was read from."""
    monkeypatch.chdir(tmp_path)
    panel = str(Path(__file__).resolve().parents[1] / "studies" / "panel.toml")
    for args in (["bench", "finetune", "--episodes", "1"], ["bench", "trial"],
                 ["bench", "finetune", "--panel", panel, "--episodes", "1"]):  # the default policies/base
        said = _refused(args)
        assert f"read from the current folder, {tmp_path}" in said, said


def test_a_misspelt_key_is_answered_with_its_likely_fix(tmp_path, base) -> None:
    """A typo is the usual unknown key: the message names the nearest known one before the long list,
    and a key like no known one gets the list alone."""
    cases = {  # file kind, its text, the fix the message must name
        "design": ("[tether]\nlenght_m = 0.3\n", "did you mean 'tether.length_m'?"),
        "spec-budget": (SPEC_OK.replace("eval_episodes", "eval_episode"), "did you mean 'eval_episodes'?"),
        "spec-space": (SPEC_OK.replace('"magnets.cover_m"', '"magnets.covre_m"'), "did you mean 'magnets.cover_m'?"),
        "curriculum": ('[[stage]]\nname = "a"\nmax_iteration = 3\n', "did you mean 'max_iterations'?"),
        "far": ("[robot]\nwings = 2\n", None),
    }
    for name, (text, fix) in cases.items():
        f = tmp_path / f"{name}.toml"
        f.write_text(text.replace("{base}", str(base)).replace("{{", "{").replace("}}", "}"))
        args = {"design": ["design", "--design"], "spec": ["bench", "trial", "--spec"],
                "curriculum": ["train", "select", "--out", str(tmp_path / "t"), "--curriculum"],
                "far": ["design", "--design"]}[name.split("-")[0]]
        res = CliRunner().invoke(main, [*args, str(f)])
        assert res.exit_code == 2, (name, res.output)
        assert (fix in res.output) if fix else ("did you mean" not in res.output), (name, res.output)


def test_every_broken_checkpoint_is_refused(tmp_path, base, no_work, monkeypatch) -> None:
    monkeypatch.setenv("ROACH_DESIGN_RUNS", str(tmp_path / "runs"))
    for name, ck in _broken_checkpoints(tmp_path, base).items():
        said = _refused(["evaluate", "--policy", ck, "--episodes", "1"])
        assert "allow_pickle" not in said and "unsafe" not in said, (name, said)  # numpy's advice fits no option here
        assert name != "weights-newer-than-metadata" or "sha256 differs" in said, said
        _refused(["render", "--policy", ck, "--out", str(tmp_path / "r.png")])
        _refused(["train", "finetune", "--policy", ck, "--out", str(tmp_path / "ft")])
        _refused(["train", "select", "--out", ck])
        spec = tmp_path / f"spec-{name}.toml"
        spec.write_text(SPEC_OK.format(base=ck))
        _refused(["study", "create", f"ck-{name}", "--spec", str(spec)])


def test_every_bad_option_is_refused_before_work(tmp_path, base, no_work, monkeypatch) -> None:
    monkeypatch.setenv("ROACH_DESIGN_RUNS", str(tmp_path / "runs"))
    a_file = tmp_path / "a-file"
    a_file.write_text("x")
    ev = ["evaluate", "--controller", "scripted"]
    for extra in (["--horizon", "inf"], ["--horizon", "nan"], ["--horizon", "-1"], ["--horizon", "1e9"],
                  ["--seed", "-1"], ["--seed", "1" + "0" * 30], ["--episodes", "0"], ["--episodes", "1000000000000"],
                  ["--workers", "-1"], ["--start-x", "nan"], ["--scenario", "I", "--start-x", "0", "--start-y", "0"],
                  ["--scenario", "I", "--start-x", "-0.05"], ["--scenario", "I", "--start-y", "0.5"],
                  ["--scenario", "V"], ["--obstacle", "stair:3"], ["--obstacle", "step:0.5"],
                  ["--out", str(a_file / "sub")], ["--out", "/proc/no-such-place/out"],
                  ["--out", ""], ["--start-x", "-0.5"], ["--scenario", "II", "--start-y", "0.01"],
                  ["--obstacle", "flat:3"], ["--obstacle", ""], ["--obstacle", "slope:nan"]):
        _refused(ev + extra)
    # a group option before a sub-command would be dropped by click, and the sub-command run on its defaults
    for before, sub in ((["--episodes", "3"], "table"), (["--design", str(a_file)], "map"),
                        (["--obstacle", "step:0.06"], "table")):
        res = CliRunner().invoke(main, ["evaluate", *before, sub, "--controller", "scripted", "--out",
                                        str(tmp_path / "t")])
        assert res.exit_code == 2 and f"{before[0]} given before '{sub}'" in res.output, res.output
    _refused(["train", "select", "--out", str(base)])  # a checkpoint, not a train base folder with stages/
    _refused(["bench", "trpo", "--gym", "No-such-task-v0"])
    _refused(["bench", "trpo", "--gym", ""])
    ft = ["train", "finetune", "--policy", str(base)]
    shutil.copytree(base, tmp_path / "other")  # another checkpoint: never overwritten
    for extra in (["--batch", "0", "--out", str(tmp_path / "f")], ["--iterations", "-1", "--out", str(tmp_path / "f")],
                  ["--out", str(base)], ["--out", str(a_file)], ["--horizon", "inf", "--out", str(tmp_path / "f")],
                  ["--out", str(tmp_path / "other")]):
        _refused(ft + extra)
    for extra in (["--out", str(tmp_path / "x.txt")], ["--out", str(tmp_path)], ["--width", "0", "--out", "x.png"],
                  ["--out", str(tmp_path / "x.png") + "/"]):
        _refused(["render", "--controller", "scripted"] + extra)
    _refused(["train", "base", "--out", str(a_file)])
    seed = json.loads((base / "checkpoint.json").read_text())["trpo"]["seed"]  # a resume keeps the run's settings
    said = _refused(["train", "base", "--out", str(base), "--seed", str(seed + 1)])
    assert "a resumed run keeps its settings" in said
    _refused(["train", "base", "--batch", "0", "--out", str(tmp_path / "b")])
    _refused(["train", "base", "--stop-after", "no-such-stage", "--out", str(tmp_path / "b")])
    _refused(["train", "base", "--start-at", "no-such-stage", "--init", str(base), "--out", str(tmp_path / "b")])
    _refused(["train", "base", "--start-at", "climb-edge", "--out", str(tmp_path / "b")])  # needs --init
    for bad in ("climb-edge", "climb-edge=0", "climb-edge=x", "climb-edge=\u00b2", "no-such-stage=5",
                "imitate-scripted=5"):
        _refused(["train", "base", "--iterations", bad, "--out", str(tmp_path / "b")])
    # study commands: bad counts, ports, a study that does not exist
    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC_OK.format(base=base))
    CliRunner().invoke(main, ["study", "create", "ok", "--spec", str(spec)], catch_exceptions=False)
    for args in (["study", "run", "ok", "--trials", "0"], ["study", "run", "ok", "--trials", "1", "--workers", "0"],
                 ["study", "run", "ok", "--trials", "1", "--timeout", "nan"],
                 ["study", "run", "ok", "--trials", "1", "--sampling-workers", "-1"],
                 ["study", "dashboard", "ok", "--port", "0"], ["study", "dashboard", "ok", "--port", "70000"],
                 ["study", "status", "no-such-study"], ["study", "status", "bad name!"],
                 ["study", "status", "ok", "--storage", "sqlite:///"],  # in memory: no study, ever
                 ["study", "create", "mem", "--spec", str(spec), "--storage", "sqlite:///:memory:"],
                 ["study", "create", "new", "--spec", str(spec), "--replace-spec"],  # nothing to replace
                 ["study", "run", "no-such-study", "--trials", "1"],
                 ["study", "export-best", "ok", "--out", str(a_file)],
                 ["study", "create", "ok", "--spec", str(spec)]):  # exists, no --load-if-exists
        _refused(args)
    res = CliRunner().invoke(main, ["study", "dashboard", "no-such-study"])
    assert res.exit_code == 2 and "http" not in res.output, res.output  # no server announced that never starts
    dup = tmp_path / "dup-panel.toml"
    dup.write_text('[[design]]\nname = "a"\n[[design]]\nname = "a"\n"magnets.cover_m" = 0.001\n')
    _refused(["bench", "finetune", "--panel", str(dup), "--policy", str(base)])  # runs pair designs by name
    both = CliRunner().invoke(main, ["study", "run", "ok", "--trials", "2", "--workers", "2",
                                     "--sampling-workers", "2"])  # each trial process samples in itself
    assert both.exit_code == 2 and "'--sampling-workers' = 2" in both.output and "samples in itself" in both.output
    # a storage that cannot open: the driver's reason once, after the URL
    res = CliRunner().invoke(main, ["study", "create", "nowhere", "--spec", str(spec),
                                    "--storage", f"sqlite:///{a_file}/sub/x.db"])
    assert res.exit_code == 2 and res.output.count("unable to open database file") == 1, res.output
    assert not (tmp_path / "runs" / "studies" / "nowhere").exists()  # nor an empty run folder left behind
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        _refused(["study", "dashboard", "ok", "--port", str(busy.getsockname()[1])])


def test_a_deleted_study_database_is_an_error_not_a_new_study(tmp_path, base, monkeypatch) -> None:
    monkeypatch.setenv("ROACH_DESIGN_RUNS", str(tmp_path / "runs"))
    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC_OK.format(base=base))
    CliRunner().invoke(main, ["study", "create", "gone", "--spec", str(spec)], catch_exceptions=False)
    db = tmp_path / "runs" / "studies" / "gone" / "study.db"
    assert db.is_file()
    db.unlink()
    res = CliRunner().invoke(main, ["study", "status", "gone"])
    assert res.exit_code == 2 and "missing" in res.output and not db.exists()
    db.write_bytes(b"")  # an empty file: refused and left empty, not given a new study's tables
    res = CliRunner().invoke(main, ["study", "status", "gone"])
    assert res.exit_code == 2 and "0 bytes" in res.output and db.stat().st_size == 0, res.output
    pointer = tmp_path / "runs" / "studies" / "gone" / "storage.txt"  # a URL the user wrote there by hand
    pointer.write_text("postgresql://nobody@127.0.0.1:1/none\n")
    res = CliRunner().invoke(main, ["study", "status", "gone"])
    assert res.exit_code == 2 and f"'{pointer}'" in res.output and "--storage" not in res.output, res.output


def test_load_if_exists_with_another_spec_is_refused_with_a_diff(tmp_path, base, monkeypatch) -> None:
    monkeypatch.setenv("ROACH_DESIGN_RUNS", str(tmp_path / "runs"))
    first, second, third = (tmp_path / f"{n}.toml" for n in ("a", "b", "c"))
    first.write_text(SPEC_OK.format(base=base))
    second.write_text(SPEC_OK.format(base=base).replace("eval_episodes = 2", "eval_episodes = 3"))
    third.write_text(SPEC_OK.format(base=base).replace("high = 0.003", "high = 0.002"))
    run = CliRunner().invoke
    assert run(main, ["study", "create", "s", "--spec", str(first)]).exit_code == 0
    assert run(main, ["study", "create", "s", "--spec", str(first), "--load-if-exists"]).exit_code == 0  # same spec
    res = run(main, ["study", "create", "s", "--spec", str(second), "--load-if-exists"])
    assert res.exit_code == 2 and "budget.eval_episodes: 2 -> 3" in res.output and "--replace-spec" in res.output
    res = run(main, ["study", "create", "s", "--spec", str(second), "--load-if-exists", "--replace-spec"])
    assert res.exit_code == 0
    from search.study import load

    assert load("s")[1].eval_episodes == 3


def test_broken_inputs_reach_the_terminal_as_one_line(tmp_path, base) -> None:
    """Real processes: what the user sees (click's 'Aborted!' on a zero-byte archive, once)."""
    ck = _broken_checkpoints(tmp_path, base)["zero-byte-npz"]
    garbage = tmp_path / "g.toml"
    garbage.write_bytes(GARBAGE)
    for args in (["evaluate", "--policy", ck, "--episodes", "1"], ["design", "--design", str(garbage)]):
        res = subprocess.run([sys.executable, "-m", "roach_design.cli", *args], capture_output=True, text=True)
        assert res.returncode == 2, res.stderr
        assert "Traceback" not in res.stderr and "Aborted" not in res.stderr
        assert len(res.stderr.strip().splitlines()) == 1 and "is not allowed" in res.stderr


def test_a_stage_draws_physics_per_episode_as_a_study_does(tmp_path) -> None:
    f = tmp_path / "cur.toml"
    f.write_text('[[stage]]\nname = "a"\n[stage.randomize]\nshell_friction = [0.2, 0.4]\nmagnet_strength = [0.85, 1]\n')
    (stage,) = load_curriculum(f)
    assert stage.env_config().randomize == (("shell_friction", 0.2, 0.4), ("magnet_strength", 0.85, 1.0))
    f.write_text('[[stage]]\nname = "a"\nrandomize = {gravity = [1, 2], shell_friction = [0.4, 0.2]}\n'
                 '[[stage]]\nname = "b"\nrandomize = {shell_friction = [0.2, "0.4"]}\n')
    with pytest.raises(SpecError) as err:
        load_curriculum(f)
    # every entry's mistake, not only each table's first
    assert [e.path for e in err.value.errors()] == ["stage[0].randomize.gravity", "stage[0].randomize.shell_friction",
                                                    "stage[1].randomize.shell_friction"]
    assert "floor_friction" in str(err.value.errors()[0])


@pytest.mark.parametrize(("url", "saved", "shown"), [
    ("postgresql+psycopg://alice:s3cret@db:5432/roach?application_name=bob@lab",  # '@' in a query value
     "postgresql+psycopg://alice@db:5432/roach?application_name=bob@lab",
     "postgresql+psycopg://alice:***@db:5432/roach?application_name=bob@lab"),
    ("postgresql://a:p@ss@h/db", "postgresql://a@h/db", "postgresql://a:***@h/db"),  # '@' in the password
    ("postgresql://a:pa?ss@h/db", "postgresql://a@h/db", "postgresql://a:***@h/db"),  # '?' in the password
    ("postgresql://h/db?password=x&sslmode=require", "postgresql://h/db?sslmode=require",
     "postgresql://h/db?password=***&sslmode=require"),
])
def test_a_storage_url_keeps_its_host_and_never_its_password(url, saved, shown) -> None:
    """What storage.txt saves (no password) and what messages show (***): the host and database stay."""
    from search.storage import redact, without_password

    assert (without_password(url), redact(url)) == (saved, shown)
