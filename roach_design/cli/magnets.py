"""``magnets``: the force-gap curve of a design's magnet pair, from physics and from the scene."""

from __future__ import annotations

import json
from pathlib import Path

import click
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from mjcf_builder.magnet_check import magnet_report  # noqa: E402
from roach_design.cli.common import design_option, load_design, out_dir_option  # noqa: E402


@click.command("magnets")
@design_option()
@click.option("--json", "as_json", is_flag=True, help="print the curves as JSON")
@out_dir_option(required=False, help="folder for magnets.png/.json")
def magnets_cmd(design_path: str | None, as_json: bool, out_dir: str | None) -> None:
    """Pull of one magnet pair against the face gap: magnetostatics beside the simulated scene."""
    rep = magnet_report(load_design(design_path))
    if out_dir:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        (out / "magnets.json").write_text(json.dumps(rep, indent=1) + "\n")
        fig, ax = plt.subplots(figsize=(6, 4))
        gaps_mm = [g * 1000 for g in rep["gaps_m"]]
        ax.plot(gaps_mm, rep["magnetostatic_n"], "o-", label="magnetostatics (magpylib)" if rep["model"] == "physical"
                else "the paper's idealised pull")
        ax.plot(gaps_mm, rep["simulated_n"], "x--", label="simulated scene (MuJoCo)")
        ax.set_xlabel("face gap (mm)")
        ax.set_ylabel("pull of one pair (N)")
        ax.set_yscale("symlog", linthresh=0.01)
        m = rep["magnet"]
        ax.set_title(f"{m['shape']} {m['diameter_m'] * 1000:g} x {m['thickness_m'] * 1000:g} mm {m['grade']}, "
                     f"cover {m['cover_m'] * 1000:g} mm: break-away {rep['break_away_n']:.2f} N", fontsize=9)
        ax.legend()
        fig.tight_layout()
        fig.savefig(out / "magnets.png", dpi=110)
        plt.close(fig)
    if as_json:
        click.echo(json.dumps(rep))
        return
    click.echo(f"{rep['model']} magnets: contact {rep['contact_pull_n']:.3f} N, 2 mm {rep['pull_at_2mm_n']:.3f} N a "
               f"pair, break-away {rep['break_away_n']:.3f} N (two pairs)")
    if lost := rep["extra_gap_for_pull_loss_m"]:
        click.echo("extra face gap that loses " + ", ".join(
            f"{float(f):.0%} of the contact pull: {g * 1000:.2f} mm" for f, g in lost.items()))
    click.echo("  gap mm   magnetostatic N   simulated N")
    for g, a, b in zip(rep["gaps_m"], rep["magnetostatic_n"], rep["simulated_n"], strict=True):
        click.echo(f"  {g * 1000:6.1f}   {a:15.4f}   {b:11.4f}")
