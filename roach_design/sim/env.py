"""The cooperative climbing environment of the paper, built from a Design.

Interface (what ``policies`` relies on, Gymnasium style, no gym dependency):

* ``reset(seed=None) -> (obs, info)``; ``step(action) -> (obs, reward, terminated,
  truncated, info)``; ``obs_dim``, ``act_dim``; actions are float arrays in [-1, 1].
* ``info`` holds every reward term (``reward_terms``), the outcome state of this step,
  the connections and, when an episode ends, ``termination`` (its reason).

Observation (29 values, ``obs.LEGACY_OBS_DIM``): for the front then the back robot [x, y, z, vx, vy, vz, roll,
pitch, yaw, motor angle left, motor angle right] (motor angles wrapped to [-pi, pi)),
then the obstacle [kind (0 flat, 1 step, 2 slope), height m or angle rad, x of its foot],
then the connections [magnet 1 engaged, magnet 2 engaged, tether attached, tension]; 40 with
the design block (the searched mechanism fields, ``sim.design_space``) after them.

Action (7 values): leg speed of the front robot's left and right motors and of the back
robot's left and right motors (fraction of the no-load speed), tether tension and the
two magnets (a value above 0 switches that pair on, as an electro-permanent magnet: on or off).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import mujoco
import numpy as np

from mjcf_builder.physics import SHELL_PRIORITY, TIMESTEP_S
from mjcf_builder.runtime import BACK, FRONT, SceneIndex, has_warning, quat_to_euler
from mjcf_builder.scene import compile_model
from roach_design.core import checks
from roach_design.core.design import MAGNET_PROUD_M, Design
from roach_design.core.errors import OptionError, SpecError, collected, raise_all
from roach_design.core.seeding import ENV_STREAM, stream_rng
from roach_design.core.task import PAPER_BACK_START_XY_M
from roach_design.sim.design_space import design_features
from roach_design.sim.obs import CONNECTIONS, DESIGN, OBS_DIM, OBSTACLE, ROBOT_SLICES

CONTROL_DT_S = 0.1  # the paper: "we update the action every 0.1 second"
FRAME_SKIP = round(CONTROL_DT_S / TIMESTEP_S)  # physics steps per action
ACT_DIM = 7
OBSTACLE_CODES = {"flat": 0.0, "step": 1.0, "slope": 2.0}
STARTS = ("train", "I", "II", "III")
# "mix": each episode draws one of STARTS, so training also covers the states a policy
# that starts far back only passes through (aligned at the step, pitched up on it)
MIX = "mix"
ENGAGED_FRACTION = 0.1


class Outcome(StrEnum):
    """Outcome states of the paper's primitive analysis (Figures 4.5, 4.7, Table 4.1)."""

    START = "Start"
    ALIGNED = "Aligned"
    PITCHED_UP = "Pitched Up"
    SUCCESS = "Success"
    FLIP_OVER = "Flip Over"
    LATERAL = "Lateral"


ABSORBING = (Outcome.SUCCESS, Outcome.FLIP_OVER, Outcome.LATERAL)


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the reward terms (paper values); a term missing from a stage is 0."""

    survival: float = 0.05
    forward: float = 1.0
    lateral_velocity: float = 0.5
    align: float = 1.0
    lateral_offset: float = 0.5
    yaw: float = 0.1  # p in R3: big enough to matter, small enough that standing still loses
    height: float = 1.0


# Which terms each of the paper's reward functions adds (R_k includes R_1 .. R_k).
REWARD_TERMS = {
    "r1": ("survival", "forward", "lateral_velocity"),
    "r2": ("align", "lateral_offset"),
    "r3": ("yaw",),
    "r4": ("height",),
}


# Physics drawn per episode (domain randomisation): name -> the widest range allowed. A
# design that works only at one exact friction or magnet strength then loses.
RANDOMIZABLE = {
    "floor_friction": (0.2, 2.0),  # floor and step, against legs and shells (the paper: 1.0)
    "shell_friction": (0.05, 1.0),  # shell-shell and leg-shell (assumed 0.3)
    "magnet_strength": (0.3, 2.0),  # factor on the magnetostatic pull (grade and size tolerance)
    "contact_timeconst_s": (0.002, 0.02),  # every contact's solref time constant (2 ms nominal)
}


def randomize_table(where: str, v: Any) -> tuple[tuple[str, float, float], ...]:
    """A TOML table of name = [low, high], one physical quantity drawn per episode each: the
    study spec's ``[task.randomize]`` and a curriculum stage's ``randomize`` read alike."""
    if not isinstance(v, dict):
        raise SpecError(where, v, f"a table of name = [low, high]; names: {', '.join(RANDOMIZABLE)}")
    out, errors = [], []
    for name, rng in v.items():  # every entry's mistake at once, as the rest of a file's are
        with collected(errors):
            out.append(_randomize_entry(f"{where}.{name}", name, rng))
    raise_all(errors)
    return tuple(out)


def _randomize_entry(w: str, name: str, rng: Any) -> tuple[str, float, float]:
    if allowed := randomize_mistake(name):  # the name first: its range means nothing without it
        raise SpecError(w, rng, allowed)
    if not isinstance(rng, list) or len(rng) != 2 or not all(
            isinstance(x, int | float) and not isinstance(x, bool) for x in rng):
        raise SpecError(w, rng, "two numbers: " + _allowed_range(name))
    lo, hi = float(rng[0]), float(rng[1])
    if allowed := randomize_mistake(name, lo, hi):
        raise SpecError(w, rng, allowed)
    return name, lo, hi


def randomize_mistake(name: str, lo: float | None = None, hi: float | None = None) -> str | None:
    """What is allowed, if ``name`` drawn from [lo, hi] is not (without a range: if the name is
    not): the one rule both a table and an ``EnvConfig`` built in code are held to."""
    if name not in RANDOMIZABLE:
        return checks.one_of(name, RANDOMIZABLE)
    if lo is None or hi is None:
        return None
    a, b = RANDOMIZABLE[name]
    return None if math.isfinite(lo) and math.isfinite(hi) and a <= lo <= hi <= b else _allowed_range(name)


def _allowed_range(name: str) -> str:
    a, b = RANDOMIZABLE[name]
    return f"[low, high] with {a:g} <= low <= high <= {b:g}"


@dataclass(frozen=True)
class EnvConfig:
    """Everything about an episode that is not the mechanism: start, reward, horizon."""

    start: str = "train"
    # start "mix": how often each of STARTS is drawn (empty: equally often). Training can
    # weight the starts where the climb fails (pitched up at the edge) above the walk to it.
    mix_weights: tuple[float, ...] = ()
    reward: str = "r4"  # the paper's R_k: r1 .. r4, each including those before
    weights: RewardWeights = field(default_factory=RewardWeights)
    connections: bool = True  # False: the flat stage, last three actions forced to zero
    horizon_actions: int = 100  # 10 s for training; evaluation uses longer horizons
    back_start_xy_m: tuple[float, float] = PAPER_BACK_START_XY_M  # primitive I's (x2, y2)
    start_noise_m: float = 0.01
    # primitive III: how far the pitched-up front robot's nose reaches past the edge, drawn
    # per episode, from the nose at the edge to the front hips about 1 cm over the top (the
    # paper's end of II: "the front legs of the front robot on top of the step"). The climb
    # is a knife edge in it (scripted climber, 40 episodes each at 0/5/10/15/20/25 mm:
    # 0/75/50/100/5/0%, docs/experiments/iii_overhang.py), so a single placement would
    # measure the placement, not the climber.
    iii_overhang_m: tuple[float, float] = (0.0, 0.025)
    start_yaw_noise_rad: float = math.radians(15.0)
    lateral_yaw_rad: float = math.radians(60.0)  # heading beyond this for 1 s: Lateral
    lateral_hold_actions: int = 10
    release_margin_m: float = 0.01  # hind end within this of the edge: release all
    # r_align (paper 3.3.1): "the back robot is behind the front robot and the distance
    # between two robots is less than 3cm"; measured between the magnet faces
    align_distance_m: float = 0.03
    # Evaluation ends an episode on success; training keeps going, so that reaching the
    # top is not cut short of the rewards it earns there (forward running, height).
    terminate_on_success: bool = True
    # Training: success ends the episode and pays this step's reward for every step left to
    # the horizon, the value of staying on top. Without it, a 30 s episode that climbs and
    # one that sits pitched up against the step earn about the same, while a climb risks a
    # flip that ends the episode: TRPO learned to stop climbing (batch success 17% -> 5%).
    success_pays_horizon: bool = False
    randomize: tuple[tuple[str, float, float], ...] = ()  # (name in RANDOMIZABLE, low, high) per episode

    def __post_init__(self) -> None:
        """Every independent mistake at once, so a curriculum stage lists all of its own."""
        errors: list[OptionError] = []
        for name, lo, hi in self.randomize:
            if allowed := randomize_mistake(name, lo, hi):
                errors.append(OptionError(f"randomize.{name}", [lo, hi], allowed))
        lo, hi = self.iii_overhang_m
        if not (0.0 <= lo <= hi <= 0.05):
            errors.append(OptionError("iii_overhang_m", list(self.iii_overhang_m),
                                      "[low, high], 0 <= low <= high <= 0.05 m"))
        if self.start not in (*STARTS, MIX):
            errors.append(OptionError("start", self.start, f"one of {', '.join((*STARTS, MIX))}"))
        w = self.mix_weights
        if w and not (len(w) == len(STARTS) and all(math.isfinite(x) and x >= 0 for x in w) and sum(w) > 0):
            errors.append(OptionError("mix_weights", list(w), f"{len(STARTS)} weights >= 0 for the starts "
                                      f"{', '.join(STARTS)}, not all 0 (empty: equally often)"))
        if self.reward not in REWARD_TERMS:
            errors.append(OptionError("reward", self.reward, f"one of {', '.join(REWARD_TERMS)}"))
        if self.horizon_actions < 1:
            errors.append(OptionError("horizon_actions", self.horizon_actions, "at least 1"))
        raise_all(errors)

    @property
    def enabled_terms(self) -> tuple[str, ...]:
        keys = list(REWARD_TERMS)
        return tuple(t for k in keys[: keys.index(self.reward) + 1] for t in REWARD_TERMS[k])


@dataclass
class _Geometry:
    kind: str
    foot_x: float  # where the obstacle starts rising
    edge_x: float  # where its flat top begins
    top_z: float
    size: float  # height (step) or angle in rad (slope), 0 for flat


def obstacle_geometry(design: Design) -> _Geometry:
    a = design.arena
    if a.obstacle == "step":
        return _Geometry("step", a.obstacle_distance_m, a.obstacle_distance_m, a.step_height_m, a.step_height_m)
    if a.obstacle == "slope":
        th = math.radians(a.slope_angle_deg)
        return _Geometry("slope", a.obstacle_distance_m, a.obstacle_distance_m + a.slope_height_m / math.tan(th),
                         a.slope_height_m, th)
    return _Geometry("flat", math.inf, math.inf, 0.0, 0.0)


def check_start(design: Design, config: EnvConfig) -> None:
    """Primitive I's back-robot start: finite, behind the front robot, clear of it and inside the channel.

    Called before any episode runs (and again by the env), so that overlapping robots
    are refused rather than counted as an instant success.
    """
    x2, y2 = config.back_start_xy_m
    if config.start not in ("I", MIX):  # only primitive I's episodes read it: another task would ignore it
        if (x2, y2) != PAPER_BACK_START_XY_M:
            option, v = ("--start-x", x2) if x2 != PAPER_BACK_START_XY_M[0] else ("--start-y", y2)
            raise OptionError(option, v, f"only with --scenario I (this task's start, '{config.start}', puts the "
                                         "robots where the paper does)")
        return
    n, r, a = config.start_noise_m, design.robot, design.arena
    for option, v in (("--start-x", x2), ("--start-y", y2)):
        if not math.isfinite(v):
            raise OptionError(option, v, "a finite number of metres")
    clear = r.body_length_m + 2 * n
    if x2 > -clear:
        raise OptionError("--start-x", x2, f"behind the front robot and clear of it: x2 <= {-clear:.3f} m "
                                           f"(a body length plus the start noise)")
    room = a.channel_width_m / 2 - r.body_width_m / 2 - n
    if a.walls and abs(y2) > room:
        raise OptionError("--start-y", y2, f"inside the {a.channel_width_m:g} m channel: |y| <= {room:.3f}")


class ClimbEnv:
    """Two robots, one obstacle, the paper's connection rules and rewards."""

    obs_dim = OBS_DIM
    act_dim = ACT_DIM
    physics_hook: Any = None  # called as hook(model, data) after every physics step when set

    def __init__(self, design: Design, config: EnvConfig | None = None, *, model: mujoco.MjModel | None = None,
                 seed: int | None = None) -> None:
        self.design = design
        self.config = config or EnvConfig()
        self.model = model if model is not None else compile_model(design)
        self.data = mujoco.MjData(self.model)
        self.ix = SceneIndex(self.model)
        self.geometry = obstacle_geometry(design)
        self._design_obs = design_features(design)
        # a pair counts as engaged while it pulls at least this (10% of its contact pull)
        self._engaged_pull_n = ENGAGED_FRACTION * self.ix.magnet_pull(0.0)
        self._front_geoms = self._robot_geom_ids(FRONT)
        self._back_geoms = self._robot_geom_ids(BACK)
        self._rng = stream_rng(seed, ENV_STREAM) if seed is not None else np.random.default_rng()
        self._nominal = {"friction": self.model.geom_friction.copy(), "solref": self.model.geom_solref.copy(),
                         "gain": self.model.actuator_gainprm.copy(), "force": self.model.actuator_forcerange.copy()}
        self.physics: dict[str, float] = {}
        self._terms = self.config.enabled_terms
        self._t = 0
        self._states: list[Outcome] = []
        self._obs = np.zeros(OBS_DIM, np.float32)

    # --- public interface -----------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        if seed is not None:
            self._rng = stream_rng(seed, ENV_STREAM)
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        self.ix.attach_tether(False)
        self._released = False
        self._switched = np.zeros(2, bool)  # what the EPMs are set to
        self._magnets_on = np.zeros(2, bool)  # engaged: switched on and pulling (observed)
        self._lateral_count = 0
        self._t = 0
        self._states: list[Outcome] = []
        self._randomize()
        start = self.config.start
        if start == MIX:
            w = self.config.mix_weights
            k = self._rng.choice(len(STARTS), p=np.asarray(w) / sum(w)) if w else self._rng.integers(len(STARTS))
            start = STARTS[int(k)]
        self.start_kind = start
        self._start_state(start)
        mujoco.mj_forward(m, d)
        self._measure()
        self.state = self._classify()
        self._states = [self.state]
        self._obs = self._observe()
        return self._obs.copy(), {"outcome": str(self.state)}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        m, d, ix = self.model, self.data, self.ix
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        if a.shape != (ACT_DIM,):
            raise ValueError(f"action must have shape ({ACT_DIM},), got {a.shape}")
        if not self.config.connections:
            a[4:] = 0.0
        speed = self.design.robot.motor_speed_max_rad_s
        for robot, (left, right) in ((FRONT, a[0:2]), (BACK, a[2:4])):
            motors = ix.robots[robot].motors
            d.ctrl[motors[0]] = left * speed
            d.ctrl[motors[1]] = right * speed
        self._apply_connections(a)
        before = self._positions()
        if self.physics_hook is None:
            mujoco.mj_step(m, d, nstep=FRAME_SKIP)
        else:  # measurement runs (bench contacts): look at every physics step
            for _ in range(FRAME_SKIP):
                mujoco.mj_step(m, d)
                self.physics_hook(m, d)
        self._t += 1
        info: dict[str, Any] = {}
        if has_warning(d) or not np.all(np.isfinite(d.qpos)) or not np.all(np.isfinite(d.qvel)):
            info.update(termination="unstable", outcome=str(self.state), reward_terms={}, states=list(self._states))
            mujoco.mj_resetData(m, d)  # never hand NaN to the caller
            return self._obs.copy(), 0.0, True, False, info
        self._measure()
        terms = self._reward_terms(before)
        reward = float(sum(terms.values()))
        self._update_release()
        self.state = self._classify()
        if self.state != self._states[-1]:
            self._states.append(self.state)
        self._obs = self._observe()
        terminated = self.state in ABSORBING and (
            self.state != Outcome.SUCCESS or self.config.terminate_on_success)
        truncated = not terminated and self._t >= self.config.horizon_actions
        if terminated and self.state == Outcome.SUCCESS and self.config.success_pays_horizon:
            terms["success_remainder"] = reward * (self.config.horizon_actions - self._t)
            reward += terms["success_remainder"]
        info.update(reward_terms=terms, outcome=str(self.state), magnets=self._magnets_on.tolist(),
                    tether_attached=ix.tether_attached(), time_s=self._t * CONTROL_DT_S)
        if terminated or truncated:
            info["termination"] = {Outcome.SUCCESS: "success", Outcome.FLIP_OVER: "flip",
                                   Outcome.LATERAL: "lateral"}.get(self.state, "horizon")
            info["states"] = [str(s) for s in self._states]
        return self._obs.copy(), reward, terminated, truncated, info

    @property
    def states_visited(self) -> list[Outcome]:
        return list(self._states)

    def _measure(self) -> None:
        """Quantities of this instant that rules, rewards and observations share."""
        d, ix = self.data, self.ix
        self._euler = {r: quat_to_euler(self._quat(r)) for r in (FRONT, BACK)}
        self._gaps = (ix.magnet_gap(d, 0), ix.magnet_gap(d, 1))
        f, b = ix.robots[FRONT].body, ix.robots[BACK].body
        rel = d.xpos[b] - d.xpos[f]
        heading = d.xmat[f]  # row-major 3x3: the body x axis is its first column
        self._behind = float(rel[0] * heading[0] + rel[1] * heading[3] + rel[2] * heading[6]) < 0.0
        self._aligned = self._behind and min(self._gaps) < self.config.align_distance_m
        for k in range(2):
            self._magnets_on[k] = bool(self._switched[k] and self._behind
                                       and ix.magnet_pull(self._gaps[k]) >= self._engaged_pull_n)

    # --- connections ----------------------------------------------------------------
    def _apply_connections(self, a: np.ndarray) -> None:
        ix, d = self.ix, self.data
        for k in range(2):
            self._switched[k] = bool(a[5 + k] > 0.0 and not self._released)
            ix.set_magnet(d, k, self._switched[k])
        if (self.config.connections and not self._released and not ix.tether_attached()
                and ix.tether_length(d) <= self.design.tether.length_m  # a rope that reaches
                and self._front_touches_obstacle()):
            ix.attach_tether(True)
        ix.set_tether(d, max(a[4], 0.0) if ix.tether_attached() else 0.0)

    def _update_release(self) -> None:
        """All connections let go once the front robot's hind end nears the edge."""
        if self._released or self.geometry.kind == "flat":
            return
        rear = self.data.site_xpos[self.ix.robots[FRONT].rear_end]
        if rear[0] >= self.geometry.edge_x - self.config.release_margin_m:
            self._released = True
            self.ix.attach_tether(False)
            self.ix.set_tether(self.data, 0.0)
            for k in range(2):
                self.ix.set_magnet(self.data, k, False)
            self._switched[:] = False
            self._magnets_on[:] = False

    def _front_touches_obstacle(self) -> bool:
        if self.ix.obstacle < 0 or self.data.ncon == 0:
            return False
        nose_x = self.data.site_xpos[self.ix.robots[FRONT].front_end][0]
        if nose_x < self.geometry.foot_x - 0.05:  # nowhere near: skip the contact scan
            return False
        pairs = self.data.contact.geom
        hit = (pairs[:, 0] == self.ix.obstacle) & self._front_geoms[pairs[:, 1]]
        hit |= (pairs[:, 1] == self.ix.obstacle) & self._front_geoms[pairs[:, 0]]
        return bool(hit.any())

    def _back_off(self, clearance_m: float) -> None:
        """Move the back robot straight back until no part of it is inside the front robot."""
        m, d = self.model, self.data
        front, back = self._front_geoms, self._back_geoms
        x = self.ix.robots[BACK].qpos
        for _ in range(20):
            mujoco.mj_forward(m, d)
            c = d.contact  # this instant's ncon contacts, as arrays
            between = (front[c.geom1] & back[c.geom2]) | (back[c.geom1] & front[c.geom2])
            deepest = float(c.dist[between].min()) if between.any() else 0.0
            if deepest >= 0.0:
                return
            d.qpos[x] -= clearance_m - deepest

    def _robot_geom_ids(self, robot: str) -> np.ndarray:
        """Boolean mask over geoms: True for the geoms of ``robot``."""
        body_ids = [b for b in range(self.model.nbody) if self.model.body(b).name.startswith(f"{robot}/")]
        return np.isin(self.model.geom_bodyid, body_ids)

    # --- rewards --------------------------------------------------------------------
    def _positions(self) -> np.ndarray:
        d, ix = self.data, self.ix
        return np.array([d.qpos[ix.robots[r].qpos:ix.robots[r].qpos + 2] for r in (FRONT, BACK)])

    def _reward_terms(self, before: np.ndarray) -> dict[str, float]:
        w = self.config.weights
        vel = (self._positions() - before) / CONTROL_DT_S  # mean velocity over the action
        (x1, y1), (x2, y2) = self._positions()
        yaw1 = self._euler[FRONT][2]
        d = self.data
        f = self.ix.robots[FRONT]
        values = {
            "survival": w.survival,
            "forward": w.forward * (vel[0, 0] + vel[1, 0]),
            "lateral_velocity": -w.lateral_velocity * (abs(vel[0, 1]) + abs(vel[1, 1])),
            # once every connection has let go at the edge, alignment has done its job:
            # the term stays earned, so reaching the top is not a loss of r_align
            "align": w.align * float(self._aligned_now() or self._released),
            "lateral_offset": -w.lateral_offset * abs(y2 - y1),
            "yaw": -w.yaw * abs(yaw1),
            "height": w.height * (d.site_xpos[f.front_end][2] + d.site_xpos[f.rear_end][2]),
        }
        return {k: float(values[k]) for k in self._terms}

    def _aligned_now(self) -> bool:
        """The paper's r_align: back robot behind, magnet faces closer than ``align_distance_m``."""
        return self._aligned

    # --- outcome states -------------------------------------------------------------
    def _quat(self, robot: str) -> np.ndarray:
        a = self.ix.robots[robot].qpos
        return self.data.qpos[a + 3:a + 7]

    def _classify(self) -> Outcome:
        """State of this instant; Success, Flip Over and Lateral are absorbing."""
        if self._states_absorbed():
            return self._states[-1]
        d, ix, g = self.data, self.ix, self.geometry
        for r in (FRONT, BACK):
            if d.xmat[ix.robots[r].body][8] < 0.0:  # body z axis points down
                return Outcome.FLIP_OVER
        f = ix.robots[FRONT]
        rear, nose = d.site_xpos[f.rear_end], d.site_xpos[f.front_end]
        if g.kind != "flat" and rear[0] > g.edge_x + 0.005 and rear[2] > g.top_z - 0.005:
            return Outcome.SUCCESS
        yaw1 = abs(self._euler[FRONT][2])
        self._lateral_count = self._lateral_count + 1 if yaw1 > self.config.lateral_yaw_rad else 0
        if self._lateral_count >= self.config.lateral_hold_actions:
            return Outcome.LATERAL
        if g.kind != "flat":
            # hysteresis: entering needs the nose over the edge, leaving needs a clear drop,
            # so a nose bobbing at the edge does not count as many fall-backs
            was_up = bool(self._states) and self._states[-1] == Outcome.PITCHED_UP
            up = nose[0] > g.edge_x - 0.005 and nose[2] > g.top_z - 0.005
            still_up = nose[0] > g.edge_x - 0.03 and nose[2] > g.top_z - 0.02
            if up or (was_up and still_up):
                return Outcome.PITCHED_UP
        if self._magnets_on.any() or self._aligned_now():
            return Outcome.ALIGNED
        return Outcome.START

    def _states_absorbed(self) -> bool:
        return bool(self._states) and self._states[-1] in ABSORBING

    # --- observation ----------------------------------------------------------------
    def _observe(self) -> np.ndarray:
        d, ix, g = self.data, self.ix, self.geometry
        o = np.empty(OBS_DIM, np.float32)
        for r in (FRONT, BACK):
            ri, k = ix.robots[r], ROBOT_SLICES[r].start
            o[k:k + 3] = d.qpos[ri.qpos:ri.qpos + 3]
            o[k + 3:k + 6] = d.qvel[ri.dof:ri.dof + 3]
            o[k + 6:k + 9] = self._euler[r]
            o[k + 9:k + 11] = (d.qpos[list(ri.crank_qpos)] + math.pi) % (2 * math.pi) - math.pi
        o[OBSTACLE] = (OBSTACLE_CODES[g.kind], g.size, g.foot_x if math.isfinite(g.foot_x) else 0.0)
        # the tension observed is the winch's command as the model holds it (0 once released)
        o[CONNECTIONS] = (self._magnets_on[0], self._magnets_on[1], ix.tether_attached(), d.ctrl[ix.tether])
        o[DESIGN] = self._design_obs
        return o

    # --- initial states -------------------------------------------------------------
    def _randomize(self) -> None:
        """Draw this episode's physics (the config's ranges) onto the model, from the nominal values."""
        if not self.config.randomize:
            return
        m, nom = self.model, self._nominal
        m.geom_friction[:] = nom["friction"]
        m.geom_solref[:] = nom["solref"]
        m.actuator_gainprm[:] = nom["gain"]
        m.actuator_forcerange[:] = nom["force"]
        self.physics = {name: float(self._rng.uniform(lo, hi)) for name, lo, hi in self.config.randomize}
        for name, v in self.physics.items():
            if name == "floor_friction":
                m.geom_friction[[g for g in (self.ix.floor, self.ix.obstacle) if g >= 0], 0] = v
            elif name == "shell_friction":
                m.geom_friction[m.geom_priority == SHELL_PRIORITY, 0] = v
            elif name == "magnet_strength":
                ids = np.concatenate([np.asarray(i) for i in self.ix.magnets])
                m.actuator_gainprm[ids, :2] = nom["gain"][ids, :2] * v
                m.actuator_forcerange[ids] = nom["force"][ids] * v
            elif name == "contact_timeconst_s":
                m.geom_solref[:, 0] = v

    def _start_state(self, start: str) -> None:
        c, rng, ix, d = self.config, self._rng, self.ix, self.data
        z0 = self.design.robot.leg_length_m + 0.001
        length = self.design.robot.body_length_m
        if start == "train":
            n = c.start_noise_m
            ix.place(d, FRONT, *rng.uniform(-n, n, 2), z0, yaw=rng.uniform(-0.05, 0.05))
            x2, y2 = PAPER_BACK_START_XY_M
            ix.place(d, BACK, x2 + rng.uniform(-n, n), y2 + rng.uniform(-n, n), z0, yaw=rng.uniform(-0.05, 0.05))
        elif start == "I":
            check_start(self.design, c)
            x2, y2 = c.back_start_xy_m
            r, beta = rng.uniform(0.0, c.start_noise_m), rng.uniform(0.0, 2 * math.pi)
            yaw = (math.atan2(y2, x2) % (2 * math.pi)) - math.pi + rng.uniform(-1, 1) * c.start_yaw_noise_rad
            ix.place(d, FRONT, 0.0, 0.0, z0)
            ix.place(d, BACK, x2 + r * math.cos(beta), y2 + r * math.sin(beta), z0, yaw=yaw)
        elif start in ("II", "III"):
            self._aligned_start(start, z0, length)

    def _aligned_start(self, start: str, z0: float, length: float) -> None:
        """Aligned pair with magnets engaged; for III the front robot already pitched up."""
        ix, d, g, rng = self.ix, self.data, self.geometry, self._rng
        edge = g.foot_x if math.isfinite(g.foot_x) else 0.5
        n = self.config.start_noise_m
        gap = 2 * MAGNET_PROUD_M + 0.0005  # between the shells: the magnet faces 0.5 mm apart
        if start == "II":
            x1 = edge - 0.15 + rng.uniform(-n, n)
            ix.place(d, FRONT, x1, rng.uniform(-n / 2, n / 2), z0, yaw=rng.uniform(-0.05, 0.05))
            ix.place(d, BACK, x1 - length - gap, d.qpos[ix.robots[FRONT].qpos + 1], z0, yaw=0.0)
        else:
            h = g.top_z
            over = rng.uniform(*self.config.iii_overhang_m) if g.kind == "step" else 0.0
            pitch = -math.asin(min(0.95, (h + 0.004) / (length - over))) if g.kind == "step" else -g.size
            # hind legs on the floor, the underside resting on the edge with the nose ``over`` past it
            x1 = edge - 0.5 * length * math.cos(pitch) - 0.004 + over * math.cos(pitch)
            z1 = z0 + 0.5 * length * math.sin(-pitch)
            q = np.array([math.cos(pitch / 2), 0.0, math.sin(pitch / 2), 0.0])
            a = ix.robots[FRONT].qpos
            ix.place(d, FRONT, x1, rng.uniform(-n / 2, n / 2), z1)
            d.qpos[a + 3:a + 7] = q
            rear_x = x1 - 0.5 * length * math.cos(pitch)
            ix.place(d, BACK, rear_x - 0.5 * length - gap, d.qpos[a + 1], z0)
            # the pitched front robot's rear face leans back into a back robot placed by the
            # centre line: without this the two start a centimetre inside each other, and the
            # contact solver throws the front robot flat before the first action
            self._back_off(MAGNET_PROUD_M)
            ix.attach_tether(True)
        # magnets switched on from the start, pulled together for a moment before control
        for k in range(2):
            ix.set_magnet(d, k, True)
        self._switched[:] = True
        mujoco.mj_step(self.model, d, nstep=round(0.05 / TIMESTEP_S))  # 50 ms to settle face to face
        d.time = 0.0
