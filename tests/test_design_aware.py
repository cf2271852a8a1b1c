"""The design block of the observation and the base policy's design stage (issue 13)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from policies import checkpoint
from policies.curriculum import load_curriculum
from policies.networks import RunningNorm
from policies.train import train_base, training_designs
from policies.trpo import TRPO, TRPOConfig
from roach_design.bench import load_panel
from roach_design.core.design import Design
from roach_design.core.errors import UserError
from roach_design.core.materials import GRADES
from roach_design.sim.design_space import DESIGN_AXES, design_features, draw_design
from roach_design.sim.env import ACT_DIM, ClimbEnv, EnvConfig
from roach_design.sim.obs import DESIGN, INDEX, LEGACY_OBS_DIM, OBS_DIM
from roach_design.sim.sampling import Sampler
from search.spec import load_spec

ROOT = Path(__file__).resolve().parents[1]


def test_the_design_block_spans_the_study_space() -> None:
    """The ranges the base policy trains over are the shipped study's, field by field (one wider)."""
    spec = load_spec(ROOT / "studies" / "magnets-and-tether.toml")
    axes = {a.field: (a.low, a.high) for a in DESIGN_AXES}
    for p in spec.space:
        if p.fixed:
            continue
        if p.path == "magnets.grade":
            assert axes[p.path] == (min(GRADES[g] for g in p.choices), max(GRADES[g] for g in p.choices))
        elif p.choices is not None:
            assert axes[p.path] == (min(p.choices), max(p.choices)), p.path
        elif p.path == "magnets.lateral_offset_m":  # the spec's now starts where two discs touch; the
            # axis keeps the 0-25 mm the shipped policy was trained to read
            assert axes[p.path] == (0.0, p.high) and p.low == 0.005
        else:
            assert axes[p.path] == (p.low, p.high), p.path
    assert axes["arena.channel_width_m"] == (min(spec.channel_widths_m), max(spec.channel_widths_m))
    lo = Design().replace(**{"magnets.diameter_m": 0.004, "tether.max_tension_n": 1.5, "magnets.grade": "N35"})
    f = design_features(lo)
    assert f[INDEX["design.magnets.diameter_m"] - DESIGN.start] == pytest.approx(-1.0)
    assert f[INDEX["design.tether.max_tension_n"] - DESIGN.start] == pytest.approx(1.0)
    assert f[INDEX["design.magnets.grade"] - DESIGN.start] == pytest.approx(-1.0)


PANELS = sorted(p.name for p in (ROOT / "studies").glob("panel*.toml"))


@pytest.mark.parametrize("panel", PANELS)
def test_the_fine_tune_panels_sit_at_the_study_space_corners(panel) -> None:
    """Each panel design moves fields of the shipped study to an end of their range, so a panel
    stays a set of the space's corners when the spec's ranges move. Every studies/panel*.toml is
    held, and the four the documents cite must be among them (an empty glob would test nothing)."""
    assert {"panel.toml", "panel-space.toml", "panel-leads.toml", "panel-nose.toml"} <= set(PANELS)
    spec = load_spec(ROOT / "studies" / "magnets-and-tether.toml")
    ends = {p.path: ({p.low, p.high} if p.choices is None else {p.choices[0], p.choices[-1]})
            for p in spec.space if not p.fixed}
    ends["arena.channel_width_m"] = {min(spec.channel_widths_m), max(spec.channel_widths_m)}
    designs = load_panel(ROOT / "studies" / panel)
    assert len({d for _, d in designs}) == len(designs)
    for name, design in designs:
        changed = {k: v for k, v in design.to_dict().items() if v != Design().to_dict()[k]}
        assert changed or name == "default", name
        for field, value in changed.items():
            assert value in ends.get(field, ()), (name, field, value, ends.get(field))


def test_the_environment_observes_its_design() -> None:
    a, b = Design(), Design().replace(**{"tether.front_anchor_x_m": 0.05, "arena.channel_width_m": 0.12})
    oa, _ = ClimbEnv(a, EnvConfig(), seed=0).reset(seed=0)
    ob, _ = ClimbEnv(b, EnvConfig(), seed=0).reset(seed=0)
    assert oa.shape == (OBS_DIM,) and np.array_equal(oa[DESIGN], design_features(a))
    assert not np.array_equal(oa[DESIGN], ob[DESIGN])


def test_the_normaliser_leaves_the_design_block_alone() -> None:
    norm = RunningNorm(OBS_DIM, fixed=DESIGN)
    x = np.random.default_rng(0).normal(size=(100, OBS_DIM))
    x[:, DESIGN] = 0.7  # one design: zero spread, which a running variance would blow up
    norm.update(x)
    assert np.all(norm.mean[DESIGN] == 0) and np.all(norm.var[DESIGN] == 1)
    assert np.allclose(norm(x)[:, DESIGN], 0.7)
    assert not np.allclose(norm.var[:LEGACY_OBS_DIM], 1)


def test_a_checkpoint_from_before_the_design_block_is_the_same_policy(tmp_path) -> None:
    """Old (29-input) checkpoints read the leading 29 entries, bit for bit the old arithmetic;
    widened for a design stage they gain zero weights on the block: the same actions."""
    old = TRPO(LEGACY_OBS_DIM, ACT_DIM, TRPOConfig(seed=3))
    old.norm.update(np.random.default_rng(1).normal(2.0, 3.0, (50, LEGACY_OBS_DIM)))
    checkpoint.save(old, tmp_path)
    loaded, _ = checkpoint.load(tmp_path)
    wide = checkpoint.widened(loaded)
    assert loaded.policy.obs_dim == LEGACY_OBS_DIM and wide.policy.obs_dim == OBS_DIM and wide.norm.fixed == DESIGN
    rng = np.random.default_rng(2)
    for _ in range(5):
        obs = rng.normal(size=OBS_DIM).astype(np.float32)
        before = old.actor(deterministic=True).act(obs[:LEGACY_OBS_DIM])
        assert np.array_equal(loaded.actor(deterministic=True).act(obs), before)
        np.testing.assert_allclose(wide.actor(deterministic=True).act(obs), before, atol=1e-6)
        with torch.no_grad():
            v_new = wide.value(torch.as_tensor(wide.norm(obs)))
            v_old = old.value(torch.as_tensor(old.norm(obs[:LEGACY_OBS_DIM])))
        assert float(v_new) == pytest.approx(float(v_old), abs=1e-5)
    assert checkpoint.widened(wide) is wide


def test_a_design_stage_spreads_each_batch_over_fresh_designs(tmp_path) -> None:
    stage = next(s for s in load_curriculum() if s.name == "climb-designs")
    assert stage.design_samples >= 8 and stage.design_obstacles  # the shipped curriculum's design stage
    base = stage.design(Design())
    first = training_designs(base, stage, seed=0, iteration=5)
    assert first == training_designs(base, stage, seed=0, iteration=5)  # resumable: same draw
    assert first != training_designs(base, stage, seed=0, iteration=6)
    assert len({d.digest() for d in first}) == len(first)
    assert {d.arena.step_height_m for d in first} <= {0.04, 0.05, 0.06}
    # the sampler deals a batch's paths out over the conditions
    with Sampler(base, EnvConfig(horizon_actions=5), n_workers=0) as sampler:
        sampler.set_conditions(first[:3])
        paths = sampler.collect(TRPO(OBS_DIM, ACT_DIM).actor(), 40, seed=0)
    seen = {tuple(p.obs[0, DESIGN]) for p in paths}
    assert seen == {tuple(design_features(d)) for d in first[:3]}


def test_a_design_stage_trains_and_its_obstacles_are_checked(tmp_path) -> None:
    cur = tmp_path / "cur.toml"
    cur.write_text('[[stage]]\nname = "d"\nhorizon_actions = 10\nmax_iterations = 1\nmin_iterations = 1\n'
                   'design_samples = 3\ndesign_obstacles = ["step:0.04", "step:0.06"]\n')
    old = TRPO(LEGACY_OBS_DIM, ACT_DIM, TRPOConfig(seed=3))
    checkpoint.save(old, tmp_path / "old")
    out = train_base(tmp_path / "run", cur, TRPOConfig(batch_actions=60, seed=1), workers=0, init=tmp_path / "old")
    assert pd.read_parquet(out / "log.parquet")["stage"].tolist() == ["d"]
    algo, meta = checkpoint.load(out)
    assert meta["obs_dim"] == OBS_DIM  # widened for the design stage, and it learned on the block
    assert algo.policy.mean_net[0].weight[:, DESIGN].abs().max() > 0
    bad = tmp_path / "bad.toml"
    bad.write_text('[[stage]]\nname = "d"\ndesign_obstacles = ["stair:0.04"]\n')
    with pytest.raises(UserError, match=r"stage\[0\]\.design_obstacles"):
        load_curriculum(bad)


def test_a_stage_without_design_samples_spreads_its_batch_over_its_obstacles(tmp_path, monkeypatch) -> None:
    """climb-heights: the default design on each listed step, every other path, and no design block grown."""
    cur = tmp_path / "cur.toml"
    cur.write_text('[[stage]]\nname = "h"\nhorizon_actions = 5\nmax_iterations = 1\nmin_iterations = 1\n'
                   'design_obstacles = ["step:0.04", "step:0.06"]\n')
    stage = load_curriculum(cur)[0]
    base = stage.design(Design())
    designs = training_designs(base, stage, seed=0, iteration=0)
    assert [d.arena.step_height_m for d in designs] == [0.04, 0.06]
    assert all(d.replace(**{"arena.step_height_m": base.arena.step_height_m}) == base for d in designs)
    assert designs == training_designs(base, stage, seed=5, iteration=9)  # fixed, not drawn
    set_to: list[list[Design]] = []
    real = Sampler.set_conditions
    monkeypatch.setattr(Sampler, "set_conditions", lambda self, ds: (set_to.append(list(ds)), real(self, ds))[1])
    out = train_base(tmp_path / "run", cur, TRPOConfig(batch_actions=40, seed=1), workers=0)
    assert set_to == [designs]  # its one iteration spread over both steps
    assert checkpoint.read_meta(out)["obs_dim"] == OBS_DIM
    with Sampler(base, EnvConfig(horizon_actions=5), n_workers=0) as sampler:
        sampler.set_conditions(designs)
        paths = sampler.collect(TRPO(OBS_DIM, ACT_DIM).actor(), 40, seed=0)
    heights = [round(float(p.obs[0, INDEX["obstacle.size"]]), 3) for p in paths]
    assert heights.count(0.04) == heights.count(0.06) == len(paths) // 2  # dealt out evenly


def test_drawn_designs_are_buildable_and_run_from_the_base_to_the_corners() -> None:
    rng = np.random.default_rng(0)
    feats = np.stack([design_features(draw_design(Design(), rng)) for _ in range(200)])
    assert feats.min() >= -1.0 - 1e-6 and feats.max() <= 1.0 + 1e-6
    assert np.all(feats.min(0) < -0.5) and np.all(feats.max(0) > 0.75)  # every axis reaches far out
    dist = np.abs(feats - design_features(Design())).max(1)
    assert np.mean(dist < 0.3) > 0.1  # and some draws stay near the base design


def test_the_shipped_base_policy_reads_the_design() -> None:
    algo, meta = checkpoint.load(ROOT / "policies" / "base")
    assert meta["obs_dim"] == OBS_DIM and meta["stage"] == load_curriculum()[-1].name
    assert algo.norm.fixed == DESIGN and np.all(algo.norm.mean[DESIGN] == 0) and np.all(algo.norm.var[DESIGN] == 1)
    assert algo.policy.mean_net[0].weight[:, DESIGN].abs().max() > 0  # trained on the block, not zero-padded


def test_every_committed_curriculum_still_loads() -> None:
    """The stage files kept beside their weights are the commands that made them: a field renamed
    or a range narrowed later must not leave one that no longer runs."""
    files = sorted(ROOT.glob("policies/**/curriculum*.toml"))
    assert len(files) >= 4
    for f in files:
        assert load_curriculum(f), f
