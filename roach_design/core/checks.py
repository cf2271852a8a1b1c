"""Typed checks of values read from TOML files: each names the field, the value and what is allowed.

TOML keeps types (``"false"`` is a string, ``true`` is not a number), so a check that
accepts only the intended type turns a silent misreading into a clear error.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Iterable
from typing import Any

from roach_design.core.errors import SpecError, UserError


def integer(where: str, v: Any, lo: int, hi: int, error: type[UserError] = SpecError) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise error(where, v, f"an integer from {lo} to {hi}")
    return v


def number(where: str, v: Any, lo: float, hi: float, low_open: bool = False,
           error: type[UserError] = SpecError) -> float:
    """A finite number (an integer is taken as one) within [lo, hi], or (lo, hi] if ``low_open``."""
    x = math.nan
    if not isinstance(v, bool) and isinstance(v, (int, float)):
        try:
            x = float(v)
        except OverflowError:  # an integer with hundreds of digits
            pass
    if not (math.isfinite(x) and (lo < x if low_open else lo <= x) and x <= hi):
        span = f"above {lo:g} and at most {hi:g}" if low_open else f"from {lo:g} to {hi:g}"
        raise error(where, v, f"a finite number {span}")
    return x


def text(where: str, v: Any, choices: tuple[str, ...] | None = None, error: type[UserError] = SpecError) -> str:
    if not isinstance(v, str) or (choices is not None and v not in choices):
        raise error(where, v, f"one of {', '.join(choices)}" if choices else "a string")
    return v


def boolean(where: str, v: Any, error: type[UserError] = SpecError) -> bool:
    if not isinstance(v, bool):
        raise error(where, v, "true or false (without quotes)")
    return v


def close_to(key: str, known: Iterable[str]) -> str:
    """A misspelt key's likely fix ("did you mean 'tether.length_m'? "), or nothing: the list of every
    allowed key that follows it is long, and a typo is the usual reason a key is unknown."""
    match = difflib.get_close_matches(key, list(known), n=1, cutoff=0.75)
    return f"did you mean {match[0]!r}? " if match else ""


def one_of(key: str, known: Iterable[str]) -> str:
    """What an unknown key may be instead, its likely fix first: "did you mean 'x'? one of a, b, x"."""
    known = list(known)
    return f"{close_to(key, known)}one of {', '.join(known)}"
