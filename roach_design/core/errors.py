"""User errors: bad input that the command line reports in one line with exit code 2.

Every kind names what was wrong (a field, an option or a file), the value given and what
is allowed, so a user can fix the input without reading a traceback.
"""

from __future__ import annotations

import reprlib
from typing import Any

_REPR = reprlib.Repr()  # keyword arguments only from Python 3.12
_REPR.maxstring, _REPR.maxother, _REPR.maxlong, _REPR.maxlist, _REPR.maxdict = 300, 300, 40, 8, 8


def short_repr(value: Any) -> str:
    """A value as the user wrote it, cut short: a 400-digit number or a blob stays one line."""
    return _REPR.repr(value)


class UserError(ValueError):
    """Input a user can fix; ``where`` is a field path, an option (``--seed``) or a file."""

    def __init__(self, where: str, value: Any, allowed: str) -> None:
        self.path, self.value, self.allowed = where, value, allowed
        super().__init__(f"'{where}' = {short_repr(value)} is not allowed: {allowed}")

    def __reduce__(self) -> tuple[Any, ...]:  # crosses process pipes with its kind and fields
        return type(self), (self.path, self.value, self.allowed)


class DesignError(UserError):
    """A design value outside what is physically or geometrically allowed."""


class OptionError(UserError):
    """A command-line option or task setting (scenario, horizon, episodes, seed)."""


class SpecError(UserError):
    """A study spec or curriculum file."""


class CheckpointError(UserError):
    """A policy checkpoint folder that is missing, of another format or for another task."""


class StudyError(UserError):
    """A study name or storage that does not exist or cannot be reached."""
