"""The ``roach-design`` command line: the top layer, one module per command group.

Groups load lazily (``LazyGroup``), so ``roach-design design`` never imports torch or
optuna, while each group's module imports what it needs at its top. The top-level help
reads each command's one line from its docstring in the module's source, so listing the
commands imports none of them (5 s of torch, optuna and MuJoCo otherwise).
"""

from __future__ import annotations

import ast
import functools
import importlib
import importlib.util
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # before dm_control is imported: no screen here

import click  # noqa: E402

from roach_design.core.errors import UserError  # noqa: E402

COMMANDS = {  # name -> "module:attribute"
    "design": "roach_design.cli.design:design_cmd",
    "export-mjcf": "roach_design.cli.design:export_mjcf",
    "magnets": "roach_design.cli.magnets:magnets_cmd",
    "evaluate": "roach_design.cli.evaluate:evaluate_cmd",
    "render": "roach_design.cli.render:render_cmd",
    "train": "roach_design.cli.train:train",
    "study": "roach_design.cli.study:study",
    "bench": "roach_design.cli.bench:bench",
}


class LazyGroup(click.Group):
    """Imports a command's module only when that command runs (or help lists it).

    A user error (bad design, option, spec, checkpoint, study) becomes one line on
    stderr and exit code 2, never a traceback.
    """

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(COMMANDS)

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name not in COMMANDS:
            return None
        module, attr = COMMANDS[cmd_name].split(":")
        return getattr(importlib.import_module(module), attr)

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        """Click's listing, with each one-line help read from source instead of an import."""
        names = self.list_commands(ctx)
        limit = formatter.width - 6 - max(len(n) for n in names)  # click's own spacing
        with formatter.section("Commands"):
            formatter.write_dl([(name, short_help(name, limit)) for name in names])

    def invoke(self, ctx: click.Context):  # type: ignore[override]
        try:
            return super().invoke(ctx)
        except UserError as exc:
            for line in str(exc).splitlines():  # one line a mistake: a file's are all listed
                click.echo(f"error: {line}", err=True)
            sys.exit(2)


@functools.cache
def _docstrings(module: str) -> dict[str, str | None]:
    """The top-level functions' docstrings of a module, read from its source (parsed once)."""
    source = importlib.util.find_spec(module).origin
    tree = ast.parse(Path(source).read_text(encoding="utf-8"), source)
    return {n.name: ast.get_docstring(n) for n in tree.body if isinstance(n, ast.FunctionDef)}


def short_help(name: str, limit: int) -> str:
    """A command's one line as click would make it from its docstring, found without importing."""
    module, attr = COMMANDS[name].split(":")
    return click.Command(name, help=_docstrings(module)[attr]).get_short_help_str(limit)  # click's own shortening


@click.group(cls=LazyGroup)
@click.version_option(package_name="roach-design")
def main() -> None:
    """Design-space exploration for cooperating VelociRoACH millirobots."""


if __name__ == "__main__":
    main()
