"""Checkpoints as plain files: ``weights.npz`` (arrays only) and ``checkpoint.json``.

No pickled code objects: ``np.load(..., allow_pickle=False)`` and ``json.loads`` read
everything back, so a checkpoint from an untrusted source cannot run code.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from policies.networks import PolicySnapshot
from policies.trpo import TRPO, TRPOConfig
from roach_design.core.design import relative_note
from roach_design.core.errors import CheckpointError
from roach_design.core.machine import machine
from roach_design.sim.env import ACT_DIM
from roach_design.sim.obs import DESIGN, LEGACY_OBS_DIM, OBS_DIM

WEIGHTS, META = "weights.npz", "checkpoint.json"
FORMAT = "roach-design-trpo/1"


def robot_trpo(config: TRPOConfig | None = None) -> TRPO:
    """A trainer for the robots' observation (its design block arrives scaled, never normalised)."""
    return TRPO(OBS_DIM, ACT_DIM, config, prescaled=DESIGN)


def _module_arrays(prefix: str, module: torch.nn.Module) -> dict[str, np.ndarray]:
    return {f"{prefix}.{k}": v.detach().cpu().numpy() for k, v in module.state_dict().items()}


def _to_arrays(algo: TRPO) -> dict[str, np.ndarray]:
    return {**_module_arrays("policy", algo.policy), **_module_arrays("value", algo.value),
            **_adam_arrays(algo.value_opt),
            "norm.mean": algo.norm.mean, "norm.var": algo.norm.var, "norm.count": np.array(algo.norm.count)}


def _from_arrays(algo: TRPO, arrays: dict[str, np.ndarray]) -> None:
    for prefix, module in (("policy", algo.policy), ("value", algo.value)):
        module.load_state_dict({k[len(prefix) + 1:]: torch.as_tensor(v) for k, v in arrays.items()
                                if k.startswith(prefix + ".")})
    adam: dict[int, dict[str, torch.Tensor]] = {}
    for k, v in arrays.items():
        if k.startswith("adam."):
            _, i, name = k.split(".", 2)
            adam.setdefault(int(i), {})[name] = torch.as_tensor(v)
    if adam:
        state = algo.value_opt.state_dict()
        state["state"] = adam
        algo.value_opt.load_state_dict(state)
    algo.norm.load_state_dict({"mean": arrays["norm.mean"], "var": arrays["norm.var"],
                               "count": arrays["norm.count"]})


def _adam_arrays(opt: torch.optim.Optimizer) -> dict[str, np.ndarray]:
    out = {}
    for i, state in opt.state_dict()["state"].items():
        for k, v in state.items():
            out[f"adam.{i}.{k}"] = v.detach().cpu().numpy() if torch.is_tensor(v) else np.asarray(v)
    return out


def trained_on() -> dict[str, Any]:
    """Where the weights were made: torch's float kernels (MKL) and its thread count change
    an update's rounding, so a run is bit-exact again only on the same machine class with the
    same threads (README "Reproducing a number")."""
    return {**machine(), "torch": torch.__version__, "torch_threads": torch.get_num_threads(),
            "torch_cpu_capability": torch.backends.cpu.get_cpu_capability()}


def save(algo: TRPO, directory: str | Path, meta: dict[str, Any] | None = None) -> Path:
    """Each file is written whole or not at all; a kill between the two replacements leaves new
    weights beside the old metadata, which ``load`` refuses by the weights' digest kept in it."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    np.savez(buf, **_to_arrays(algo))
    tmp = d / (WEIGHTS + ".tmp.npz")
    tmp.write_bytes(buf.getvalue())
    # what the weights are (format, sizes, iteration, config) always comes from the trainer
    info = {**(meta or {}), "format": FORMAT, "obs_dim": algo.policy.obs_dim, "act_dim": algo.policy.act_dim,
            "iteration": algo.iteration, "trpo": algo.config.to_dict(), "norm_frozen": algo.norm_frozen,
            "critic_trained": algo.critic_trained, "machine": trained_on(),
            "weights_sha256": _sha256(buf.getvalue())}
    tmp_meta = d / (META + ".tmp")
    tmp_meta.write_text(json.dumps(info, indent=2) + "\n")
    os.replace(tmp, d / WEIGHTS)
    os.replace(tmp_meta, d / META)
    return d


def read_meta(directory: str | Path, option: str = "--policy") -> dict[str, Any]:
    """The checkpoint's metadata, with its format and sizes checked; a clear error otherwise."""
    d = Path(directory)
    if not (d / META).is_file() or not (d / WEIGHTS).is_file():
        where = relative_note(d) if not d.exists() else ""
        raise CheckpointError(option, str(d), f"a checkpoint folder holding {META} and {WEIGHTS}{where}")
    try:
        meta = json.loads((d / META).read_bytes().decode("utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CheckpointError(option, str(d / META), f"a readable JSON file ({type(exc).__name__}: {exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        found = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
        raise CheckpointError(option, str(d), f"a checkpoint of format {FORMAT} (found {found!r})")
    for key in ("obs_dim", "act_dim", "iteration"):
        v = meta.get(key)
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise CheckpointError(option, str(d / META), f"a non-negative integer '{key}' (found {v!r})")
    if not isinstance(meta.get("trpo"), dict):
        raise CheckpointError(option, str(d / META), "a 'trpo' table of the trainer's settings")
    return meta


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def weights_digest(directory: str | Path) -> str:
    """A checkpoint's weights by content: a base replaced in place is another base."""
    return _sha256((Path(directory) / WEIGHTS).read_bytes())


def _arrays(d: Path, option: str) -> tuple[dict[str, np.ndarray], str]:
    """The weights archive's arrays and its sha256, from one read of the file."""
    try:
        data = (d / WEIGHTS).read_bytes()
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            return {k: z[k] for k in z.files}, _sha256(data)
    except Exception as exc:  # zero bytes (EOFError), truncated (BadZipFile), garbage, pickled objects
        raise CheckpointError(option, str(d / WEIGHTS), f"a complete weights archive ({_unreadable(exc)})") from None


def _unreadable(exc: Exception) -> str:
    """Why an archive did not load, in our words: numpy's own message on pickled data tells the
    reader to load it unsafely, which no option here does (no pickled code is ever run)."""
    if "pickle" in str(exc):
        return "it holds pickled Python objects or is not an .npz file, and pickles are never loaded"
    return f"{type(exc).__name__}: {exc or 'empty file'}"


def widened(algo: TRPO) -> TRPO:
    """A policy from before the design block, given zero weights on it: the same function,
    now able to learn from the design (the base curriculum's design stage starts so).

    The first layers of policy and critic (and the critic's Adam moments) gain zero
    columns; the normaliser gains mean 0, variance 1 (the block arrives scaled).
    """
    old, new = algo.policy.obs_dim, OBS_DIM
    if (old, algo.policy.act_dim) != (LEGACY_OBS_DIM, ACT_DIM):
        return algo
    arrays = _to_arrays(algo)
    for k, v in list(arrays.items()):
        first = k in ("policy.mean_net.0.weight", "value.net.0.weight") or k.startswith("adam.")
        if first and v.ndim == 2 and v.shape[1] == old:
            arrays[k] = np.concatenate([v, np.zeros((v.shape[0], new - old), v.dtype)], axis=1)
    for k, fill in (("norm.mean", 0.0), ("norm.var", 1.0)):
        arrays[k] = np.concatenate([arrays[k], np.full(new - old, fill, arrays[k].dtype)])
    out = robot_trpo(algo.config)
    _from_arrays(out, arrays)
    out.iteration, out.norm_frozen, out.critic_trained = algo.iteration, algo.norm_frozen, algo.critic_trained
    return out


def load(directory: str | Path, config: TRPOConfig | None = None, option: str = "--policy",
         dims: tuple[int, int] | None = (OBS_DIM, ACT_DIM)) -> tuple[TRPO, dict[str, Any]]:
    """Rebuild the trainer (policy, value, Adam state, normaliser) from a checkpoint.

    ``dims`` is the (observations, actions) the caller will feed it: the robots' by default,
    ``None`` for any (tests on small tasks). A robot checkpoint from before the design block
    (29 inputs) loads as it is and reads the leading 29 entries of today's observation.
    """
    d = Path(directory)
    meta = read_meta(d, option)
    legacy = dims is not None and tuple(dims) == (OBS_DIM, ACT_DIM) and \
        (meta["obs_dim"], meta["act_dim"]) == (LEGACY_OBS_DIM, ACT_DIM)
    if dims is not None and not legacy and (meta["obs_dim"], meta["act_dim"]) != tuple(dims):
        raise CheckpointError(option, str(d), f"a policy for {dims[0]} observations and {dims[1]} actions "
                                              f"(this one has {meta['obs_dim']} and {meta['act_dim']})")
    try:  # settings written by an older version take today's defaults for fields they lack
        known = set(TRPOConfig.__dataclass_fields__)
        cfg = config or TRPOConfig(**{k: v for k, v in meta["trpo"].items() if k in known})
    except (TypeError, ValueError) as exc:
        raise CheckpointError(option, str(d / META), f"the trainer settings of this version ({exc})") from None
    robot = (meta["obs_dim"], meta["act_dim"]) == (OBS_DIM, ACT_DIM)
    algo = robot_trpo(cfg) if robot else TRPO(meta["obs_dim"], meta["act_dim"], cfg)
    arrays, digest = _arrays(d, option)
    if bad := [k for k, v in arrays.items() if v.dtype.kind in "fc" and not np.isfinite(v).all()]:
        # a diverged run's weights: every action would be NaN and the simulation would stop at once
        raise CheckpointError(option, str(d / WEIGHTS), f"finite weights ({', '.join(bad[:3])}"
                                                        f"{' and more' if len(bad) > 3 else ''} hold NaN or inf)")
    try:
        _from_arrays(algo, arrays)
    except (KeyError, RuntimeError, ValueError) as exc:  # missing arrays, wrong shapes
        raise CheckpointError(option, str(d / WEIGHTS),
                              f"weights that match {META} ({type(exc).__name__}: {str(exc)[:200]})") from None
    want = meta.get("weights_sha256")  # checkpoints written before it was kept have none
    if want is not None and digest != want:
        raise CheckpointError(option, str(d / WEIGHTS), f"the weights its {META} was written with (their sha256 "
                                                        "differs: a save stopped between its two files, or one "
                                                        "file was replaced by hand)")
    algo.iteration = int(meta["iteration"])
    algo.norm_frozen = bool(meta.get("norm_frozen", False))
    algo.critic_trained = bool(meta.get("critic_trained", False))
    return algo, meta


def check(directory: str | Path, option: str = "--policy") -> dict[str, Any]:
    """Load everything once, so that a broken checkpoint is refused before any work starts."""
    return load(directory, option=option)[1]


def load_actor(directory: str | Path, deterministic: bool = True, option: str = "--policy") -> PolicySnapshot:
    """The deterministic policy of a checkpoint, checked against the environment's sizes."""
    algo, _ = load(directory, option=option)
    return algo.actor(deterministic=deterministic)
