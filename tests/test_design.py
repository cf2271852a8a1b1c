"""The design record: defaults from the paper, flat round trip, refusals that name the field."""

from __future__ import annotations

import pickle
import subprocess
import sys

import pytest

from roach_design.core.design import FIELD_PATHS, Design, DesignError, bounds


def test_defaults_follow_the_paper() -> None:
    d = Design()
    assert (d.robot.body_length_m, d.robot.body_width_m, d.robot.body_height_m) == (0.10, 0.06, 0.045)
    assert d.robot.mass_kg == 0.0513 and d.robot.k_rel == 9.74
    assert d.magnets.model == "physical" and d.magnets.paper_range_m == 0.03
    assert d.arena.step_height_m == 0.05 and d.arena.channel_width_m == 0.20
    assert d.arena.friction == 1.0 and d.arena.obstacle_distance_m == 0.5


def test_flat_dict_and_toml_round_trip(tmp_path) -> None:
    d = Design().replace(**{"magnets.cover_m": 0.002, "arena.obstacle": "slope", "arena.walls": False})
    flat = d.to_dict()
    assert set(flat) == set(FIELD_PATHS) and flat["magnets.cover_m"] == 0.002
    assert Design.from_dict(flat) == d
    path = tmp_path / "d.toml"
    d.save(path)
    assert Design.load(path) == d
    assert Design.load(path).digest() == d.digest() != Design().digest()

    # TOML keeps a field written both as a quoted dotted key and in its table: refused, neither wins silently
    path.write_text('"magnets.cover_m" = 0.001\n[magnets]\ncover_m = 0.002\n')
    with pytest.raises(DesignError, match=r"'magnets.cover_m' = 0.002 is not allowed: one value: it is written "
                                          r"twice, as \"magnets.cover_m\" and in \[magnets\]"):
        Design.load(path)


@pytest.mark.parametrize(
    "path, value, fragment",
    [
        ("magnets.cover_m", -0.1, "between 0 and 0.005"),
        ("arena.channel_width_m", 0.05, "between 0.063 and 1"),  # narrower than a robot
        ("magnets.lateral_offset_m", 0.04, "between 0.005 and 0.025"),  # off the 6 cm wide body
        ("magnets.lateral_offset_m", 0.004, "between 0.005 and 0.025"),  # over its twin across the midline
        ("tether.front_anchor_x_m", 0.07, "between -0.05 and 0.05"),
        ("robot.k_rel", float("nan"), "finite"),
        ("arena.obstacle", "wall", "one of flat, step, slope"),
        ("arena.walls", "yes", "true or false"),
        ("robot.mass_kg", "heavy", "a number"),
        ("robot.wings", 2, "unknown field"),
        ("wings", 2, "a section of a design file ([robot], [magnets], [tether], [arena]) or a 'section.field' key"),
        ("design", [{"name": "default"}], "[[design]] tables make a panel file, read by 'bench finetune --panel'"),
    ],
)
def test_bad_values_are_refused_with_field_value_and_range(path, value, fragment) -> None:
    with pytest.raises(DesignError) as err:
        Design().replace(**{path: value})
    msg = str(err.value)
    assert path in msg and fragment in msg and repr(value) in msg


def test_a_design_with_several_mistakes_lists_every_one_in_one_run(tmp_path) -> None:
    mistakes = {"robot.wings": 2, "magnets.grade": "N99", "tether.front_anchor_x_m": "x",
                "magnets.diameter_m": -0.01, "arena.walls": "yes"}
    with pytest.raises(DesignError) as err:
        Design.from_dict(mistakes)
    # unknown fields, then values of the wrong kind, then values out of range
    assert [e.path for e in err.value.errors()] == ["robot.wings", "magnets.grade", "tether.front_anchor_x_m",
                                                    "arena.walls", "magnets.diameter_m"]
    assert err.value.path == "robot.wings" and str(err.value).count("is not allowed") == 5
    with pytest.raises(DesignError) as two_unknown:  # the known fields are listed once, not per unknown field
        Design.from_dict({"robot.wings": 2, "robot.tail": 1})
    assert str(two_unknown.value).count("robot.body_length_m") == 1 and "robot.wings" in str(two_unknown.value)
    with pytest.raises(DesignError) as beside_a_key:  # nor lost when a key of no section sorts first
        Design.from_dict({"arms": 2, "robot.tail": 1})
    assert str(beside_a_key.value).count("robot.body_length_m") == 1, str(beside_a_key.value)
    with pytest.raises(DesignError) as spec_tables:  # a spec given as a design: each table of no section once
        Design.from_dict({"budget": {"eval_episodes": 12, "finetune_iterations": 1}, "task": {"scenario": "II"},
                          "robot.wings": 2})
    assert [(e.path, e.value) for e in spec_tables.value.errors()] == [
        ("budget", {"eval_episodes": 12, "finetune_iterations": 1}), ("task", {"scenario": "II"}), ("robot.wings", 2)]
    assert str(spec_tables.value).count("a section of a design file") == 2
    again = pickle.loads(pickle.dumps(err.value))  # as a sampling worker hands it back
    assert type(again) is DesignError and [e.path for e in again.errors()] == [e.path for e in err.value.errors()]
    # a body too wide is one mistake, not also every range it tightens (channel, magnet offset)
    with pytest.raises(DesignError) as one:
        Design().replace(**{"robot.body_width_m": 0.5})
    assert [e.path for e in one.value.errors()] == ["robot.body_width_m"]
    # a bound the other fields tighten is checked once they are right: 0.05 m passes the
    # channel's own range but not a 6 cm robot's
    with pytest.raises(DesignError) as two:
        Design().replace(**{"arena.channel_width_m": 0.05, "magnets.cover_m": -1.0})
    assert [(e.path, e.allowed) for e in two.value.errors()] == [("magnets.cover_m", "between 0 and 0.005"),
                                                                 ("arena.channel_width_m", "between 0.063 and 1")]
    # nor is a magnet of the wrong kind checked as the default one in its place: 19 mm up is
    # fine for a 4 mm disc, off the shell for the default 10 mm one
    assert Design().replace(**{"magnets.diameter_m": 0.004, "magnets.height_m": 0.019}).magnets.height_m == 0.019
    with pytest.raises(DesignError) as kind:
        Design().replace(**{"magnets.diameter_m": "big", "magnets.height_m": 0.019})
    assert [e.path for e in kind.value.errors()] == ["magnets.diameter_m"]
    # a leg inside its own range but too long for this shell: the ranges that read the leg
    # (magnet height, tether anchor heights) are not listed from it, one that does not is
    with pytest.raises(DesignError) as leg:
        Design().replace(**{"robot.body_height_m": 0.035, "robot.leg_length_m": 0.03,
                            "arena.channel_width_m": 0.01})
    assert [(e.path, e.allowed) for e in leg.value.errors()] == [("robot.leg_length_m", "between 0.015 and 0.025"),
                                                                 ("arena.channel_width_m", "between 0.063 and 1")]
    bad = tmp_path / "bad.toml"
    bad.write_text('[magnets]\ngrade = "N99"\ncover_m = -1.0\n[arena]\nwalls = "yes"\n')
    res = subprocess.run([sys.executable, "-m", "roach_design.cli", "design", "--design", str(bad)],
                         capture_output=True, text=True, cwd=tmp_path)
    lines = res.stderr.splitlines()
    assert res.returncode == 2 and len(lines) == 3 and all(line.startswith("error: '") for line in lines)
    assert [line.split("'")[1] for line in lines] == ["magnets.grade", "arena.walls", "magnets.cover_m"]


def test_dependent_bounds_follow_the_other_fields() -> None:
    wide = Design().replace(**{"robot.body_width_m": 0.09})
    assert bounds(wide, "arena.channel_width_m")[0] == pytest.approx(0.0945)
    assert bounds(wide, "magnets.lateral_offset_m")[1] > bounds(Design(), "magnets.lateral_offset_m")[1]


def test_cli_prints_a_bad_design_without_traceback(tmp_path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[arena]\nchannel_width_m = 0.03\n")
    out = tmp_path / "out"
    res = subprocess.run(
        [sys.executable, "-m", "roach_design.cli", "export-mjcf", "--design", str(bad), "--out", str(out)],
        capture_output=True, text=True, cwd=tmp_path,
    )
    assert res.returncode == 2
    assert "arena.channel_width_m" in res.stderr and "0.03" in res.stderr and "between" in res.stderr
    assert "Traceback" not in res.stderr and not out.exists()
    missing = subprocess.run(
        [sys.executable, "-m", "roach_design.cli", "design", "--design", str(tmp_path / "nope.toml")],
        capture_output=True, text=True, cwd=tmp_path,
    )
    assert missing.returncode == 2 and "nope.toml" in missing.stderr and "Traceback" not in missing.stderr


def test_true_or_false_is_not_a_number() -> None:
    """Python counts True as 1: a 1 kg robot from a stray boolean is refused by the field."""
    from roach_design.core.design import RobotDesign

    with pytest.raises(DesignError, match=r"'robot.mass_kg' = True is not allowed: a number"):
        Design().replace(**{"robot.mass_kg": True})
    with pytest.raises(DesignError, match=r"'robot.mass_kg' = True is not allowed: a number, not true or false"):
        Design(robot=RobotDesign(mass_kg=True))  # built directly, as code (not a file) may
