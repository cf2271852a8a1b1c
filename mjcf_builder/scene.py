"""The two-robot scene: arena + two VelociRoACH parts + magnets + tether, from one Design.

Connections follow dm_control composer style: magnets are small parts attached at the
robots' magnet sites, the tether is a spatial tendon between the robots' anchor sites,
and everything is found again by name (``Scene.names``), never by index.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
from dm_control import mjcf

from mjcf_builder.arena import Arena
from mjcf_builder.magnetics import MagnetSpec, cached_force_curve
from mjcf_builder.physics import CONTACT_SOLIMP, CONTACT_SOLREF
from mjcf_builder.robot import VelociRoACH
from roach_design.core.design import Design, MagnetDesign
from roach_design.core.materials import MAGNET_FACE_FRICTION
from roach_design.core.task import PAPER_BACK_START_XY_M

FRONT, BACK = "front", "back"
MAGNET_SIDES = ("left", "right")  # magnet 1 is the left pair, magnet 2 the right pair


# Face gaps where the force curve is sampled; linear in between, zero beyond the last.
# 0 to 20 mm hold the points where tests compare the simulation with magnetostatics.
CURVE_GAPS_M = (0.0, 0.0005, 0.001, 0.0015, 0.002, 0.003, 0.004, 0.005, 0.007, 0.010, 0.014, 0.020, 0.030)
HOLDER_DEPTH_M = 0.012  # the collision face's depth: magnet plus holder behind it
PAPER_EDGE_M = 0.0005  # the paper's constant pull falls to zero over this much beyond its range


def magnet_spec(mg: MagnetDesign) -> MagnetSpec:
    """The bare magnet of a physical design, as magnetostatics sees it (no plate, no switch)."""
    return MagnetSpec(mg.shape, mg.diameter_m, mg.thickness_m, mg.grade)


def magnet_curve(mg: MagnetDesign) -> tuple[np.ndarray, np.ndarray]:
    """(face gaps, pull of one pair) that the scene applies; the last point pulls nothing."""
    if mg.model == "paper":
        gaps = np.array([0.0, mg.paper_range_m, mg.paper_range_m + PAPER_EDGE_M])
        return gaps, np.array([mg.paper_pull_force_n, mg.paper_pull_force_n, 0.0])
    spec = magnet_spec(mg)
    # the plates keep the magnets themselves 2 x cover apart when the plates touch
    force = np.array(cached_force_curve(spec, tuple(g + 2 * mg.cover_m for g in CURVE_GAPS_M)), dtype=float)
    # cut at 30 mm: 0.08% of the contact pull is dropped for the default 10 x 2 mm disc,
    # 0.2% for 12 x 3 mm, 1.5% for the largest allowed (20 x 10 mm)
    force[-1] = 0.0
    return np.array(CURVE_GAPS_M), force


def _ramps(gaps: np.ndarray, force: np.ndarray, offset_m: float) -> list[tuple[float, float, float]]:
    """The curve as a sum of clamped linear ramps, one tendon actuator each: (p0, p1, force limit).

    A ramp pulls its share ``force[i] - force[i+1]`` at centre distances up to
    ``offset + gaps[i]`` and nothing beyond ``offset + gaps[i+1]``; added up they give the
    piecewise-linear curve exactly. MuJoCo computes them natively (affine gain in the
    actuator length, force limited), so plain MuJoCo needs no callback.
    """
    out = []
    for i in range(len(gaps) - 1):
        drop = float(force[i] - force[i + 1])
        if drop <= 0.0:
            continue
        a, b = offset_m + gaps[i], offset_m + gaps[i + 1]
        slope = drop / (b - a)
        out.append((-slope * b, slope, drop))  # p0 + p1 L: -drop at L = a, 0 at L = b
    return out


def _magnet_part(name: str, mg: MagnetDesign, facing: float, rgba: tuple[float, float, float, float]
                 ) -> mjcf.RootElement:
    """One magnet in its holder: the mass, a flat collision face and, for a disc, its look.

    The collision box has the magnet's face area (box-box contacts give several points, so
    the pair holds shear by friction as a real pair does) and reaches HOLDER_DEPTH_M back
    from the face into the holder, so two magnets snapping together at a metre per second
    cannot pass through each other within one physics step.
    """
    part = mjcf.RootElement(model=name)
    body = part.worldbody.add("body", name="magnet")
    t, d, c = mg.thickness_m, mg.diameter_m, mg.cover_m
    side = d * math.sqrt(math.pi) / 2 if mg.shape == "disc" else d
    mass = mg.magnet_mass_kg
    if mass > 0:
        if mg.shape == "disc":
            r2 = d * d / 4
            inertia = [mass * r2 / 2, mass * (3 * r2 + t * t) / 12, mass * (3 * r2 + t * t) / 12]
        else:
            inertia = [mass * d * d / 6, mass * (d * d + t * t) / 12, mass * (d * d + t * t) / 12]
        body.add("inertial", pos=[0, 0, 0], mass=mass, diaginertia=inertia)
    depth = max(t + c, HOLDER_DEPTH_M)
    # facing: +1 if the face looks along +x (back robot's front face), -1 for the rear face;
    # the collision face is the cover plate's surface, c in front of the magnet
    body.add("geom", name="magnet", type="box", size=[depth / 2, side / 2, side / 2],
             pos=[facing * (t / 2 + c - depth / 2), 0, 0],
             mass=0.0, contype=0, conaffinity=0, group=3, rgba=[*rgba[:3], 0.0 if mg.shape == "disc" else 1.0])
    if mg.shape == "disc":
        body.add("geom", name="look", type="cylinder", size=[d / 2, t / 2], euler=[0, math.pi / 2, 0], mass=0.0,
                 contype=0, conaffinity=0, rgba=rgba)
    body.add("site", name="centre", pos=[0, 0, 0], size=[0.0005])
    return part


@dataclass(frozen=True)
class SceneNames:
    """Fully qualified MJCF names of the parts users and the environment address."""

    robots: tuple[str, str] = (FRONT, BACK)

    def chassis(self, robot: str) -> str:
        return f"{robot}/chassis"

    def freejoint(self, robot: str) -> str:
        return f"{robot}/"

    def motor(self, robot: str, side: str) -> str:
        return f"{robot}/motor_{side}"

    def hip(self, robot: str, side: str, pos: str) -> str:
        return f"{robot}/hip_{side}_{pos}"

    def leg_slide(self, robot: str, side: str, pos: str) -> str:
        return f"{robot}/leg_{side}_{pos}"

    def site(self, robot: str, name: str) -> str:
        return f"{robot}/{name}"

    def magnet_ramp(self, side: str, ramp: int) -> str:
        """The ramp actuators of a pair are numbered from 0 (as many as the curve needs)."""
        return f"magnet_{side}_{ramp}"

    def magnet_tendon(self, side: str) -> str:
        return f"magnet_{side}"

    def shell(self, robot: str) -> str:
        return f"{robot}/shell"

    def magnet_geom(self, robot: str, side: str) -> str:
        return f"{robot}/magnet_{side}/magnet"

    tether_tendon: str = "tether"
    tether_actuator: str = "tether"


NAMES = SceneNames()


class Scene:
    """Builds the whole MJCF model once for a design."""

    def __init__(self, design: Design) -> None:
        self.design = design
        self.arena = Arena(design.arena)
        root = self.mjcf_model = self.arena.mjcf_model
        r, mg, t = design.robot, design.magnets, design.tether
        self.robots = {
            FRONT: VelociRoACH(r, FRONT, tether_anchor_xz=(t.front_anchor_x_m, t.front_anchor_z_m), magnets=mg,
                               rgba=(0.95, 0.8, 0.15, 1)),
            BACK: VelociRoACH(r, BACK, tether_anchor_xz=(t.back_anchor_x_m, t.back_anchor_z_m), magnets=mg,
                              rgba=(0.3, 0.75, 0.3, 1)),
        }
        z0 = r.leg_length_m + 0.002
        starts = {FRONT: (0.0, 0.0, z0), BACK: (*PAPER_BACK_START_XY_M, z0)}
        self.frames = {}
        for key, robot in self.robots.items():
            frame = root.worldbody.attach(robot.mjcf_model)
            frame.pos = list(starts[key])
            frame.add("freejoint")
            self.frames[key] = frame

        # Magnets: north poles (red) on the front robot's rear face, south poles (blue) on the
        # back robot's front face. Their faces touch through an explicit contact pair (the
        # stated face friction); the pull is a spatial tendon between the two magnet centres
        # with the force-gap curve as a sum of ramp actuators (``_ramps``), all switched
        # together (control 1: on, 0: off). The curve also travels in the file as custom
        # numeric data, so a user of plain MuJoCo can read what the actuators encode.
        gaps, force = magnet_curve(mg)
        root.custom.add("numeric", name="magnet_gap_m", data=[float(g) for g in gaps])
        root.custom.add("numeric", name="magnet_force_n", data=[float(f) for f in force])
        root.custom.add("numeric", name="magnet_axial_offset_m", data=[mg.thickness_m + 2 * mg.cover_m])
        self.magnet_actuators: dict[str, list[mjcf.Element]] = {}
        for side in MAGNET_SIDES:
            fm = _magnet_part(f"magnet_{side}", mg, -1.0, (0.9, 0.1, 0.1, 1))
            bm = _magnet_part(f"magnet_{side}", mg, 1.0, (0.1, 0.2, 0.9, 1))
            self.robots[FRONT].magnet_sites[f"rear_{side}"].attach(fm)
            self.robots[BACK].magnet_sites[f"front_{side}"].attach(bm)
            root.contact.add(
                "pair", name=f"magnet_{side}", geom1=fm.find("geom", "magnet"), geom2=bm.find("geom", "magnet"),
                condim=3, friction=[MAGNET_FACE_FRICTION, MAGNET_FACE_FRICTION, 0.005, 0.0001, 0.0001],
                solref=list(CONTACT_SOLREF), solimp=list(CONTACT_SOLIMP),
            )
            tendon = root.tendon.add("spatial", name=f"magnet_{side}", width=0.0005, rgba=[0, 0, 0, 0])
            tendon.add("site", site=fm.find("site", "centre"))
            tendon.add("site", site=bm.find("site", "centre"))
            self.magnet_actuators[side] = [
                root.actuator.add("general", name=NAMES.magnet_ramp(side, i), tendon=tendon, gaintype="affine",
                                  gainprm=[p0, p1, 0.0], ctrllimited=True, ctrlrange=[0, 1], forcelimited=True,
                                  forcerange=[-limit, 0.0])
                for i, (p0, p1, limit) in enumerate(_ramps(gaps, force, mg.thickness_m + 2 * mg.cover_m))
            ]

        # Tether: a rope that can only pull. The tendon limit makes it taut at its
        # length; the winch is a tendon actuator whose force is never positive.
        # The file starts with the rope unclipped (slack, no length limit): the environment
        # clips it on when the front robot touches the obstacle.
        self.tether = root.tendon.add(
            "spatial", name="tether", limited=False, range=[0.0, t.length_m], width=0.0015,
            rgba=[0.05, 0.05, 0.05, 1], solreflimit=[0.01, 1.0],
        )
        self.tether.add("site", site=self.robots[FRONT].tether_anchor)
        self.tether.add("site", site=self.robots[BACK].tether_anchor)
        self.tether_actuator = root.actuator.add(
            "general", name="tether", tendon=self.tether, gainprm=[t.max_tension_n], gear=[-1.0],
            ctrllimited=True, ctrlrange=[0, 1],
        )
        root.worldbody.add("camera", name="side", pos=[0.2, -0.9, 0.35], xyaxes=[1, 0, 0, 0, 0.36, 0.93],
                           mode="fixed")

    def to_xml(self) -> str:
        return self.mjcf_model.to_xml_string(precision=17)

    def physics(self) -> mjcf.Physics:
        return mjcf.Physics.from_mjcf_model(self.mjcf_model)

    def export(self, out_dir: str | Path) -> Path:
        """Write ``scene.xml`` (and any assets) that load without this package."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        mjcf.export_with_assets(self.mjcf_model, str(out), out_file_name="scene.xml", precision=17)
        return out / "scene.xml"


def build_scene(design: Design) -> Scene:
    return Scene(design)


def compile_model(design: Design) -> mujoco.MjModel:
    """A raw MjModel (no PyMJCF wrapper) for worker processes and fast loops."""
    return mujoco.MjModel.from_xml_string(Scene(design).to_xml())
