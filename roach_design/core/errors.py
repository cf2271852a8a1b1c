"""User errors: bad input that the command line reports, one line a mistake, with exit code 2.

Every kind names what was wrong (a field, an option or a file), the value given and what
is allowed, so a user can fix the input without reading a traceback.
"""

from __future__ import annotations

import reprlib
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

_REPR = reprlib.Repr()  # keyword arguments only from Python 3.12
_REPR.maxstring, _REPR.maxother, _REPR.maxlong, _REPR.maxlist, _REPR.maxdict = 300, 300, 40, 8, 8


def short_repr(value: Any) -> str:
    """A value as the user wrote it, cut short: a 400-digit number or a blob stays one line."""
    return _REPR.repr(value)


class UserError(ValueError):
    """Input a user can fix; ``where`` is a field path, an option (``--seed``) or a file.

    ``more`` holds the file's other independent mistakes, so that one run lists them all
    instead of one per edit (``raise_all``); ``str()`` is one line each.
    """

    def __init__(self, where: str, value: Any, allowed: str, more: tuple[UserError, ...] = ()) -> None:
        self.path, self.value, self.allowed, self.more = where, value, allowed, tuple(more)
        super().__init__("\n".join([f"'{where}' = {short_repr(value)} is not allowed: {allowed}",
                                    *(str(e) for e in self.more)]))

    def __reduce__(self) -> tuple[Any, ...]:  # crosses process pipes with its kind and fields
        return type(self), (self.path, self.value, self.allowed, self.more)

    def errors(self) -> list[UserError]:
        """This mistake and the others found with it, each on its own."""
        return [type(self)(self.path, self.value, self.allowed), *self.more]

    def recast(self, kind: type[UserError], prefix: str = "") -> UserError:
        """The same mistakes as ``kind``, their paths under ``prefix`` (a design inside a spec)."""
        return combine([kind(prefix + e.path, e.value, e.allowed) for e in self.errors()])


def combine(errors: list[UserError]) -> UserError:
    """One error for several independent ones: the first's kind, path and value, the rest in ``more``."""
    flat = [e for err in errors for e in err.errors()]
    return type(flat[0])(flat[0].path, flat[0].value, flat[0].allowed, tuple(flat[1:]))


@contextmanager
def collected(errors: list[UserError], kind: type[UserError] | None = None, prefix: str = "") -> Iterator[None]:
    """A mistake raised inside goes to ``errors`` (as ``kind``, its paths under ``prefix``)
    instead of stopping the read, so a file's others are found too."""
    try:
        yield
    except UserError as exc:
        errors.append(exc if kind is None else exc.recast(kind, prefix))


def raise_all(errors: list[UserError]) -> None:
    """Raise every mistake found at once, if any."""
    if errors:
        raise combine(errors)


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
