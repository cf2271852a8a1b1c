"""Episodes on both cores: persistent worker processes, only plain data crossing.

A worker builds its environment from the (picklable, frozen) Design and EnvConfig and
keeps it; the parent sends an *actor* (any picklable object with ``start_path(seed)``
and ``act(obs) -> action``; a policy snapshot of numpy weights, or the scripted
climber) and gets numpy arrays back. Every path's seed is derived from the caller's seed
and the path's position, so results do not depend on which worker ran what.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from dataclasses import dataclass, field
from typing import Any, Protocol

import mujoco
import numpy as np

from mjcf_builder.scene import compile_model
from roach_design.core.design import Design
from roach_design.core.errors import UserError
from roach_design.core.limits import SAMPLING_WORKERS
from roach_design.core.process import die_with_parent
from roach_design.core.seeding import path_seed
from roach_design.sim.env import FRAME_SKIP, ClimbEnv, EnvConfig
from roach_design.sim.obs import INDEX


class Actor(Protocol):
    def start_path(self, seed: int) -> None: ...

    def act(self, obs: np.ndarray) -> np.ndarray: ...


@dataclass
class Path:
    """One episode: arrays over its actions, plus the environment's final info."""

    seed: int
    obs: np.ndarray  # (T + 1, obs_dim): includes the observation after the last action
    actions: np.ndarray  # (T, act_dim)
    rewards: np.ndarray  # (T,)
    terminated: bool
    info: dict[str, Any] = field(default_factory=dict)
    initial_state: dict[str, float] = field(default_factory=dict)
    max_abs_roll_rad: float = 0.0
    max_abs_pitch_rad: float = 0.0
    time_to_success_s: float | None = None

    @property
    def length(self) -> int:
        return len(self.rewards)


ROLL, PITCH = INDEX["front.roll"], INDEX["front.pitch"]


def run_path(env: ClimbEnv, actor: Actor, seed: int, keep_arrays: bool = True) -> Path:
    obs, _ = env.reset(seed=seed)
    actor.start_path(seed)
    initial = {f"{r}_{q}": float(obs[INDEX[f"{r}.{f}"]]) for r in ("front", "back")
               for f, q in (("x", "x_m"), ("y", "y_m"), ("yaw", "yaw_rad"))}
    observations, actions, rewards = [obs], [], []
    roll = pitch = 0.0
    while True:
        a = np.asarray(actor.act(obs), dtype=np.float32)
        obs, r, terminated, truncated, info = env.step(a)
        if keep_arrays:
            observations.append(obs)
            actions.append(a)
        rewards.append(r)
        roll, pitch = max(roll, abs(float(obs[ROLL]))), max(pitch, abs(float(obs[PITCH])))
        if terminated or truncated:
            break
    success_t = info["time_s"] if info.get("termination") == "success" else None
    return Path(
        seed=seed,
        obs=np.asarray(observations, np.float32) if keep_arrays else np.zeros((0, env.obs_dim), np.float32),
        actions=np.asarray(actions, np.float32) if keep_arrays else np.zeros((0, env.act_dim), np.float32),
        rewards=np.asarray(rewards, np.float32), terminated=bool(terminated),
        info={k: v for k, v in info.items() if k in ("termination", "outcome", "states", "time_s")},
        initial_state=initial, max_abs_roll_rad=roll, max_abs_pitch_rad=pitch, time_to_success_s=success_t,
    )


# --- worker side ---------------------------------------------------------------------
class _Handler:
    """What a worker does with one message; also used in-process when n_workers == 0.

    Models arrive compiled (the parent compiles each design once); a worker keeps one
    environment per (design, config) and copies the model it got, since an environment
    changes its own model's tether flag.
    """

    def __init__(self, design: Design, config: EnvConfig, model: mujoco.MjModel) -> None:
        self.design, self.config = design, config
        self.models: dict[Design, mujoco.MjModel] = {design: model}
        self.envs: dict[tuple[Design, EnvConfig], ClimbEnv] = {}

    def env_for(self, d: Design | None = None, c: EnvConfig | None = None,
                model: mujoco.MjModel | None = None) -> ClimbEnv:
        key = (d or self.design, c or self.config)
        if key not in self.envs:
            if len(self.envs) > 8:  # a long-lived pool that has seen many designs
                self.envs.clear()
                self.models = {self.design: self.models[self.design]}
            if model is not None:
                self.models[key[0]] = model
            self.envs[key] = ClimbEnv(*key, model=self.models[key[0]].__copy__())
        return self.envs[key]

    def __call__(self, msg: tuple) -> Any:
        kind = msg[0]
        if kind == "paths":  # collect whole paths until at least n actions, path k in condition k % n
            _, actor, n_actions, seeds, conditions, offset = msg
            envs = [self.env_for(d, None, m) for d, m in conditions] if conditions else [self.env_for()]
            out, count, k = [], 0, 0
            while count < n_actions:
                env = envs[(offset + k * BATCH_SHARDS) % len(envs)]
                p = run_path(env, actor, seeds[k])
                out.append(p)
                count += p.length
                k += 1
            return out
        if kind == "episodes":  # evaluation: given seeds, maybe another design/config
            _, actor, seeds, d, c, keep, model = msg
            env = self.env_for(d, c, model)
            return [run_path(env, actor, s, keep_arrays=keep) for s in seeds]
        if kind == "raw":  # raw mj_step replay of given action sequences on this model
            return _raw_replay(self.env_for(), msg[1])
        raise ValueError(f"unknown command {kind!r}")


def _worker(conn, design: Design, config: EnvConfig) -> None:
    die_with_parent()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    handler = _Handler(design, config, conn.recv())  # the compiled model, sent once this process is up
    while True:
        msg = conn.recv()
        if msg[0] == "close":
            conn.close()
            return
        try:
            conn.send(("ok", handler(msg)))
        except UserError as exc:  # bad input: the parent re-raises it as it is (same kind)
            conn.send(("user_error", exc))
        except Exception as exc:  # report, never hang the parent
            import traceback

            conn.send(("error", f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"))


def _raw_replay(env: ClimbEnv, replays: list[tuple[int, np.ndarray]]) -> tuple[int, float]:
    """The same starts and motor commands as the environment saw, through bare mj_step.

    That is the ceiling the environment is measured against: identical physics work,
    none of the environment's Python (rules, rewards, observations, policy).
    """
    m, d = env.model, env.data
    motors = [a for r in env.ix.robots.values() for a in r.motors]
    speed = env.design.robot.motor_speed_max_rad_s
    steps, wall = 0, 0.0
    for seed, actions in replays:
        env.reset(seed=seed)
        t0 = time.perf_counter()
        for a in actions:
            d.ctrl[motors] = a[:4] * speed
            mujoco.mj_step(m, d, nstep=FRAME_SKIP)
        wall += time.perf_counter() - t0
        steps += len(actions) * FRAME_SKIP
    return steps, wall


# --- parent side ---------------------------------------------------------------------
BATCH_SHARDS = 2  # a TRPO batch is collected as 2 independent shards (one per core here)


class Sampler:
    """A pool of ``n_workers`` processes that keep an environment each.

    ``n_workers=0`` runs everything in this process (same numbers as one worker): for
    tests and for callers that are already one of many processes.
    """

    def __init__(self, design: Design, config: EnvConfig | None = None, n_workers: int = SAMPLING_WORKERS,
                 conditions: list[Design] | None = None) -> None:
        """``conditions``: the designs a TRPO batch is spread over (a design in several arenas);
        default: ``design`` alone."""
        self.design, self.config = design, config or EnvConfig()
        self._models: dict[Design, mujoco.MjModel] = {}
        model = self.model_for(design)
        self.conditions = list(conditions) if conditions else [design]
        for d in self.conditions:
            self.model_for(d)
        self._local = _Handler(design, self.config, model) if n_workers == 0 else None
        self.n_workers = max(1, n_workers)
        ctx = mp.get_context("spawn")  # no forked torch/OpenMP state in workers
        self._conns, self._procs = [], []
        for _ in range(0 if self._local else self.n_workers):
            parent, child = ctx.Pipe()
            # only small arguments at the start: Python (3.11) writes them to a pipe whose other
            # end it keeps open until the write ends, so a child that died before reading a
            # large one (the 280 kB model) would hang this process for ever (python/cpython#118981)
            proc = ctx.Process(target=_worker, args=(child, design, self.config), daemon=True)
            proc.start()
            child.close()
            self._conns.append(parent)
            self._procs.append(proc)
        try:
            for i, conn in enumerate(self._conns):
                self._send(i, conn, model)
        except BaseException:
            self.close()
            raise

    def model_for(self, design: Design) -> mujoco.MjModel:
        """Each design is compiled once, here; workers get the compiled model."""
        if design not in self._models:
            self._models[design] = compile_model(design)
        return self._models[design]

    def set_conditions(self, designs: list[Design]) -> None:
        """Spread the next batches over ``designs`` instead; models of designs no longer used are dropped."""
        keep = {self.design, *designs}
        self._models = {d: m for d, m in self._models.items() if d in keep}
        self.conditions = list(designs) or [self.design]
        for d in self.conditions:
            self.model_for(d)

    def _call(self, messages: list[tuple]) -> list[Any]:
        """Message ``i`` goes to worker ``i % n``, in rounds; replies in message order."""
        if self._local is not None:
            return [self._local(msg) for msg in messages]
        replies = []
        n = len(self._conns)
        for start in range(0, len(messages), n):
            batch = messages[start:start + n]
            for i, (conn, msg) in enumerate(zip(self._conns, batch, strict=False)):
                self._send(i, conn, msg)
            replies += [self._recv(i, conn) for i, (conn, _) in enumerate(zip(self._conns, batch, strict=False))]
        for status, payload in replies:
            if status == "user_error":
                raise payload
            if status != "ok":
                raise RuntimeError(f"sampling worker failed: {payload}")
        results = [payload for _, payload in replies]
        return results

    def _send(self, i: int, conn: Any, msg: Any) -> None:
        try:
            conn.send(msg)
        except OSError:  # BrokenPipeError, ConnectionResetError: the worker is gone
            raise self._died(i) from None

    def _recv(self, i: int, conn: Any) -> Any:  # every pipe is drained, so the next round starts clean
        try:
            return conn.recv()
        except (EOFError, OSError):
            raise self._died(i) from None

    def _died(self, i: int) -> RuntimeError:
        """A worker that exited under us: say how, not a bare EOFError (or a hang)."""
        proc = self._procs[i]
        proc.join(timeout=5)
        return RuntimeError(
            f"sampling worker {i} (pid {proc.pid}) exited with code {proc.exitcode}: its own error, if it printed "
            "one, is above (-9: killed, e.g. out of memory; a script that starts a Sampler, an evaluation or "
            "a study needs its code under `if __name__ == '__main__':`, as Python's multiprocessing asks)")

    def collect(self, actor: Actor, n_actions: int, seed: int, iteration: int = 0) -> list[Path]:
        """Whole paths, at least ``n_actions`` actions in all, in ``BATCH_SHARDS`` shards.

        The shards, not the processes, define the batch: any number of workers (or none)
        collects the same paths.
        """
        per = -(-n_actions // BATCH_SHARDS)
        max_paths = per  # a path has at least one action
        conds = None if self.conditions == [self.design] else \
            [(d, None if d == self.design else self._models[d]) for d in self.conditions]
        msgs = [("paths", actor, per, [path_seed(seed, iteration, w, k) for k in range(max_paths)], conds, w)
                for w in range(BATCH_SHARDS)]
        return [p for chunk in self._call(msgs) for p in chunk]

    def episodes(self, actor: Actor, seeds: list[int], design: Design | None = None,
                 config: EnvConfig | None = None, keep_arrays: bool = False) -> list[Path]:
        """One episode per seed, in seed order, shared round-robin over the workers."""
        chunks = [seeds[w::self.n_workers] for w in range(self.n_workers)]
        model = self.model_for(design) if design is not None and design != self.design else None
        msgs = [("episodes", actor, chunk, design, config, keep_arrays, model) for chunk in chunks]
        parts = self._call(msgs)
        out: list[Path | None] = [None] * len(seeds)
        for w, part in enumerate(parts):
            for j, p in enumerate(part):
                out[w + j * self.n_workers] = p
        return out  # type: ignore[return-value]

    def raw_throughput(self, paths: list[Path]) -> float:
        """Physics steps per second of bare mj_step replaying ``paths`` on all workers."""
        chunks = [[(p.seed, np.clip(p.actions, -1, 1)) for p in paths[w::self.n_workers]]
                  for w in range(self.n_workers)]
        res = self._call([("raw", chunk) for chunk in chunks])
        # workers run side by side: the slowest one sets the wall time, as for sampling
        return sum(n for n, _ in res) / max(t for _, t in res)

    def close(self) -> None:
        for conn in self._conns:
            try:
                conn.send(("close",))
            except (BrokenPipeError, OSError):
                pass
        for proc in self._procs:
            proc.join(timeout=5)
            if proc.is_alive():
                proc.kill()

    def __enter__(self) -> Sampler:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
