"""``design`` and ``export-mjcf``: check a design file, export it for hardware builders."""

from __future__ import annotations

from pathlib import Path

import click

from mjcf_builder.export import export_design
from roach_design.cli.common import design_option, load_design, out_dir_option
from roach_design.core.errors import OptionError


@click.command("design")
@design_option(help="design TOML to check (none: the built-in default)")
def design_cmd(design_path: str | None) -> None:
    """Validate a design file and print it in full (defaults filled in)."""
    click.echo(load_design(design_path).to_toml(), nl=False)


@click.command("export-mjcf")
@design_option()
@out_dir_option()
def export_mjcf(design_path: str | None, out_dir: str) -> None:
    """Write scene.xml, design.toml and build_sheet.md for hardware builders."""
    design = load_design(design_path)
    if design_path is not None and (Path(out_dir) / "design.toml").resolve() == Path(design_path).resolve():
        raise OptionError("--out", out_dir, "a folder other than the one holding --design (its design.toml, "
                                            "comments and all, would be replaced by the exported one)")
    paths = export_design(design, Path(out_dir))
    for kind, p in paths.items():
        click.echo(f"{kind}: {p}")
