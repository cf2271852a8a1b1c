"""The compiled model measured as a test rig would: mass, size, springs, magnets, tether."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import textwrap
from concurrent.futures import ThreadPoolExecutor

import mujoco
import numpy as np
import pytest

from mjcf_builder.magnet_check import magnet_report, magnetostatic_pull
from mjcf_builder.physics import SHELL_FRICTION
from mjcf_builder.robot import LEG_SEGMENTS, POSITIONS, SIDES
from mjcf_builder.runtime import has_warning, quat_to_euler
from mjcf_builder.scene import Scene, magnet_spec
from roach_design.core.design import Design, bounds, clamp_to_bounds, field_info, numeric_paths
from roach_design.core.materials import MAGNET_FACE_FRICTION

FLAT = Design().replace(**{"arena.obstacle": "flat", "arena.walls": False})


def _robot_geoms(model: mujoco.MjModel, robot: str, kinds=("shell", "leg_")) -> list[int]:
    return [g for g in range(model.ngeom)
            if model.geom(g).name.startswith(tuple(f"{robot}/{k}" for k in kinds))]


def _aabb(model: mujoco.MjModel, data: mujoco.MjData, gids: list[int]) -> np.ndarray:
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for g in gids:
        pos, mat, size = data.geom_xpos[g], data.geom_xmat[g].reshape(3, 3), model.geom_size[g]
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
            ext = np.abs(mat) @ size
            lo, hi = np.minimum(lo, pos - ext), np.maximum(hi, pos + ext)
        else:  # capsule: segment along local z plus radius
            axis = mat[:, 2] * size[1]
            for end in (pos - axis, pos + axis):
                lo, hi = np.minimum(lo, end - size[0]), np.maximum(hi, end + size[0])
    return hi - lo


def test_mass_is_51_3_g_per_robot_without_its_magnets(make_sim) -> None:
    """The paper's 51.3 g is the robot; the switchable magnets come on top (build sheet)."""
    sim = make_sim(Design().replace(**{"magnets.model": "paper"}))  # weightless idealised magnets
    for robot in ("front", "back"):
        mass = sim.model.body_subtreemass[sim.ix.robots[robot].body]
        assert mass == pytest.approx(0.0513, rel=0.01)


def test_body_envelope_is_10_by_6_by_4_5_cm(make_sim) -> None:
    sim = make_sim(Design())
    mujoco.mj_forward(sim.model, sim.data)
    size = _aabb(sim.model, sim.data, _robot_geoms(sim.model, "front"))
    np.testing.assert_allclose(size, [0.10, 0.06, 0.045], rtol=0.05)


def _lock_cranks(sim) -> None:
    """A test rig's brake: the motors hold their crank angle stiffly."""
    for robot in sim.ix.robots.values():
        for a in robot.motors:
            sim.model.actuator_gainprm[a, 0] = 1.0
            sim.model.actuator_biasprm[a, 2] = -1.0
            sim.model.actuator_forcerange[a] = [-1.0, 1.0]


def _leg_loads(sim, robot: str) -> dict[tuple[str, str], tuple[float, float]]:
    """Normal force on each leg and its hip-to-foot length, read from the simulation."""
    m, d = sim.model, sim.data
    f = np.zeros(6)
    out = {}
    for side in SIDES:
        for pos in POSITIONS:
            gids = {m.geom(f"{robot}/leg_{side}_{pos}_{i}").id for i in range(LEG_SEGMENTS)}
            force = 0.0
            for j, c in enumerate(d.contact[:d.ncon]):
                if c.geom1 in gids or c.geom2 in gids:
                    mujoco.mj_contactForce(m, d, j, f)
                    force += f[0]
            hip = d.xpos[m.body(f"{robot}/hip_{side}_{pos}").id]
            foot = d.site_xpos[m.site(f"{robot}/foot_{side}_{pos}").id]
            out[(side, pos)] = (force, float(np.linalg.norm(foot - hip)))
    return out


@pytest.mark.parametrize("k_rel", [9.74, 5.0, 20.0])
def test_static_load_gives_the_designed_k_rel(make_sim, k_rel) -> None:
    design = FLAT.replace(**{"robot.k_rel": k_rel})
    sim = make_sim(design)
    sim.ix.attach_tether(False)
    sim.ix.place(sim.data, "back", -0.5, 0.5, 0.03)
    _lock_cranks(sim)
    sim.run(3.0)
    before = _leg_loads(sim, "front")
    weight = design.robot.mass_kg * 9.81
    sim.data.xfrc_applied[sim.ix.robots["front"].body, 2] = -weight  # a second robot's weight
    sim.run(3.0)
    after = _leg_loads(sim, "front")
    measured = []
    for leg, (f1, len1) in after.items():
        f0, len0 = before[leg]
        if f1 > 0.02:  # a stance leg
            k_leg = (f1 - f0) / (len0 - len1)
            measured.append(k_leg * design.robot.leg_length_m / weight)
    assert len(measured) == 3  # a tripod carries the robot
    for k in measured:
        assert k == pytest.approx(k_rel, rel=0.10)


def _zero_g_pair(make_sim, gap: float, **over):
    design = FLAT.replace(**over)
    sim = make_sim(design)
    sim.model.opt.gravity[:] = 0.0
    sim.ix.attach_tether(False)
    r = design.magnets
    mujoco.mj_forward(sim.model, sim.data)
    # put the back robot so that the magnet surfaces are `gap` apart, both afloat
    sim.ix.place(sim.data, "front", 0.0, 0.0, 0.06)
    sim.ix.place(sim.data, "back", -0.2, 0.0, 0.06)
    mujoco.mj_forward(sim.model, sim.data)
    g0 = sim.ix.magnet_gap(sim.data, 0)
    sim.ix.place(sim.data, "back", -0.2 + g0 - gap, 0.0, 0.06)
    mujoco.mj_forward(sim.model, sim.data)
    assert sim.ix.magnet_gap(sim.data, 0) == pytest.approx(gap, abs=1e-9)
    return sim, r


def _pull_at(make_sim, gap: float, **over) -> tuple[float, float]:
    """Force between the magnet pairs measured from the motion: both robots afloat at
    ``gap``, magnets on, the relative acceleration after one step from rest."""
    sim, _ = _zero_g_pair(make_sim, gap, **over)
    m, d, ix = sim.model, sim.data, sim.ix
    for k in (0, 1):
        ix.set_magnet(d, k, True)
    mujoco.mj_forward(m, d)
    sim.step()
    mujoco.mj_forward(m, d)  # velocities of the centres of mass after the step
    mf = m.body_subtreemass[ix.robots["front"].body]
    mb = m.body_subtreemass[ix.robots["back"].body]
    closing = sim.robot_vel("back")[0] - sim.robot_vel("front")[0]  # from rest
    accel = closing / m.opt.timestep
    return accel / (2 * (1 / mf + 1 / mb)), ix.magnet_pull(0.0)  # per pair


@pytest.mark.parametrize("magnet", [
    {},  # the default design's magnets
    {"magnets.diameter_m": 0.006, "magnets.thickness_m": 0.003, "magnets.cover_m": 0.0},
    {"magnets.shape": "block", "magnets.diameter_m": 0.005, "magnets.thickness_m": 0.002, "magnets.grade": "N52"},
])
def test_simulated_magnet_force_follows_magnetostatics(make_sim, magnet) -> None:
    """At face gaps 0 to 20 mm within 10% of magpylib's force; beyond 20 mm under 2% of contact."""
    from mjcf_builder.magnetics import force_curve

    mg = FLAT.replace(**magnet).magnets
    spec = magnet_spec(mg)
    contact = force_curve(spec, [2 * mg.cover_m])[0]
    for gap in (1e-5, 0.001, 0.002, 0.005, 0.010, 0.020):
        simulated, _ = _pull_at(make_sim, gap, **magnet)
        expected = force_curve(spec, [gap + 2 * mg.cover_m])[0]
        assert simulated == pytest.approx(expected, rel=0.10), gap
    for gap in (0.025, 0.030, 0.050):
        simulated, _ = _pull_at(make_sim, gap, **magnet)
        assert 0.0 <= simulated < 0.02 * contact, gap


def test_switched_off_magnets_do_not_pull_and_the_paper_model_is_a_step(make_sim) -> None:
    sim, _ = _zero_g_pair(make_sim, 0.002)
    sim.step(20)  # switched off: no pull even at 2 mm
    assert abs(sim.robot_vel("back")[0]) < 1e-9
    paper = {"magnets.model": "paper", "magnets.paper_pull_force_n": 0.5, "magnets.paper_range_m": 0.03}
    inside, _ = _pull_at(make_sim, 0.025, **paper)
    outside, _ = _pull_at(make_sim, 0.035, **paper)
    assert inside == pytest.approx(0.5, rel=0.05) and abs(outside) < 1e-9
    assert FLAT.replace(**paper).magnets.magnet_mass_kg == 0.0  # idealised: weightless


def _separates(make_sim, force: float, **over) -> bool:
    """Hold the pair face to face, then pull it apart with a constant ``force`` for 0.5 s."""
    sim, _ = _zero_g_pair(make_sim, 0.0005, **over)
    m, d, ix = sim.model, sim.data, sim.ix
    for k in (0, 1):
        ix.set_magnet(d, k, True)
    sim.step(100)
    assert max(ix.magnet_gap(d, 0), ix.magnet_gap(d, 1)) < 2e-4  # pulled together, faces touching
    back, front = ix.robots["back"].body, ix.robots["front"].body
    sites = [m.site(f"back/magnet_front_{side}").id for side in ("left", "right")]
    for _ in range(500):
        d.qfrc_applied[:] = 0.0
        for body, sign in ((back, -1.0), (front, 1.0)):  # on the line through the magnets' centre
            p = 0.5 * (d.site_xpos[sites[0]] + d.site_xpos[sites[1]])
            mujoco.mj_applyFT(m, d, np.array([sign * force, 0, 0]), np.zeros(3), p, body, d.qfrc_applied)
        sim.step()
    return ix.magnet_gap(d, 0) > 0.005


def test_magnet_pairs_break_away_at_their_contact_pull(make_sim) -> None:
    _, contact = _pull_at(make_sim, 0.001)
    assert not _separates(make_sim, 0.9 * 2 * contact)
    assert _separates(make_sim, 1.1 * 2 * contact)


def test_magnets_add_their_mass_and_sit_on_the_faces(make_sim) -> None:
    design = Design()
    sim = make_sim(design)
    mg = design.magnets
    expected = design.robot.mass_kg + 2 * mg.magnet_mass_kg
    for robot in ("front", "back"):
        assert sim.model.body_subtreemass[sim.ix.robots[robot].body] == pytest.approx(expected, rel=1e-9)
    assert mg.magnet_mass_kg == pytest.approx(mg.volume_m3 * (7500 + 7300) + mg.holder_mass_kg)


def test_tether_pulls_up_to_its_maximum_and_never_pushes(make_sim) -> None:
    # anchors above both centres, so the rope's length is the robots' distance
    design = FLAT.replace(**{"tether.max_tension_n": 0.4, "tether.length_m": 0.3, "tether.front_anchor_x_m": 0.03,
                             "tether.back_anchor_x_m": 0.03})
    sim = make_sim(design)
    m, d, ix = sim.model, sim.data, sim.ix
    m.opt.gravity[:] = 0.0
    ix.place(d, "front", 0.0, 0.0, 0.06)
    ix.place(d, "back", -0.2, 0.0, 0.06)
    mujoco.mj_forward(m, d)
    # slack rope, winch off: nothing moves
    sim.step(20)
    assert np.abs(sim.robot_vel("front")).max() < 1e-9
    # winch at full tension: each robot accelerates at T/m towards the other
    ix.set_tether(d, 1.0)
    sim.step()
    v0 = sim.robot_vel("front")[0]
    sim.step(4)
    accel = (sim.robot_vel("front")[0] - v0) / (4 * m.opt.timestep)
    assert accel == pytest.approx(-0.4 / m.body_subtreemass[ix.robots["front"].body], rel=0.05)
    # robots thrown towards each other with the winch on: the rope only ever adds closing speed
    ix.place(d, "front", 0.0, 0.0, 0.06)
    ix.place(d, "back", -0.25, 0.0, 0.06)
    d.qvel[ix.robots["front"].dof] = -0.3
    mujoco.mj_forward(m, d)
    closing = []
    for _ in range(200):
        if sim.robot_pos("front")[0] - sim.robot_pos("back")[0] < 0.12:  # about to meet
            break
        sim.step()
        closing.append(sim.robot_vel("back")[0] - sim.robot_vel("front")[0])
    assert len(closing) > 10 and np.all(np.diff(closing) >= -1e-9)
    # thrown apart with the winch off: taut at its length, never longer than a little stretch
    ix.set_tether(d, 0.0)
    ix.place(d, "front", 0.0, 0.0, 0.06)
    ix.place(d, "back", -0.2, 0.0, 0.06)
    d.qvel[ix.robots["front"].dof] = 0.5
    mujoco.mj_forward(m, d)
    lengths = []
    for _ in range(200):
        sim.step()
        lengths.append(ix.tether_length(d))
    assert max(lengths) < 0.3 + 0.003 and lengths[-1] > 0.25
    # released: the same throw is not held back
    ix.attach_tether(False)
    ix.place(d, "front", 0.0, 0.0, 0.06)
    ix.place(d, "back", -0.2, 0.0, 0.06)
    d.qvel[ix.robots["front"].dof] = 0.5
    mujoco.mj_forward(m, d)
    sim.run(1.0)
    assert ix.tether_length(d) > 0.4


def test_glass_walls_keep_their_low_friction_against_legs_and_shell(make_sim) -> None:
    design = Design().replace(**{"arena.wall_friction": 0.05, "arena.channel_width_m": 0.2})
    sim = make_sim(design)
    m, d, ix = sim.model, sim.data, sim.ix
    # press the front robot's left side into the left wall
    ix.place(d, "front", 0.0, 0.1 - 0.03 + 0.003, 0.022)
    mujoco.mj_forward(m, d)
    wall = ix.walls[0]
    kinds = set()
    for c in d.contact[:d.ncon]:
        if wall in (c.geom1, c.geom2):
            other = m.geom(c.geom2 if c.geom1 == wall else c.geom1).name
            kinds.add("shell" if other.endswith("shell") else "leg" if "/leg_" in other else other)
            assert c.friction[0] == pytest.approx(0.05)
    assert kinds == {"shell", "leg"}
    # and the floor keeps its own friction of 1 under the legs
    floor = [c.friction[0] for c in d.contact[:d.ncon] if ix.floor in (c.geom1, c.geom2)]
    assert floor and all(f == pytest.approx(1.0) for f in floor)


def _corner_designs() -> list[tuple[str, Design]]:
    """Default, all-min, all-max, and every field alone at its min and its max."""
    out = [("default", Design())]
    for end, name in ((0, "all-min"), (1, "all-max")):
        values = clamp_to_bounds({p: field_info(p).metadata[("min", "max")[end]] for p in numeric_paths()})
        out.append((name, Design.from_dict(values)))
    for path in numeric_paths():
        for end in (0, 1):
            values = clamp_to_bounds({path: bounds(Design(), path)[end]})
            out.append((f"{path}={('min', 'max')[end]}", Design.from_dict(values)))
    for kind in ("flat", "slope"):
        out.append((f"obstacle={kind}", Design().replace(**{"arena.obstacle": kind})))
    return out


def test_every_corner_of_the_design_space_runs_10_s_without_warnings(make_sim) -> None:
    def broken(k: int, sim) -> bool:
        rng = np.random.default_rng(k)  # each corner its own commands, whatever thread runs it
        lo, hi = sim.model.actuator_ctrlrange[:, 0], sim.model.actuator_ctrlrange[:, 1]
        for _ in range(100):  # 10 s, a new random command every 0.1 s
            sim.data.ctrl[:] = rng.uniform(lo, hi)
            sim.run(0.1)
        return has_warning(sim.data) or not np.all(np.isfinite(sim.data.qpos))

    corners = _corner_designs()
    sims = [make_sim(design) for _, design in corners]  # built here; only the stepping is shared out
    with ThreadPoolExecutor(2) as pool:  # mj_step lets go of the GIL: both cores step
        flags = list(pool.map(broken, range(len(sims)), sims))
    assert not [name for (name, _), bad in zip(corners, flags, strict=True) if bad]


def test_one_robot_at_full_leg_speed_runs_forward(make_sim) -> None:
    sim = make_sim(FLAT)
    m, d, ix = sim.model, sim.data, sim.ix
    ix.attach_tether(False)
    ix.place(d, "back", -0.5, 0.6, 0.03)  # parked out of the way
    front = ix.robots["front"]
    for a in front.motors:
        d.ctrl[a] = m.actuator_ctrlrange[a, 1]
    legs = set(front.leg_geoms.tolist())
    pen, forward, worst = [], [], 0.0
    for _ in range(1000):  # 5 s
        sim.step()
        q = d.qpos[front.qpos + 3:front.qpos + 7]
        roll, pitch, yaw = quat_to_euler(q)
        worst = max(worst, abs(roll), abs(pitch))
        v = d.qvel[front.dof:front.dof + 2]
        forward.append(v[0] * np.cos(yaw) + v[1] * np.sin(yaw))
        for c in d.contact[:d.ncon]:
            if (c.geom1 == ix.floor and c.geom2 in legs) or (c.geom2 == ix.floor and c.geom1 in legs):
                pen.append(-c.dist)
    assert np.mean(forward) >= 0.3
    assert worst < np.radians(60)  # never flipped
    assert np.median(pen) < 0.002
    assert not has_warning(d)


def test_exported_scene_loads_without_this_package_and_simulates_the_same(tmp_path) -> None:
    design = Design()
    Scene(design).export(tmp_path)
    script = textwrap.dedent(f"""
        import sys
        for name in ("roach_design", "mjcf_builder", "dm_control", "policies", "search"):
            sys.modules[name] = None  # any import of them now fails
        import mujoco, numpy as np
        m = mujoco.MjModel.from_xml_path({str(tmp_path / "scene.xml")!r})
        d = mujoco.MjData(m)
        d.ctrl[:] = 0.5 * m.actuator_ctrlrange[:, 1]
        mujoco.mj_step(m, d, nstep=400)
        np.save({str(tmp_path / "qpos.npy")!r}, d.qpos)
    """)
    subprocess.run([sys.executable, "-c", script], check=True)
    physics = Scene(design).physics()
    m, d = physics.model.ptr, physics.data.ptr
    d.ctrl[:] = 0.5 * m.actuator_ctrlrange[:, 1]
    mujoco.mj_step(m, d, nstep=400)
    np.testing.assert_allclose(np.load(tmp_path / "qpos.npy"), d.qpos, atol=1e-9)


def test_exported_scene_rests_quietly_and_its_magnets_are_mjcf_native(tmp_path) -> None:
    """Plain MuJoCo, no project code: 10 s at zero controls without a warning, the rope slack and
    the robots on the floor; switched on, the magnet actuators pull what the file's curve says."""
    Scene(Design()).export(tmp_path)
    script = textwrap.dedent(f"""
        import json, sys
        for name in ("roach_design", "mjcf_builder", "dm_control", "policies", "search"):
            sys.modules[name] = None
        import mujoco, numpy as np
        m = mujoco.MjModel.from_xml_path({str(tmp_path / "scene.xml")!r})
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        rope = m.tendon("tether").id
        slack = float(m.tendon_range[rope][1] - d.ten_length[rope])
        out = {{"rope_limited": bool(m.tendon_limited[rope]), "rope_slack": slack}}
        mujoco.mj_step(m, d, nstep=round(10.0 / m.opt.timestep))
        out["warnings"] = int(d.warning.number.sum())
        out["z"] = [float(d.xpos[m.body(f"{{r}}/chassis").id][2]) for r in ("front", "back")]
        gaps, force = m.numeric("magnet_gap_m").data, m.numeric("magnet_force_n").data
        offset = m.numeric("magnet_axial_offset_m").data[0]
        ramps = [a for a in range(m.nu) if m.actuator(a).name.startswith("magnet_left_")]
        pulls = []
        tendon = m.tendon("magnet_left").id
        back = m.jnt_qposadr[m.joint("back/").id]
        for gap in (0.0, 0.001, 0.005, 0.02):
            d.ctrl[:] = 0.0
            d.ctrl[ramps] = 1.0
            for _ in range(3):  # slide the back robot until the magnet centres are offset + gap apart
                mujoco.mj_forward(m, d)
                d.qpos[back] += d.ten_length[tendon] - (offset + gap)
            mujoco.mj_forward(m, d)
            native = -float(d.actuator_force[ramps].sum())
            pulls.append((native, float(np.interp(d.ten_length[tendon] - offset, gaps, force))))
        out["pulls"] = pulls
        print(json.dumps(out))
    """)
    res = json.loads(subprocess.run([sys.executable, "-c", script], check=True, capture_output=True,
                                    text=True).stdout)
    assert not res["rope_limited"] and res["rope_slack"] > 0  # unclipped and slack
    assert res["warnings"] == 0 and all(0.0 < z < 0.05 for z in res["z"])
    for native, curve in res["pulls"]:
        assert native == pytest.approx(curve, rel=1e-6, abs=1e-9)


def test_export_command_writes_scene_design_and_build_sheet(tmp_path) -> None:
    out = tmp_path / "best"
    design = Design().replace(**{"magnets.cover_m": 0.002, "arena.channel_width_m": 0.15})
    design.save(tmp_path / "d.toml")
    res = subprocess.run(
        [sys.executable, "-m", "roach_design.cli", "export-mjcf", "--design", str(tmp_path / "d.toml"),
         "--out", str(out)], capture_output=True, text=True, check=True, cwd=tmp_path,
    )
    assert "scene.xml" in res.stdout
    assert Design.load(out / "design.toml") == design
    sheet = (out / "build_sheet.md").read_text()
    k_leg = 9.74 * 0.0513 * 9.81 / design.robot.leg_length_m
    for expected in ("N42", "disc 10 mm diameter x 2 mm", "2.00 mm", "150 mm", f"{k_leg:.1f} N/m", "9.74", "51.3 g",
                     "mm |"):
        assert expected in sheet
    # the contact values a builder must reproduce, read back from the scene (the climbs depend on the shell's)
    assert f"against the other robot's shell and legs | {SHELL_FRICTION:.2f} (as simulated; an assumption" in sheet
    assert f"face plate on face plate | {MAGNET_FACE_FRICTION:.2f} (as simulated; supermagnete FAQ" in sheet
    assert "Shackelford" in sheet  # each contact value with its source
    # the pull's tolerance in millimetres of gap, checked against magnetostatics (magpylib), not the scene's table
    row = next(line for line in sheet.splitlines() if line.startswith("| extra gap between the plates"))
    gaps_mm = [float(v) for v in re.findall(r"([0-9.]+) mm", row.split("|")[2])]
    contact = magnetostatic_pull(design, (0.0,))[0]
    kept = magnetostatic_pull(design, tuple(g / 1000 for g in gaps_mm)) / contact
    assert "10% / 20%" in row and kept == pytest.approx([0.9, 0.8], abs=0.005) and 0.1 < gaps_mm[0] < gaps_mm[1]
    # one definition: `roach-design magnets` reports the same extra gaps
    assert [f"{g * 1000:.2f}" for g in magnet_report(design)["extra_gap_for_pull_loss_m"].values()] == [
        f"{g:.2f}" for g in gaps_mm]
    mujoco.MjModel.from_xml_path(str(out / "scene.xml"))
    # the sheet's masses are the design's, a heavier robot's too
    heavy = tmp_path / "heavy.toml"
    design.replace(**{"robot.mass_kg": 0.08}).save(heavy)
    subprocess.run([sys.executable, "-m", "roach_design.cli", "export-mjcf", "--design", str(heavy), "--out",
                    str(tmp_path / "heavy")], capture_output=True, text=True, check=True, cwd=tmp_path)
    assert "the robot's 80.0 g does not include it" in (tmp_path / "heavy" / "build_sheet.md").read_text()
    # exported into the folder of its own design file: refused, the file as the user wrote it
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "design.toml").write_text("# my notes\n[magnets]\ncover_m = 0.001\n")
    again = subprocess.run([sys.executable, "-m", "roach_design.cli", "export-mjcf", "--design",
                            str(tmp_path / "mine" / "design.toml"), "--out", str(tmp_path / "mine")],
                           capture_output=True, text=True, cwd=tmp_path)
    assert again.returncode == 2 and "'--out'" in again.stderr and "Traceback" not in again.stderr
    assert (tmp_path / "mine" / "design.toml").read_text().startswith("# my notes")
