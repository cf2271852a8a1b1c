"""The ``roach-design`` command line."""

from __future__ import annotations

import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # before dm_control is imported: no screen here

import click  # noqa: E402

from roach_design.design import Design, DesignError  # noqa: E402


def _load_design(path: str | None) -> Design:
    return Design.load(path) if path else Design()


class _Group(click.Group):
    """Turns a bad design into one clear line and exit code 2, never a traceback."""

    def invoke(self, ctx: click.Context):  # type: ignore[override]
        try:
            return super().invoke(ctx)
        except DesignError as exc:
            click.echo(f"error: {exc}", err=True)
            sys.exit(2)


@click.group(cls=_Group)
@click.version_option(package_name="roach-design")
def main() -> None:
    """Design-space exploration for cooperating VelociRoACH millirobots."""


@main.command("export-mjcf")
@click.option("--design", "design_path", type=click.Path(dir_okay=False), help="design TOML (default: paper design)")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="output folder")
def export_mjcf(design_path: str | None, out_dir: str) -> None:
    """Write scene.xml, design.toml and build_sheet.md for hardware builders."""
    from roach_design.export import export_design

    design = _load_design(design_path)
    paths = export_design(design, Path(out_dir))
    for kind, p in paths.items():
        click.echo(f"{kind}: {p}")


@main.command("design")
@click.option("--design", "design_path", type=click.Path(dir_okay=False), help="design TOML to check")
def design_cmd(design_path: str | None) -> None:
    """Validate a design file and print it in full (defaults filled in)."""
    click.echo(_load_design(design_path).to_toml(), nl=False)


if __name__ == "__main__":
    main()
