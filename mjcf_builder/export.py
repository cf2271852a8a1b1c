"""Export a design for hardware builders: standalone MJCF, the design file, a build sheet.

The build sheet reads its numbers back from the compiled model (masses, site positions,
spring stiffness, actuator limits), so it shows what was simulated, not what was asked.
"""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np

from mjcf_builder.drawing import draw_views
from mjcf_builder.magnet_check import PULL_LOSSES, gap_for_pull_loss
from mjcf_builder.physics import SHELL_FRICTION_SOURCE
from mjcf_builder.scene import FRONT, NAMES, Scene
from roach_design.core.design import Design
from roach_design.core.materials import GRADES, MAGNET_FACE_FRICTION_SOURCE


def export_design(design: Design, out_dir: str | Path, evidence: list[str] | None = None) -> dict[str, Path]:
    """``evidence``: Markdown lines on what the design was shown to do, from the layer that measured
    it (a study's confirmation); the sheet carries them under its title, so they travel with it."""
    out = Path(out_dir)
    scene = Scene(design)
    xml_path = scene.export(out)
    design_path = out / "design.toml"
    design.save(design_path)
    model = mujoco.MjModel.from_xml_path(str(xml_path))
    views = draw_views(design, model, out / "views.png")
    sheet_path = out / "build_sheet.md"
    sheet_path.write_text(with_evidence(build_sheet(design, model), evidence or []))
    return {"scene": xml_path, "design": design_path, "build_sheet": sheet_path, "views": views}


def _site_mm(model: mujoco.MjModel, name: str) -> str:
    p = model.site(name).pos * 1000
    return f"({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f})"


def _face_friction(model: mujoco.MjModel) -> float:
    """The magnet faces' own contact pair (both pairs carry the same value)."""
    face = model.geom(NAMES.magnet_geom(FRONT, "left")).id
    return float(model.pair_friction[list(model.pair_geom1).index(face), 0])


def _magnet_lines(design: Design, model: mujoco.MjModel) -> list[str]:
    """The magnet as a part to buy, and the pull the scene applies (read back from the file)."""
    mg = design.magnets
    gaps = np.array(model.numeric("magnet_gap_m").data)
    force = np.array(model.numeric("magnet_force_n").data)
    pull = {g: float(np.interp(g, gaps, force, right=0.0)) for g in (0.0, 0.002)}
    head = ["| quantity | value |", "| --- | --- |"]
    if mg.model == "paper":
        return head + [
            "| model | the paper's idealised connection (not a purchasable part) |",
            f"| pull and break-away force per pair | {pull[0.0]:.3f} N, constant up to "
            f"{mg.paper_range_m*1000:.1f} mm |",
        ]
    lost = {f: gap_for_pull_loss(design, f) for f in PULL_LOSSES}
    shape = (f"disc {mg.diameter_m*1000:g} mm diameter x {mg.thickness_m*1000:g} mm" if mg.shape == "disc"
             else f"block {mg.diameter_m*1000:g} x {mg.diameter_m*1000:g} x {mg.thickness_m*1000:g} mm")
    return head + [
        f"| magnet (4 in all, one per site below) | sintered NdFeB {mg.grade} (Br {GRADES[mg.grade]:.3f} T), {shape}, "
        "axially magnetised, nickel plated; north out on the front robot, south out on the back robot |",
        "| switch | electro-permanent: an AlNiCo 5 slug of the same size beside it in a coil; a current pulse "
        "flips it to cancel (off) or add to (on) the NdFeB's field; no current while holding |",
        f"| non-magnetic face plate over each magnet | {mg.cover_m*1000:.2f} mm |",
        f"| pull of one pair, plates touching | {pull[0.0]:.3f} N |",
        f"| pull of one pair, plates 2 mm apart | {pull[0.002]:.3f} N |",
        f"| break-away force, both pairs | {2 * pull[0.0]:.3f} N |",
        "| extra gap between the plates (thicker plates, a face set back) that loses "
        + " / ".join(f"{f:.0%}" for f in PULL_LOSSES) + " of the contact pull | "
        + " / ".join(f"{lost[f]*1000:.2f} mm" for f in PULL_LOSSES)
        + " (by magnetostatics, magpylib; the climbs depend on the pull: README, \"Arena and contacts\") |",
        f"| friction, face plate on face plate | {_face_friction(model):.2f} "
        f"(as simulated; {MAGNET_FACE_FRICTION_SOURCE}) |",
        f"| mass of one switchable magnet (NdFeB + AlNiCo + {mg.holder_mass_kg*1000:.1f} g holder) | "
        f"{mg.magnet_mass_kg*1000:.2f} g; the robot's {design.robot.mass_kg*1000:.1f} g does not include it |",
    ]


EVIDENCE_AT = "## Robot"  # the evidence goes under the title paragraph, before the first table


def with_evidence(sheet: str, evidence: list[str]) -> str:
    """A build sheet's text with ``evidence`` (Markdown lines) under its title paragraph."""
    if not evidence:
        return sheet
    head, sep, rest = sheet.partition(EVIDENCE_AT)
    return head + "\n".join(evidence) + "\n\n" + sep + rest


def add_evidence(sheet_path: str | Path, evidence: list[str]) -> None:
    """The same into a sheet already written (a trial's, whose evidence comes after its build)."""
    path = Path(sheet_path)
    path.write_text(with_evidence(path.read_text(), evidence))


def build_sheet(design: Design, model: mujoco.MjModel) -> str:
    r, a = design.robot, design.arena
    front_mass = model.body_subtreemass[model.body(NAMES.chassis(FRONT)).id] * 1000
    slide = model.joint(NAMES.leg_slide(FRONT, "left", "front"))
    k_leg = float(model.jnt_stiffness[slide.id])
    c_leg = float(model.dof_damping[model.jnt_dofadr[slide.id]])
    k_rel = k_leg * r.leg_length_m / (r.mass_kg * 9.81)
    motor = model.actuator(NAMES.motor(FRONT, "left"))
    torque = float(motor.forcerange[1])
    speed = float(motor.ctrlrange[1])
    teth = model.actuator(NAMES.tether_actuator)
    rope = model.tendon(NAMES.tether_tendon)
    lines = [
        "# Build sheet",
        "",
        f"Design hash `{design.digest()}`. Positions are in each robot's body frame: x forward,",
        "y left, z up, origin on the hip (crank) axis at mid-length. Values are read from the",
        "compiled MuJoCo model, unless a row names another source.",
        "",
        EVIDENCE_AT + " (both robots identical)",
        "",
        "| quantity | value |",
        "| --- | --- |",
        f"| mass with its two magnets | {front_mass:.1f} g ({r.mass_kg*1000:.1f} g robot + magnets) |",
        f"| shell (length x width x height, foot to top) | {r.body_length_m*1000:.0f} x {r.body_width_m*1000:.0f}"
        f" x {r.body_height_m*1000:.0f} mm |",
        f"| C-leg hip-to-foot length L0 | {r.leg_length_m*1000:.1f} mm |",
        f"| relative individual leg stiffness k_rel | {k_rel:.2f} (k_leg L0 / (m g)) |",
        f"| stiffness of one leg k_leg | {k_leg:.1f} N/m |",
        f"| leg damping | {c_leg:.3f} N s/m |",
        f"| motor stall torque at the crank (per side) | {torque:.4f} N m |",
        f"| motor no-load crank speed | {speed:.1f} rad/s ({speed/(2*math.pi):.1f} Hz stride) |",
        f"| friction of the shell's surface, against the other robot's shell and legs | "
        f"{float(model.geom(NAMES.shell(FRONT)).friction[0]):.2f} (as simulated; {SHELL_FRICTION_SOURCE}; the climbs "
        "depend on it: README, \"Arena and contacts\") |",
        "",
        "## Magnets (two pairs)",
        "",
        *_magnet_lines(design, model),
        f"| front robot, rear face, left magnet | {_site_mm(model, 'front/magnet_rear_left')} mm |",
        f"| front robot, rear face, right magnet | {_site_mm(model, 'front/magnet_rear_right')} mm |",
        f"| back robot, front face, left magnet | {_site_mm(model, 'back/magnet_front_left')} mm |",
        f"| back robot, front face, right magnet | {_site_mm(model, 'back/magnet_front_right')} mm |",
        "",
        "## Tether",
        "",
        "Line: a braided line (e.g. 0.2 mm UHMWPE fishing line: stretch is negligible at these "
        "forces) between the anchor points below, wound by the winch on the back robot.",
        "",
        "| quantity | value |",
        "| --- | --- |",
        f"| anchor on the front robot | {_site_mm(model, 'front/tether_anchor')} mm |",
        f"| anchor on the back robot | {_site_mm(model, 'back/tether_anchor')} mm |",
        f"| maximum winch tension | {float(teth.gainprm[0]):.3f} N |",
        f"| rope length | {float(rope._range[1])*1000:.0f} mm |",
        "",
        "Where every part sits on the robot: `views.png` (top and side views, mm).",
        "",
        "## Arena",
        "",
        "| quantity | value |",
        "| --- | --- |",
        f"| obstacle | {a.obstacle} |",
        f"| step height | {a.step_height_m*1000:.0f} mm |" if a.obstacle == "step" else
        f"| slope | {a.slope_angle_deg:.0f} deg, {a.slope_height_m*1000:.0f} mm tall |" if a.obstacle == "slope" else
        "| obstacle size | none |",
        f"| obstacle distance from the front robot's start | {a.obstacle_distance_m*1000:.0f} mm |",
        f"| floor and obstacle friction | {a.friction:.2f} |",
        f"| channel width (glass walls) | {a.channel_width_m*1000:.0f} mm |" if a.walls else "| channel | none |",
        f"| glass wall friction | {a.wall_friction:.2f} |" if a.walls else "",
        "",
    ]
    return "\n".join(line for line in lines if line is not None) + "\n"
