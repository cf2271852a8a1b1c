"""The climbing environment: interface, rewards, connection rules, outcomes, determinism."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from roach_design.bench import MECHANISM_START, bench_premise, premise_configs
from roach_design.core.design import Design
from roach_design.core.errors import OptionError
from roach_design.evaluation.evaluate import evaluate, wilson_interval
from roach_design.sim.env import ACT_DIM, OBS_DIM, ClimbEnv, EnvConfig, Outcome
from roach_design.sim.obs import CONNECTIONS, INDEX, MAGNETS, OBSTACLE
from roach_design.sim.sampling import Sampler, run_path
from roach_design.sim.scripted import ScriptedClimber

TETHER = INDEX["connections.tether_attached"]
# Where a test needs a climb to check the environment's mechanics, mechanisms the scripted
# climber is measured on (README "Scripted climber"): the search's starting mechanism
# (primitive III 92.5%), and the paper's idealised connection 5 mm up on it (II 58.5%).
EARLIER = Design().replace(**MECHANISM_START)
PAPER = EARLIER.replace(**{"magnets.model": "paper", "magnets.height_m": 0.005})

ZERO = np.zeros(ACT_DIM, np.float32)


class Constant:
    def __init__(self, action) -> None:
        self.action = np.asarray(action, np.float32)

    def start_path(self, seed: int) -> None:
        pass

    def act(self, obs):
        return self.action


def run(env: ClimbEnv, actor, seed: int = 0, limit: int = 10_000):
    obs, _ = env.reset(seed=seed)
    actor.start_path(seed)
    for _ in range(limit):
        obs, r, term, trunc, info = env.step(actor.act(obs))
        if term or trunc:
            return obs, info
    raise AssertionError("episode never ended")


def test_observation_action_and_reward_terms() -> None:
    env = ClimbEnv(Design(), EnvConfig(start="train", reward="r2"))
    obs, info = env.reset(seed=3)
    assert obs.shape == (OBS_DIM,) and obs.dtype == np.float32 and info["outcome"] == "Start"
    assert obs[INDEX["front.x"]] == pytest.approx(0.0, abs=0.011)
    assert obs[INDEX["back.x"]] == pytest.approx(-0.3, abs=0.011)
    assert obs[OBSTACLE].tolist() == pytest.approx([1.0, 0.05, 0.5])  # step, 5 cm, 0.5 m ahead
    obs, reward, term, trunc, info = env.step(np.ones(ACT_DIM))
    assert set(info["reward_terms"]) == {"survival", "forward", "lateral_velocity", "align", "lateral_offset"}
    assert reward == pytest.approx(sum(info["reward_terms"].values()))
    assert info["reward_terms"]["survival"] == 0.05
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3))


def test_same_seed_same_trajectory_bit_for_bit() -> None:
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (40, ACT_DIM))
    runs = []
    for seed in (5, 5, 6):
        env = ClimbEnv(Design(), EnvConfig(start="train"))
        obs, _ = env.reset(seed=seed)
        traj = [obs]
        for a in actions:
            obs, r, term, trunc, _ = env.step(a)
            traj.append(np.append(obs, r))
            if term or trunc:
                break
        runs.append(np.concatenate(traj))
    assert np.array_equal(runs[0], runs[1])
    assert runs[0].shape != runs[2].shape or not np.array_equal(runs[0], runs[2])


def test_workers_give_the_same_episodes_as_one_process() -> None:
    design, config = Design(), EnvConfig(start="II", horizon_actions=30)
    seeds = [11, 12, 13]
    env = ClimbEnv(design, config)
    local = [run_path(env, ScriptedClimber(), s) for s in seeds]
    with Sampler(design, config, n_workers=2) as sampler:
        remote = sampler.episodes(ScriptedClimber(), seeds, keep_arrays=True)
    for a, b in zip(local, remote, strict=True):
        assert a.seed == b.seed and np.array_equal(a.obs, b.obs) and np.array_equal(a.rewards, b.rewards)


def test_a_sampling_worker_that_dies_is_an_error_that_says_so_not_a_hang(tmp_path) -> None:
    """Killed mid-run (out of memory), or dead at its start (a script without a main guard,
    whose workers re-run it): the parent raises at once, naming the worker and its exit code."""
    import os
    import signal

    config = EnvConfig(start="II", horizon_actions=5)
    with Sampler(Design(), config, n_workers=2) as sampler:
        assert len(sampler.episodes(ScriptedClimber(), [1, 2])) == 2
        os.kill(sampler._procs[1].pid, signal.SIGKILL)
        with pytest.raises(RuntimeError, match=r"sampling worker 1 \(pid \d+\) exited with code -9"):
            sampler.episodes(ScriptedClimber(), [1, 2])
    script = tmp_path / "no_guard.py"
    script.write_text("from roach_design.core.design import Design\nfrom roach_design.sim.sampling import Sampler\n"
                      "Sampler(Design(), n_workers=2).close()\n")
    res = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert res.returncode == 1 and "exited with code 1" in res.stderr and "__main__" in res.stderr


def test_mixed_starts_are_drawn_by_their_weights() -> None:
    """Training can draw the pitched-up starts, where climbs fail, more often than the walk to them."""
    def starts(weights: tuple[float, ...]) -> list[str]:
        env = ClimbEnv(Design(), EnvConfig(start="mix", mix_weights=weights, horizon_actions=1))
        out = []
        for s in range(24):
            env.reset(seed=s)
            out.append(env.start_kind)
        return out

    assert set(starts(())) == {"train", "I", "II", "III"}  # empty: all four, equally often
    edge = starts((0.0, 0.0, 1.0, 3.0))
    assert set(edge) == {"II", "III"} and edge.count("III") > edge.count("II")
    assert starts((0.0, 0.0, 1.0, 3.0)) == edge  # the same seeds draw the same starts
    with pytest.raises(OptionError, match="mix_weights"):
        EnvConfig(start="mix", mix_weights=(1.0, 1.0, 1.0))


def test_flat_stage_forces_the_connections_off() -> None:
    env = ClimbEnv(Design(), EnvConfig(start="II", connections=False, horizon_actions=20))
    obs, info = run(env, Constant([0.5, 0.5, 0.5, 0.5, 1, 1, 1]))
    assert obs[CONNECTIONS].tolist() == [0, 0, 0, 0] and not info["magnets"][0]


def test_magnets_engage_only_in_range_and_when_asked() -> None:
    asked = [0.6, 0.6, 0.6, 0.6, 0, 1, 1]
    far = ClimbEnv(Design(), EnvConfig(start="train", horizon_actions=3))  # back robot 30 cm behind
    obs, _ = run(far, Constant(asked))
    assert obs[list(MAGNETS)].tolist() == [0, 0]
    near = ClimbEnv(Design(), EnvConfig(start="II", horizon_actions=3))
    obs, _ = run(near, Constant(asked))
    assert obs[list(MAGNETS)].tolist() == [1, 1]
    obs, _ = run(near, Constant([0.6, 0.6, 0.6, 0.6, 0, -1, 1]))  # magnet 1 not asked
    assert obs[list(MAGNETS)].tolist() == [0, 1]


def test_tether_clips_on_at_the_step_and_everything_releases_at_the_edge() -> None:
    env = ClimbEnv(PAPER, EnvConfig(start="II", horizon_actions=150))
    climber = ScriptedClimber()
    for seed in range(10):  # the first seeded climb that reaches the top (the scripted II climb often does)
        obs, _ = env.reset(seed=seed)
        assert obs[TETHER] == 0
        attached_at = None
        for _ in range(150):
            obs, r, term, trunc, info = env.step(climber.act(obs))
            if attached_at is None and obs[TETHER] == 1:
                attached_at = env.data.site_xpos[env.ix.robots["front"].front_end][0]
            if term or trunc:
                break
        assert attached_at is not None and attached_at > 0.5 - 0.02  # at the step face, not before
        if info["termination"] == "success":
            break
    assert info["termination"] == "success"
    assert obs[CONNECTIONS].tolist() == [0, 0, 0, 0] and not env.ix.tether_attached()
    assert env.data.ctrl[env.ix.tether] == 0.0  # the winch itself is idle, not only its observation


def test_primitive_iii_starts_pitched_up_and_docked_not_inside_the_back_robot() -> None:
    # Placed by the centre line, the pitched front robot's rear leaned a centimetre into the
    # back robot, and the contact solver threw it flat before the first action (0.02 rad).
    for design in (Design(), EARLIER):
        env = ClimbEnv(design, EnvConfig(start="III"))
        for seed in range(3):
            obs, info = env.reset(seed=seed)
            assert -obs[INDEX["front.pitch"]] > 0.3 and info["outcome"] == "Pitched Up"
            assert obs[MAGNETS[0]] == 1 and obs[MAGNETS[1]] == 1  # docked: both pairs engaged
    with pytest.raises(OptionError, match=r"iii_overhang_m.*0.02, 0.01.*low <= high"):
        EnvConfig(start="III", iii_overhang_m=(0.02, 0.01))


def test_each_outcome_is_reached_by_a_scripted_motion() -> None:
    # Start: nobody moves
    _, info = run(ClimbEnv(Design(), EnvConfig(start="train", horizon_actions=10)), Constant(ZERO))
    assert info["outcome"] == "Start" and info["termination"] == "horizon"
    # Aligned: primitive II's start, magnets held, legs still
    _, info = run(ClimbEnv(Design(), EnvConfig(start="II", horizon_actions=10)), Constant([0, 0, 0, 0, 0, 1, 1]))
    assert info["outcome"] == "Aligned"
    # Pitched Up then Success: the scripted climber from primitive III's start, the front
    # hips at the edge (a placement it climbs from; the scenario draws the overhang)
    at_hips = EnvConfig(start="III", horizon_actions=150, iii_overhang_m=(0.015, 0.015))
    _, info = run(ClimbEnv(Design(), at_hips), ScriptedClimber())
    assert info["states"][0] == "Pitched Up" and info["outcome"] == "Success" and info["termination"] == "success"
    # Lateral: the front robot spins in place
    _, info = run(ClimbEnv(Design(), EnvConfig(start="train", horizon_actions=100)), Constant([1, -1, 0, 0, 0, 0, 0]))
    assert info["outcome"] == "Lateral" and info["termination"] == "lateral"
    # Flip Over: a winch far too strong, pulling flat out, throws the front robot on its back
    strong = Design().replace(**{"tether.max_tension_n": 3.0})
    _, info = run(ClimbEnv(strong, EnvConfig(start="III", horizon_actions=100)), Constant([1, 1, 1, 1, 1, 1, 1]))
    assert info["outcome"] == "Flip Over" and info["termination"] == "flip"


def test_unstable_physics_ends_the_episode_with_a_reason() -> None:
    env = ClimbEnv(Design(), EnvConfig(start="train"))
    obs0, _ = env.reset(seed=0)
    env.data.qvel[:] = np.nan  # what a blown-up integrator leaves behind
    obs, reward, term, trunc, info = env.step(ZERO)
    assert term and info["termination"] == "unstable" and np.all(np.isfinite(obs))


def test_scripted_climber_climbs_the_5cm_step_from_primitive_ii() -> None:
    result = evaluate(ScriptedClimber(), PAPER, scenario="II", episodes=40, seed=0)
    s = result.summary
    assert s["episodes"] == 40 and s["success_rate"] >= 0.30
    assert s["success_ci95"][0] <= s["success_rate"] <= s["success_ci95"][1]
    assert s["outcome_counts"]["Success"] == s["successes"]


def test_scripted_climber_gains_act_where_they_say() -> None:
    """The climb gains apply once the tether is clipped on; the winch command is capped (and
    ignored by the environment until the rope is clipped on)."""
    obs = np.zeros(OBS_DIM, np.float32)
    obs[INDEX["connections.tether_attached"]] = 1.0  # clipped on, level: the winch wants to pull
    gains = ScriptedClimber(max_tension=0.4, climb_front_speed=0.5, climb_back_speed=0.7, tension_gain=10.0)
    action = gains.act(obs)
    assert action[4] == pytest.approx(0.4) and action[:4].tolist() == pytest.approx([0.5, 0.5, 0.7, 0.7])
    obs[INDEX["connections.tether_attached"]] = 0.0  # not yet clipped: waiting for the partner
    action = gains.act(obs)
    assert action[4] == pytest.approx(0.4) and action[:2].tolist() == pytest.approx([gains.wait_speed] * 2)
    obs[INDEX["front.pitch"]] = -1.0  # nose up past the target: the command goes below zero
    assert gains.act(obs)[4] < 0.0


def test_scripted_climber_switches_its_magnets_off_only_while_docked_at_the_face() -> None:
    obs = np.zeros(OBS_DIM, np.float32)
    climber = ScriptedClimber()
    assert climber.act(obs)[5:].tolist() == [1.0, 1.0]  # approaching: on, to dock
    obs[INDEX["connections.tether_attached"]] = 1.0  # clipped on, nose level: off, so the nose can rise
    assert climber.act(obs)[5:].tolist() == [-1.0, -1.0]
    obs[INDEX["front.pitch"]] = -(climber.magnets_off_below_rad + 0.01)  # nose up: on again, to push square
    assert climber.act(obs)[5:].tolist() == [1.0, 1.0]


def test_switching_the_magnets_off_while_docked_lifts_more_noses_on_the_same_episodes() -> None:
    """The measured reason for the rule (200 episodes: 20.5% -> 45.5%, docked to the horizon 59% -> 1.5%)."""
    on = ScriptedClimber(magnets_off_below_rad=float("-inf"))
    env = ClimbEnv(Design(), EnvConfig(start="II", horizon_actions=100))
    climbers = {"on": on, "off": ScriptedClimber()}
    paths = {name: [run_path(env, c, seed) for seed in range(8)] for name, c in climbers.items()}
    docked = {name: sum(p.info["outcome"] == "Aligned" for p in ps) for name, ps in paths.items()}
    assert docked["off"] + 3 <= docked["on"]


def test_the_winch_margin_drives_the_robots_exactly_as_a_floored_law() -> None:
    """Below-zero winch commands are labels for a clone, not pulls: the same climb, bit for bit."""
    climber = ScriptedClimber()
    runs = []
    for floor in (False, True):
        env = ClimbEnv(PAPER, EnvConfig(start="II", horizon_actions=150))
        obs, _ = env.reset(seed=0)
        trace, below = [], 0
        for _ in range(150):
            a = climber.act(obs)
            below += a[4] < 0
            if floor:
                a[4] = max(a[4], 0.0)
            obs, r, term, trunc, info = env.step(a)
            trace.append(obs)
            if term or trunc:
                break
        runs.append((np.array(trace), below))
    assert runs[0][1] > 0  # the margin was used: the nose passed the target pitch
    assert np.array_equal(runs[0][0], runs[1][0])


def test_cooperation_is_needed_a_lone_robot_and_an_unconnected_pair_do_not_climb() -> None:
    """The premise of the project: at most 5% (here at most 1 of 20) without the partner or connections."""
    res = bench_premise(episodes=20, seed=0)  # what `roach-design bench premise` measures, on 2 workers
    for name in premise_configs():
        assert res[name]["successes"] <= 1 and res[name]["unstable"] == 0, (name, res[name])


def test_a_paired_difference_counts_only_when_interval_and_mcnemar_agree() -> None:
    from roach_design.evaluation.stats import paired_difference, verdict

    five_of_five = paired_difference([True] * 24, [True] * 19 + [False] * 5)  # the quickstart's confirmation
    assert five_of_five["ci95"][0] > 0 and five_of_five["mcnemar_p"] > 0.05
    assert verdict(five_of_five["ci95"], five_of_five["mcnemar_p"]) == "not distinguishable"
    assert verdict([0.1, 0.3], 0.001) == "better" and verdict([-0.3, -0.1], 0.001) == "worse"
    assert verdict([-0.1, 0.2], 0.5) == "not distinguishable"


def test_holm_adjusts_a_family_of_comparisons_step_down() -> None:
    from roach_design.evaluation.stats import holm_adjust

    # sorted 0.01, 0.03, 0.04 times 3, 2, 1 gives 0.03, 0.06, 0.04, kept monotone: 0.03, 0.06, 0.06
    assert holm_adjust([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    assert holm_adjust([0.2]) == [0.2] and holm_adjust([0.6, 0.7]) == [1.0, 1.0] and holm_adjust([]) == []


def test_wilson_interval() -> None:
    assert wilson_interval(0, 10)[0] == 0.0 and wilson_interval(10, 10)[1] == pytest.approx(1.0)
    lo, hi = wilson_interval(50, 100)
    assert lo == pytest.approx(0.404, abs=1e-3) and hi == pytest.approx(0.596, abs=1e-3)


def test_a_transitions_interval_counts_an_episodes_exits_as_one_cluster() -> None:
    from roach_design.evaluation.stats import clustered_wilson_interval

    # one exit per episode: the plain interval
    assert clustered_wilson_interval([1] * 30 + [0] * 70, [1] * 100) == pytest.approx(wilson_interval(30, 100))
    # 20 episodes leaving the state 5 times each, every exit of an episode going the same way:
    # 100 exits that carry the information of 20
    same = clustered_wilson_interval([5] * 6 + [0] * 14, [5] * 20)
    assert same == pytest.approx(wilson_interval(6, 20), abs=1e-9) and same[0] < wilson_interval(30, 100)[0]
    # exits that alternate within every episode are less variable than independent ones: never narrower
    assert clustered_wilson_interval([1] * 20, [2] * 20) == pytest.approx(wilson_interval(20, 40))
    with pytest.raises(ValueError, match="successes <= trials"):
        clustered_wilson_interval([3], [2])


def test_evaluate_command_is_deterministic_and_writes_its_files(tmp_path) -> None:
    outs = []
    for k in range(2):
        out = tmp_path / f"run{k}"
        res = subprocess.run(
            [sys.executable, "-m", "roach_design.cli", "evaluate", "--controller", "scripted", "--scenario", "III",
             "--episodes", "4", "--seed", "7", "--workers", "0", "--out", str(out), "--json"],
            capture_output=True, text=True, check=True, cwd=tmp_path,
        )
        outs.append(json.loads(res.stdout))
        assert (out / "episodes.parquet").exists() and (out / "summary.json").exists()
    assert outs[0] == outs[1]
    # the text shows what the JSON holds, Table 4.1's transitions included
    text = subprocess.run([sys.executable, "-m", "roach_design.cli", "evaluate", "--controller", "scripted",
                           "--scenario", "III", "--episodes", "4", "--seed", "7", "--workers", "0"],
                          capture_output=True, text=True, check=True, cwd=tmp_path).stdout
    assert outs[0]["transitions"] and f"success {outs[0]['success_rate']:.1%}" in text
    for tr in outs[0]["transitions"]:
        assert f"{tr['from']} -> {tr['to']}" in text and f"{tr['probability']:.3f} [{tr['ci95'][0]:.2f}" in text, text
    import pandas as pd

    df = pd.read_parquet(tmp_path / "run0" / "episodes.parquet")
    assert len(df) == 4 and set(df["outcome"]) <= {str(o) for o in Outcome}
    bad = subprocess.run([sys.executable, "-m", "roach_design.cli", "evaluate", "--controller", "scripted",
                          "--scenario", "IV", "--episodes", "1"], capture_output=True, text=True, cwd=tmp_path)
    assert bad.returncode == 2 and "--scenario" in bad.stderr and "IV" in bad.stderr and "Traceback" not in bad.stderr


def test_randomized_physics_is_drawn_per_episode_and_applied() -> None:
    import mujoco

    ranges = (("floor_friction", 0.5, 0.9), ("magnet_strength", 0.5, 0.5), ("contact_timeconst_s", 0.004, 0.004))
    nominal = ClimbEnv(Design(), EnvConfig(start="II", horizon_actions=5))
    env = ClimbEnv(Design(), EnvConfig(start="II", horizon_actions=5, randomize=ranges))
    forces, frictions = [], set()
    for e in (nominal, env):
        e.reset(seed=4)
        for which in range(2):
            e.ix.set_magnet(e.data, which, True)
        mujoco.mj_forward(e.model, e.data)
        forces.append(float(np.abs(e.data.actuator_force[np.concatenate(e.ix.magnets)]).sum()))
    # the pull is half (the docked gap settles a few hundredths of a mm wider under the weaker pull)
    assert forces[1] == pytest.approx(0.5 * forces[0], rel=0.03)
    for s in range(5):
        env.reset(seed=s)
        frictions.add(round(float(env.model.geom_friction[env.ix.floor, 0]), 6))
        assert 0.5 <= env.physics["floor_friction"] <= 0.9 and env.model.geom_solref[0, 0] == 0.004
    assert len(frictions) == 5  # a new draw every episode, from the nominal model each time
    with pytest.raises(OptionError, match=r"^'randomize\.gravity' = \[1\.0, 2\.0\]"):
        EnvConfig(randomize=(("gravity", 1.0, 2.0),))
