"""``render``: one episode offscreen as MP4, GIF or PNG."""

from __future__ import annotations

import click

from roach_design.cli.common import (
    HORIZON,
    PIXELS,
    SEED,
    actor_options,
    check_writable_file,
    load_actor,
    load_design,
    obstacle_option,
)
from roach_design.evaluation.render import render_episode
from roach_design.sim.tasks import env_config_for


@click.command("render")
@actor_options
@click.option("--scenario", default="II", show_default=True, type=click.Choice(["full", "I", "II", "III"]))
@obstacle_option
@click.option("--horizon", type=HORIZON, default=None, help="seconds")
@click.option("--seed", default=0, show_default=True, type=SEED)
@click.option("--width", default=640, show_default=True, type=PIXELS)
@click.option("--height", default=360, show_default=True, type=PIXELS)
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False), help="FILE.mp4, .gif or .png")
def render_cmd(policy_dir, controller, design_path, scenario, obstacle, horizon, seed, width, height, out_path):
    """Render one episode offscreen (EGL or OSMesa), the camera following the pair."""
    check_writable_file("--out", out_path, (".mp4", ".gif", ".png"))
    design = load_design(design_path, obstacle)
    res = render_episode(design, load_actor(policy_dir, controller), env_config_for(scenario, horizon), seed,
                         out_path, width, height)
    click.echo(f"{res['path']}: {res['frames']} frames, outcome {res['outcome']}")
