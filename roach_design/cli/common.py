"""Options, option types and loaders shared by several command groups.

Every option is checked when it is parsed, before any work starts: counts and seeds
against the bounds in ``roach_design.core.limits``, numbers for being finite, and
output folders for being writable (a result is never computed and then lost).
"""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path
from typing import Any

import click

from policies.finetune_task import FineTuneTask
from roach_design.core.design import Design
from roach_design.core.errors import OptionError
from roach_design.core.limits import (
    MAX_BATCH_ACTIONS,
    MAX_EPISODES,
    MAX_HORIZON_S,
    MAX_ITERATIONS,
    MAX_SEED,
    MAX_TRIALS,
    MAX_WORKERS,
)
from roach_design.core.task import apply_obstacle
from roach_design.sim.scripted import ScriptedClimber


class Finite(click.ParamType):
    """A finite float in [lo, hi] (or (lo, hi]); ``nan`` and ``inf`` are refused."""

    name = "number"

    def __init__(self, lo: float, hi: float, low_open: bool = False) -> None:
        self.lo, self.hi, self.low_open = lo, hi, low_open

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> float:
        try:
            x = float(value)
        except (TypeError, ValueError):
            self.fail(f"{value!r} is not a number", param, ctx)
        inside = (self.lo < x if self.low_open else self.lo <= x) and x <= self.hi
        if not (math.isfinite(x) and inside):
            span = f"above {self.lo:g} and at most {self.hi:g}" if self.low_open else f"from {self.lo:g} to {self.hi:g}"
            self.fail(f"{value!r} is not allowed: a finite number {span}", param, ctx)
        return x


SEED = click.IntRange(0, MAX_SEED)
EPISODES = click.IntRange(1, MAX_EPISODES)
WORKERS = click.IntRange(0, MAX_WORKERS)  # sampling processes; 0 samples in the calling process
TRIAL_WORKERS = click.IntRange(1, MAX_WORKERS)
BATCH = click.IntRange(1, MAX_BATCH_ACTIONS)
ITERATIONS = click.IntRange(0, MAX_ITERATIONS)
TRIALS = click.IntRange(1, MAX_TRIALS)
HORIZON = Finite(0.0, MAX_HORIZON_S, low_open=True)
SECONDS = Finite(0.0, 1e8, low_open=True)
PORT = click.IntRange(1, 65535)
PIXELS = click.IntRange(16, 4096)
MAX_KL = Finite(0.0, 1.0, low_open=True)  # TRPO's trust region (mean KL per update)


def given(ctx: click.Context, name: str) -> bool:
    """Whether the user gave parameter ``name`` (not its default): where a file's value or a
    resumed run's would otherwise stand, only a given option may override or contradict it."""
    return ctx.get_parameter_source(name) is not click.core.ParameterSource.DEFAULT


def option_name(ctx: click.Context, name: str) -> str:
    """The option a parameter is spelt as on the command line (batch_actions: --batch)."""
    return next(p.opts[0] for p in ctx.command.params if p.name == name)


def check_writable_dir(option: str, path: str | Path) -> Path:
    """Raise an ``OptionError`` now if the folder could not be made or written later.

    Probes the nearest existing folder with a temporary file and creates nothing, so a
    command refused for another reason leaves no empty folder behind.
    """
    if not str(path).strip():  # Path("") is the current folder: an empty --out would write there unasked
        raise OptionError(option, str(path), "a folder path (not empty)")
    p = Path(path)
    anc = next(a for a in (p, *p.parents) if a.exists() or a == a.parent)
    if not anc.is_dir():
        raise OptionError(option, str(path), f"a folder path ({anc} is a file)")
    try:
        with tempfile.NamedTemporaryFile(dir=anc, prefix=".write-check-"):
            pass
    except OSError as exc:
        raise OptionError(option, str(path), f"a folder this user can write ({anc}: {exc.strerror or exc})") from None
    return p


def check_writable_file(option: str, path: str | Path, suffixes: tuple[str, ...]) -> Path:
    if str(path).endswith(("/", "\\")):  # "x.png/" names a folder, though its suffix reads as a file's
        raise OptionError(option, str(path), "a file path (this names a folder)")
    p = Path(path)
    if p.suffix.lower() not in suffixes:
        raise OptionError(option, str(path), f"a file ending in {', '.join(suffixes)}")
    if p.is_dir():
        raise OptionError(option, str(path), "a file path (this is a folder)")
    check_writable_dir(option, p.parent)
    if p.exists() and not os.access(p, os.W_OK):
        raise OptionError(option, str(path), "a file this user can write")
    return p


def out_dir_callback(ctx: click.Context, param: click.Parameter, value: str | None) -> str | None:
    """``--out`` folders are checked as the option is parsed, before any episode runs."""
    if value is not None:
        check_writable_dir(param.opts[0], value)
    return value


def out_dir_option(required: bool = True, help: str = "output folder") -> Any:
    return click.option("--out", "out_dir", required=required, default=None, type=click.Path(file_okay=False),
                        callback=out_dir_callback, help=help)


def finetune_max_kl_option(f: Any) -> Any:
    """``--max-kl`` of a per-design fine-tune, defaulting to a trial's (``FineTuneTask.max_kl``)."""
    return click.option("--max-kl", default=FineTuneTask.max_kl, show_default=True, type=MAX_KL,
                        help="trust region of each fine-tune step (mean KL)")(f)


def design_option(help: str = "design TOML (none: the built-in default, which `roach-design design` prints)") -> Any:
    return click.option("--design", "design_path", type=click.Path(dir_okay=False), help=help)


def load_design(path: str | None, obstacle: str | None = None) -> Design:
    """The design file's design (none: ``Design()``), on ``obstacle`` if one is given (``--obstacle``)."""
    return apply_obstacle(Design.load(path) if path else Design(), obstacle)


obstacle_option = click.option("--obstacle", default=None,
                               help="step:0.05 (m) or slope:30 (deg) or flat; default: the design's")


def load_actor(policy_dir: str | None, controller: str | None) -> Any:
    """The policy of a checkpoint folder or a built-in controller (exactly one of them)."""
    if (policy_dir is None) == (controller is None):
        raise click.UsageError("give exactly one of --policy DIR or --controller scripted")
    if controller is not None:
        if controller != "scripted":
            raise OptionError("--controller", controller, "scripted")
        return ScriptedClimber()
    from policies.checkpoint import load_actor as load_policy  # lazy: torch only when a policy is loaded

    return load_policy(policy_dir)


def actor_options(f: Any) -> Any:
    for opt in reversed([
        click.option("--policy", "policy_dir", type=click.Path(), help="checkpoint folder of a trained policy"),
        click.option("--controller", type=str, help="a built-in controller: scripted"),
        design_option(),
    ]):
        f = opt(f)
    return f
