"""Cell files: the shipped vessel cell, JSON and TOML, and every refusal naming its line and
field; the robot JSON's link radius."""

from __future__ import annotations

import json

import numpy as np
import pytest

from app.bench.cell import capsule, distance, shape
from app.cell import Box, CellClearance, CellError, Cylinder, Plane, Sphere, load_cell, parse_cell
from app.cell.file import shipped_cells
from app.robot import Robot, RobotError

GOOD = """{
  "name": "test",
  "obstacles": [
    {"name": "floor", "kind": "plane", "point": [0, 0, -11], "normal": [0, 0, 2]},
    {
      "name": "pipe",
      "kind": "cylinder",
      "center": [1, 0, -5],
      "radius": 0.1,
      "length": 3,
      "rpy": [1.5707963, 0, 0]
    },
    {"name": "crate", "kind": "box", "center": [2, 0, -10], "size": [1, 1, 1]},
    {"name": "ball", "kind": "sphere", "center": [0, 2, -6], "radius": 0.2}
  ]
}
"""

GOOD_TOML = """name = "test"

[[obstacles]]
name = "floor"
kind = "plane"
point = [0, 0, -11]
normal = [0, 0, 1]

[[obstacles]]
name = "pipe"
kind = "cylinder"
center = [1, 0, -5]
radius = 0.1
length = 3
"""


def test_a_cell_file_reads_every_kind():
    cell = parse_cell(GOOD)
    floor, pipe, crate, ball = cell.obstacles
    assert floor == Plane("floor", (0.0, 0.0, -11.0), (0.0, 0.0, 1.0))  # the normal made unit
    assert isinstance(pipe, Cylinder) and pipe.rotation[:, 2] == pytest.approx([0, -1, 0], abs=1e-6)
    assert crate == Box("crate", (2.0, 0.0, -10.0), (1.0, 1.0, 1.0))
    assert ball == Sphere("ball", (0.0, 2.0, -6.0), 0.2)
    assert parse_cell(json.dumps(cell.as_dict())) == cell


def test_toml_reads_the_same_as_json():
    cell = parse_cell(GOOD_TOML, toml=True)
    assert [o.name for o in cell.obstacles] == ["floor", "pipe"]
    assert cell.obstacles[1] == Cylinder("pipe", (1.0, 0.0, -5.0), 0.1, 3.0)


def _refusal(text: str, toml: bool = False) -> str:
    with pytest.raises(CellError) as error:
        parse_cell(text, "cell.json", toml=toml)
    return str(error.value)


@pytest.mark.parametrize(("old", "new", "line", "field"), [
    ('"radius": 0.1,', '"radius": -0.1,', 9, "obstacles[1].radius: must be positive"),
    ('"length": 3,', '"length": "long",', 10, "obstacles[1].length: must be a finite number"),
    ('"rpy": [1.5707963, 0, 0]', '"rpy": [1, 0]', 11, "obstacles[1].rpy: must be 3 numbers"),
    ('"kind": "cylinder"', '"kind": "cone"', 7, "obstacles[1].kind: must be one of"),
    ('"size": [1, 1, 1]', '"size": [1, 0, 1]', 13, "obstacles[2].size: must be 3 positive"),
    ('"normal": [0, 0, 2]', '"normal": [0, 0, 0]', 4, "obstacles[0].normal: must not be zero"),
    ('"radius": 0.2}', '"radius": 0.2, "colour": "red"}', 14, "obstacles[3].colour: unknown field"),
    ('"name": "ball"', '"name": "crate"', 14, "obstacles[3].name: 'crate' is used twice"),
    (', "radius": 0.2}', '}', 14, "obstacles[3]: sphere 'ball' needs 'radius'"),
    ('"name": "test",', '"name": "test", "walls": [],', 2, "walls: unknown field"),
])
def test_a_bad_field_is_refused_with_its_line(old, new, line, field):
    message = _refusal(GOOD.replace(old, new))
    assert f"cell.json line {line}: " in message
    assert field in message


def test_bad_json_is_refused_with_its_line():
    message = _refusal(GOOD.replace('"length": 3,', '"length": 3'))
    assert "line 11: not valid JSON" in message


def test_toml_errors_name_their_line():
    assert "line 13: obstacles[1].radius: must be positive" in _refusal(
        GOOD_TOML.replace("radius = 0.1", "radius = 0"), toml=True)
    broken = GOOD_TOML.replace('[[obstacles]]\nname = "pipe"', "[[obstacles]\n")
    assert "(at line 9, column 12)" in _refusal(broken, toml=True)


def test_a_file_that_is_not_an_object_or_lacks_obstacles_is_refused():
    assert "must hold an object" in _refusal("[1, 2]")
    assert "obstacles: must be a list" in _refusal('{"name": "x"}')


def test_load_cell_takes_a_shipped_name_or_a_path(tmp_path):
    assert "vessel" in shipped_cells()
    assert load_cell("vessel").name == "vessel"
    path = tmp_path / "mine.toml"
    path.write_text(GOOD_TOML)
    assert load_cell(path) == parse_cell(GOOD_TOML, toml=True)
    with pytest.raises(CellError, match=r"cannot read cell file .*shipped cells: vessel"):
        load_cell(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text(GOOD.replace('"radius": 0.2', '"radius": 0'))
    with pytest.raises(CellError, match=r"bad.json line 14: obstacles\[3\].radius"):
        load_cell(tmp_path / "bad.json")


def test_the_vessel_cell_is_cluttered_and_the_arm_at_home_is_clear_of_it(robot):
    """30 obstacles of every kind; at home every link is clear of every obstacle (measured by
    coal), beyond the slowing distance."""
    cell = load_cell("vessel")
    assert len(cell.obstacles) == 30
    assert {o.kind for o in cell.obstacles} == {"box", "sphere", "cylinder", "plane"}
    clearance = CellClearance(robot, cell)
    ends = clearance.capsule_ends(np.array(robot.home))
    for (a, b), cap in zip(ends, clearance.capsules, strict=True):
        for obstacle in cell.obstacles:
            assert distance(capsule(a, b, cap.radius), shape(obstacle)) > 0.1, obstacle.name
    assert clearance.closest(np.array(robot.home)).distance > 0.1


def test_a_link_radius_is_read_from_the_robot_json(robot):
    data = robot.as_dict()
    assert [j["radius"] for j in data["joints"]] == [0.15, 0.08, 0.08, 0.07, 0.07, 0.05]
    data["joints"][3]["radius"] = 0.12
    assert Robot.from_dict(data).joints[3].radius == 0.12
    del data["joints"][3]["radius"]
    assert Robot.from_dict(data).joints[3].radius == 0.07  # the default
    data["joints"][3]["radius"] = -0.1
    with pytest.raises(RobotError, match="radius must not be negative"):
        Robot.from_dict(data)


def test_hostile_files_are_refused_without_a_traceback(tmp_path):
    assert "nested too deeply" in _refusal("[" * 100_000 + "]" * 100_000)
    assert "must be a finite number" in _refusal(GOOD.replace('"radius": 0.2', '"radius": NaN'))
    path = tmp_path / "binary.json"
    path.write_bytes(b"\xff\xfe{}")
    with pytest.raises(CellError, match="not UTF-8"):
        load_cell(path)
