"""TRPO learns a small task, is deterministic, checkpoints without pickle, resumes exactly."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from point_mass import PointMass

from policies import checkpoint
from policies.curriculum import PAPER_CURRICULUM, load_curriculum
from policies.finetune import FineTuneTask, fine_tune
from policies.networks import PolicySnapshot, RunningNorm
from policies.train import train_base
from policies.trpo import TRPO, LocalSampler, TRPOConfig, conjugate_gradient, gaussian_kl
from roach_design.core.design import Design
from roach_design.core.errors import CheckpointError, OptionError, SpecError, UserError

SMALL = TRPOConfig(batch_actions=1600, discount=0.99, seed=3, init_log_std=-0.5)


def _mean_return(actor, episodes: int = 20) -> float:
    env, total = PointMass(), 0.0
    for s in range(episodes):
        obs, _ = env.reset(seed=1000 + s)
        actor.start_path(s)
        done = False
        while not done:
            obs, r, term, trunc, _ = env.step(actor.act(obs))
            total += r
            done = term or trunc
    return total / episodes


def test_trpo_learns_the_point_mass_task() -> None:
    torch.set_num_threads(1)
    algo = TRPO(PointMass.obs_dim, PointMass.act_dim, SMALL)
    random_return = _mean_return(algo.actor())
    sampler = LocalSampler(PointMass())
    for _ in range(15):
        stats = algo.train_iteration(sampler)
        assert stats["kl"] <= SMALL.max_kl + 1e-6
    learned = _mean_return(algo.actor(deterministic=True))
    # staying put averages about -40; reaching the target within ~10 steps beats -16
    assert random_return < -30 and learned > -16


def test_same_seed_same_policy() -> None:
    params = []
    for _ in range(2):
        algo = TRPO(PointMass.obs_dim, PointMass.act_dim, SMALL)
        sampler = LocalSampler(PointMass())
        for _ in range(2):
            algo.train_iteration(sampler)
        params.append(torch.cat([p.detach().flatten() for p in algo.policy.parameters()]))
    assert torch.equal(params[0], params[1])


def test_conjugate_gradient_and_kl() -> None:
    a = torch.tensor([[4.0, 1.0], [1.0, 3.0]])
    x = conjugate_gradient(lambda v: a @ v, torch.tensor([1.0, 2.0]), 10)
    assert torch.allclose(a @ x, torch.tensor([1.0, 2.0]), atol=1e-5)
    mu, ls = torch.zeros(5, 2), torch.zeros(2)
    assert float(gaussian_kl(mu, ls, mu, ls)) == pytest.approx(0.0, abs=1e-7)
    assert float(gaussian_kl(mu, ls, mu + 1.0, ls)) == pytest.approx(1.0)  # 0.5 per dimension


def test_running_norm_matches_numpy() -> None:
    rng = np.random.default_rng(0)
    data = rng.normal(3.0, 2.0, (500, 4))
    norm = RunningNorm(4)
    for chunk in np.array_split(data, 7):
        norm.update(chunk)
    np.testing.assert_allclose(norm.mean, data.mean(0), rtol=1e-6)
    np.testing.assert_allclose(norm.var, data.var(0), rtol=1e-3)


def test_checkpoint_round_trip_without_pickle(tmp_path) -> None:
    algo = TRPO(PointMass.obs_dim, PointMass.act_dim, SMALL)
    algo.train_iteration(LocalSampler(PointMass()))
    checkpoint.save(algo, tmp_path, {"note": "x"})
    with np.load(tmp_path / checkpoint.WEIGHTS, allow_pickle=False) as z:
        assert "policy.log_std" in z.files and "norm.mean" in z.files
    meta = json.loads((tmp_path / checkpoint.META).read_text())
    assert meta["iteration"] == 1 and meta["trpo"]["batch_actions"] == 1600 and meta["note"] == "x"
    assert meta["machine"]["torch_threads"] == torch.get_num_threads() and meta["machine"]["cpu"]  # where it was made
    again, _ = checkpoint.load(tmp_path, dims=None)
    obs = np.ones(PointMass.obs_dim, np.float32)
    a, b = algo.actor(deterministic=True), again.actor(deterministic=True)
    assert np.array_equal(a.act(obs), b.act(obs))
    assert isinstance(b, PolicySnapshot)
    with pytest.raises(CheckpointError, match="checkpoint folder"):
        checkpoint.read_meta(tmp_path / "nothing-here")
    with pytest.raises(CheckpointError, match="40 observations"):
        checkpoint.load_actor(tmp_path)  # a point-mass policy does not fit the robots


def test_the_base_curriculum_trains_the_whole_climb_from_every_start() -> None:
    stages = load_curriculum()
    assert stages[0].kind == "imitate" and stages[-1].kind == "trpo"
    last = stages[-1]
    assert last.start == "mix" and last.reward == "r4" and last.step_height_m == 0.05
    assert last.horizon_actions * 0.1 >= 30.0  # long enough to reach the top (a climb takes 11-16 s)


def test_curriculum_is_data_and_follows_the_paper(tmp_path) -> None:
    stages = load_curriculum(PAPER_CURRICULUM)
    names = [s.name for s in stages]
    assert names[0:2] == ["flat-r1", "flat-r2"] and not stages[0].connections
    trpo = [s for s in stages if s.kind == "trpo"]
    assert [s.reward for s in trpo][:2] == ["r1", "r2"] and trpo[-1].reward == "r4"
    assert trpo[-1].obstacle == "step" and trpo[-1].step_height_m == 0.05 and trpo[-1].channel_width_m == 0.20
    assert any(s.obstacle == "slope" and s.slope_angle_deg == 30 and s.reward == "r3" for s in trpo)
    assert any(s.obstacle == "step" and s.step_height_m < 0.02 for s in trpo)
    narrow = [s for s in trpo if s.walls and s.step_height_m == 0.05]
    assert narrow[0].channel_width_m < narrow[-1].channel_width_m
    bad = tmp_path / "bad.toml"
    bad.write_text('[[stage]]\nname = "x"\nrewrad = "r1"\n')
    with pytest.raises(SpecError, match=r"stage\[0\]\.rewrad"):
        load_curriculum(bad)
    bad.write_text('[[stage]]\nname = "x"\nchannel_width_m = 0.01\n')
    with pytest.raises(UserError, match="channel_width_m"):
        load_curriculum(bad)


TINY = """
[[stage]]
name = "flat"
reward = "r1"
obstacle = "flat"
walls = false
connections = false
horizon_actions = 20
max_iterations = 2
min_iterations = 1
[[stage]]
name = "step"
horizon_actions = 20
max_iterations = 2
min_iterations = 1
"""


class _Stop(Exception):
    pass


def _killed_in_second_stage(out, cur, cfg) -> None:
    """A TINY run stopped by an exception after its third iteration, as a kill would stop it."""
    seen = []

    def interrupt(row):
        seen.append(row)
        if len(seen) == 3:  # in the middle of the second stage
            raise _Stop

    with pytest.raises(_Stop):
        train_base(out, cur, cfg, workers=0, progress=interrupt)


def test_training_resumes_after_an_interruption_to_the_same_result(tmp_path) -> None:
    cur = tmp_path / "cur.toml"
    cur.write_text(TINY)
    cfg = TRPOConfig(batch_actions=200, seed=1)
    straight = train_base(tmp_path / "straight", cur, cfg, workers=0)
    _killed_in_second_stage(tmp_path / "resumed", cur, cfg)
    resumed = train_base(tmp_path / "resumed", cur, cfg, workers=0)
    import pandas as pd

    log = pd.read_parquet(resumed / "log.parquet")
    assert log["iteration"].tolist() == [0, 1, 2, 3] and log["stage"].tolist() == ["flat"] * 2 + ["step"] * 2
    a, _ = checkpoint.load(straight)
    b, _ = checkpoint.load(resumed)
    for pa_, pb in zip(a.policy.parameters(), b.policy.parameters(), strict=True):
        assert torch.equal(pa_, pb)


def test_a_run_stopped_after_a_stage_resumes_from_it(tmp_path) -> None:
    cur = tmp_path / "cur.toml"
    cur.write_text(TINY)
    cfg = TRPOConfig(batch_actions=200, seed=1)
    import pandas as pd

    first = train_base(tmp_path / "run", cur, cfg, workers=0, stop_after="flat")
    assert pd.read_parquet(first / "log.parquet")["stage"].tolist() == ["flat"] * 2
    rest = train_base(tmp_path / "run", cur, cfg, workers=0)
    assert pd.read_parquet(rest / "log.parquet")["stage"].tolist() == ["flat"] * 2 + ["step"] * 2
    straight, _ = checkpoint.load(train_base(tmp_path / "straight", cur, cfg, workers=0))
    resumed, _ = checkpoint.load(rest)
    for pa_, pb in zip(straight.policy.parameters(), resumed.policy.parameters(), strict=True):
        assert torch.equal(pa_, pb)


def test_a_resume_keeps_to_the_stages_it_trained_and_to_stop_after(tmp_path) -> None:
    """A stage is resumed by name: a curriculum with a stage put before the one in progress is
    refused (it would count as done, untrained); a --stop-after the run is past trains nothing;
    an --out holding a checkpoint of no curriculum (a fine-tune) is refused in one line."""
    import pandas as pd

    cur = tmp_path / "cur.toml"
    cur.write_text(TINY)
    cfg = TRPOConfig(batch_actions=200, seed=1)
    _killed_in_second_stage(tmp_path / "run", cur, cfg)
    log = pd.read_parquet(tmp_path / "run" / "log.parquet")["stage"].tolist()
    assert train_base(tmp_path / "run", cur, cfg, workers=0, stop_after="flat") == tmp_path / "run"
    assert pd.read_parquet(tmp_path / "run" / "log.parquet")["stage"].tolist() == log  # nothing trained
    warm = tmp_path / "warm.toml"
    warm.write_text(TINY.replace('name = "flat"', 'name = "warm"', 1).replace("[[stage]]\nname = \"step\"",
                                                                        '[[stage]]\nname = "flat"\nreward = "r1"\n'
                                                                        "horizon_actions = 20\n[[stage]]\n"
                                                                        'name = "step"'))
    assert [s.name for s in load_curriculum(warm)] == ["warm", "flat", "step"]
    with pytest.raises(OptionError, match=r"'--curriculum' = 'warm, flat, step' is not allowed: the stages this "
                                          r"run trained, in order, up to the one it is in \(flat, step\)"):
        train_base(tmp_path / "run", warm, cfg, workers=0)
    checkpoint.save(checkpoint.robot_trpo(), tmp_path / "tuned", {"fine_tuned_from": "policies/base"})
    with pytest.raises(CheckpointError, match="a train base folder"):
        train_base(tmp_path / "tuned", cur, cfg, workers=0)
    checkpoint.save(checkpoint.robot_trpo(), tmp_path / "selected", {"curriculum_complete": True})
    assert train_base(tmp_path / "selected", cur, cfg, workers=0) == tmp_path / "selected"  # left as it is
    with pytest.raises(OptionError, match=r"'--iterations' = 'step=3' is not allowed: a run not yet selected"):
        train_base(tmp_path / "selected", cur, cfg, workers=0, iterations={"step": 3})  # was silently nothing


def test_a_finished_stage_runs_on_when_its_curriculum_gives_it_more_iterations(tmp_path) -> None:
    """Training longer needs no copy of the curriculum (``--iterations STAGE=N``): the finished
    run's last stage continues to the same weights and log as the longer stage from the start."""
    cur = tmp_path / "cur.toml"
    cur.write_text(TINY)
    cfg = TRPOConfig(batch_actions=200, seed=1)
    import pandas as pd

    run = train_base(tmp_path / "run", cur, cfg, workers=0)
    assert pd.read_parquet(run / "log.parquet")["stage"].tolist() == ["flat"] * 2 + ["step"] * 2
    on = train_base(tmp_path / "run", cur, cfg, workers=0, iterations={"step": 4})
    straight = train_base(tmp_path / "straight", cur, cfg, workers=0, iterations={"step": 4})
    a, b = pd.read_parquet(on / "log.parquet"), pd.read_parquet(straight / "log.parquet")
    assert a["stage"].tolist() == ["flat"] * 2 + ["step"] * 4
    assert a["mean_return"].tolist() == b["mean_return"].tolist()
    x, _ = checkpoint.load(on)
    y, _ = checkpoint.load(straight)
    for pa_, pb in zip(x.policy.parameters(), y.policy.parameters(), strict=True):
        assert torch.equal(pa_, pb)
    again = train_base(tmp_path / "run", cur, cfg, workers=0, iterations={"step": 4})  # nothing more to run
    assert len(pd.read_parquet(again / "log.parquet")) == 6


def test_one_stage_runs_on_from_a_checkpoint_as_its_own_curriculum_would(tmp_path) -> None:
    """``start_at``: a stage of the curriculum run from a checkpoint of the stages before it gives
    the same weights as a file holding that stage alone, so the stage is written once."""
    cur = tmp_path / "cur.toml"
    cur.write_text(TINY)
    cfg = TRPOConfig(batch_actions=200, seed=1)
    flat = train_base(tmp_path / "flat", cur, cfg, workers=0, stop_after="flat")
    import pandas as pd

    on = train_base(tmp_path / "on", cur, cfg, workers=0, init=flat, start_at="step")
    assert pd.read_parquet(on / "log.parquet")["stage"].tolist() == ["step"] * 2
    alone = tmp_path / "step-alone.toml"
    alone.write_text("[[stage]]" + TINY.split("[[stage]]")[2])
    copy = train_base(tmp_path / "copy", alone, cfg, workers=0, init=flat)
    a, _ = checkpoint.load(on)
    b, _ = checkpoint.load(copy)
    for pa_, pb in zip(a.policy.parameters(), b.policy.parameters(), strict=True):
        assert torch.equal(pa_, pb)
    with pytest.raises(OptionError, match="--start-at"):  # the stages before it come from --init
        train_base(tmp_path / "no-init", cur, cfg, workers=0, start_at="step")
    with pytest.raises(OptionError, match="--stop-after"):
        train_base(tmp_path / "backwards", cur, cfg, workers=0, init=flat, start_at="step", stop_after="flat")
    assert not (tmp_path / "no-init").exists() and not (tmp_path / "backwards").exists()


def test_an_unknown_stop_after_stage_is_refused_before_any_work(tmp_path) -> None:
    cur = tmp_path / "cur.toml"
    cur.write_text(TINY)
    with pytest.raises(OptionError, match="no-such-stage.*flat, step"):
        train_base(tmp_path / "run", cur, TRPOConfig(batch_actions=200, seed=1), workers=0, stop_after="no-such-stage")
    assert not (tmp_path / "run").exists()


def test_fine_tune_starts_from_a_checkpoint_on_a_changed_design(tmp_path) -> None:
    cur = tmp_path / "cur.toml"
    cur.write_text(TINY)
    base = train_base(tmp_path / "base", cur, TRPOConfig(batch_actions=200, seed=1), workers=0)
    design = Design().replace(**{"magnets.cover_m": 0.002})
    reports = []
    task = FineTuneTask(iterations=2, batch_actions=200, horizon_s=10.0, seed=5, curriculum=str(cur))
    algo, log = fine_tune(base, design, task, out_dir=tmp_path / "ft", workers=0,
                          report=lambda i, row: reports.append((i, row["success_estimate"])))
    assert [i for i, _ in reports] == [0, 1] and len(log) == 2
    meta = checkpoint.read_meta(tmp_path / "ft")
    assert meta["design_hash"] == design.digest() and meta["fine_tuned_from"] == str(base)
    # the normaliser the base was trained with does not move under the fine-tune
    before, _ = checkpoint.load(base)
    assert np.array_equal(before.norm.mean, algo.norm.mean) and np.array_equal(before.norm.var, algo.norm.var)
    assert meta["norm_frozen"] and meta["critic_trained"]
    # started there; TRPO moves it little
    assert float(algo.policy.log_std.detach().max()) < np.log(task.exploration_std) + 0.1


def test_actor_noise_and_start_noise_are_independent() -> None:
    """The same path seed drives the start and the actor, through separate streams."""
    from mjcf_builder.runtime import FRONT
    from roach_design.sim.env import ACT_DIM, OBS_DIM, ClimbEnv

    env = ClimbEnv(Design())
    actor = TRPO(OBS_DIM, ACT_DIM).actor()
    starts, noises = [], []
    for s in range(1500):
        obs, _ = env.reset(seed=s)
        starts.append(float(env.data.qpos[env.ix.robots[FRONT].qpos]))
        actor.start_path(s)
        noises.append(float(actor.act(obs)[0] - actor.mean(obs)[0]))
    assert np.std(starts) > 0 and np.std(noises) > 0
    assert abs(np.corrcoef(starts, noises)[0, 1]) < 0.1  # 0.75 when both used default_rng(seed)


def test_dagger_labels_the_states_the_clone_reaches(tmp_path) -> None:
    """Each DAgger round adds the clone's own episodes, labelled by the teacher, to the fit."""
    cur = tmp_path / "cur.toml"
    stage = ('[[stage]]\nname = "clone"\nkind = "imitate"\nhorizon_actions = 20\nimitation_episodes = 2\n'
             'imitation_epochs = 2\n')
    cur.write_text(stage)
    plain = checkpoint.read_meta(train_base(tmp_path / "bc", cur, TRPOConfig(seed=1), workers=0))
    cur.write_text(stage + "imitation_dagger_rounds = 2\nimitation_dagger_episodes = 3\n")
    dagger = checkpoint.read_meta(train_base(tmp_path / "dagger", cur, TRPOConfig(seed=1), workers=0))
    assert plain["imitation_samples"] == 2 * 20  # 2 s: no episode reaches the top and ends early
    assert dagger["imitation_samples"] == 2 * 20 + 2 * 3 * 20
    assert "dagger2_clone_success" in dagger and "dagger1_clone_success" not in plain
    bad = tmp_path / "bad.toml"
    bad.write_text(stage + "imitation_dagger_rounds = -1\n")
    with pytest.raises(UserError, match="imitation_dagger_rounds"):
        load_curriculum(bad)
