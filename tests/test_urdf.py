"""The URDF (app/urdf.py) loaded by yourdfpy, the library viser's ViserUrdf builds on: its FK at
random joints equals the independent oracle's, for the paper's arm and for a loaded arm with
offsets and an upward prismatic joint; served at /robot.urdf and printed by `urdf`."""

import io
import json
import math

import numpy as np
import pytest
import yourdfpy
from cli_runner import call_cli
from fastapi.testclient import TestClient
from live_server import station_settings
from oracle import oracle_fk

from app.robot import EFFORT_MARGIN, Robot, paper_robot
from app.server.app import create_app
from app.urdf import BASE_LINK, TOOL_LINK, robot_urdf

# Not the paper's: theta offsets, a prismatic joint that is not flipped and sits mid-chain.
OTHER = Robot.from_dict({"name": "offset-arm", "home": [0.1, 0.5, 0.2, 0.0, 0.3], "joints": [
    {"name": "turn", "kind": "revolute", "theta": 0.4, "d": 0.3, "a": 0.1, "alpha": -1.2,
     "lower": -3.0, "upper": 3.0, "max_velocity": 0.7},
    {"name": "lift", "kind": "revolute", "theta": -0.2, "d": 0.0, "a": 0.5, "alpha": 0.0,
     "lower": -2.0, "upper": 2.0},
    {"name": "slide", "kind": "prismatic", "theta": 0.9, "d": 0.05, "a": 0.0, "alpha": 1.1,
     "lower": -0.5, "upper": 0.6, "max_velocity": 0.2},
    {"name": "twist", "kind": "revolute", "theta": 0.0, "d": 0.2, "a": 0.0, "alpha": 0.7,
     "lower": -1.5, "upper": 1.5, "flip": True},
    {"name": "end", "kind": "revolute", "theta": 1.3, "d": 0.1, "a": 0.05, "alpha": 0.0,
     "lower": -1.0, "upper": 1.0}]})


def load(robot):
    return yourdfpy.URDF.load(io.StringIO(robot_urdf(robot)))


@pytest.mark.parametrize("robot", [paper_robot(), OTHER], ids=lambda r: r.name)
def test_fk_of_the_urdf_equals_the_model(robot, rng):
    urdf = load(robot)
    assert urdf.actuated_joint_names == [j.name for j in robot.joints]
    for q in robot.random_joints(rng, 50):
        urdf.update_cfg(q)
        assert np.allclose(urdf.get_transform(TOOL_LINK, BASE_LINK), oracle_fk(robot, q),
                           atol=1e-12)


def test_limits_velocities_and_the_downward_mast(robot):
    urdf = load(robot)
    for model, joint in zip(robot.joints, (urdf.joint_map[j.name] for j in robot.joints),
                            strict=True):
        assert joint.type == model.kind
        assert (joint.limit.lower, joint.limit.upper) == (model.lower, model.upper)
        assert joint.limit.velocity == model.max_velocity
    q = np.array(robot.home)
    urdf.update_cfg(q)
    low = urdf.get_transform(f"{robot.joints[0].name}_link", BASE_LINK)[2, 3]
    q[0] += 1.0
    urdf.update_cfg(q)
    assert urdf.get_transform(f"{robot.joints[0].name}_link", BASE_LINK)[2, 3] == \
        pytest.approx(low - 1.0)  # a longer mast is lower
    assert math.isclose(low, -robot.home[0])


def test_served_for_the_loaded_robot_and_printed_by_the_cli(tmp_path):
    with TestClient(create_app(OTHER, station_settings(api_only=True))) as client:
        r = client.get("/robot.urdf")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/xml")
    assert r.text == robot_urdf(OTHER)
    robot_file = tmp_path / "arm.json"
    robot_file.write_text(json.dumps(OTHER.as_dict()))
    out = call_cli("urdf", "--robot", str(robot_file))
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == robot_urdf(OTHER).strip()


def _sampled_inertia(robot, urdf, joint, rng, n=40_000):
    """The link's centre of mass and inertia about it, by sampling its body's volume: points
    uniform in solid cylinders along its drawn segments (the URDF's own visuals), each segment's
    share of the mass in proportion to its length (a body of no length: a solid sphere)."""
    visuals = urdf.link_map[f"{joint.name}_link"].visuals
    radius = max(joint.radius, 0.01)
    if not visuals:
        p = rng.normal(size=(n, 3))
        p *= (radius * rng.random(n) ** (1 / 3) / np.linalg.norm(p, axis=1))[:, None]
        weights = np.full(n, joint.mass / n)
    else:
        parts, weights = [], []
        total = sum(v.geometry.cylinder.length for v in visuals)
        for v in visuals:
            length = v.geometry.cylinder.length
            angle, rho = rng.uniform(0, 2 * np.pi, n), radius * np.sqrt(rng.random(n))
            local = np.column_stack([rho * np.cos(angle), rho * np.sin(angle),
                                     rng.uniform(-length / 2, length / 2, n), np.ones(n)])
            parts.append((v.origin @ local.T).T[:, :3])
            weights.append(np.full(n, joint.mass * length / total / n))
        p, weights = np.vstack(parts), np.concatenate(weights)
    com = weights @ p / weights.sum()
    r = p - com
    inertia = np.einsum("k,kij->ij", weights,
                        np.einsum("ki,ki->k", r, r)[:, None, None] * np.eye(3)
                        - np.einsum("ki,kj->kij", r, r))
    return com, inertia


@pytest.mark.parametrize("robot", [paper_robot(), OTHER], ids=lambda r: r.name)
def test_every_link_has_the_models_mass_and_the_inertia_of_its_body(robot, rng):
    urdf = load(robot)
    for name in (BASE_LINK, TOOL_LINK):  # frames: no mass a simulator would invent
        assert urdf.link_map[name].inertial.mass == 0.0
    for joint in robot.joints:
        inertial = urdf.link_map[f"{joint.name}_link"].inertial
        assert inertial.mass == pytest.approx(joint.mass) and joint.mass > 0
        com, inertia = _sampled_inertia(robot, urdf, joint, rng)
        scale = max(np.abs(inertia).max(), 1e-6)
        assert np.allclose(inertial.origin[:3, 3], com, atol=0.01)
        assert np.allclose(inertial.inertia, inertia, atol=0.03 * scale), joint.name
        moments = np.linalg.eigvalsh(inertial.inertia)
        assert moments.min() > 0 and 2 * moments.max() <= moments.sum() + 1e-9  # a real body


@pytest.mark.parametrize("robot", [paper_robot(), OTHER], ids=lambda r: r.name)
def test_every_effort_holds_the_arm_against_gravity_anywhere(robot, rng):
    """At random joints, each joint's static gravity load (from the URDF's own frames, masses
    and centres of mass: torque about its axis, or force along it) is within its effort."""
    urdf = load(robot)
    efforts = np.array([urdf.joint_map[j.name].limit.effort for j in robot.joints])
    weight = np.array([0.0, 0.0, -9.81])
    for q in robot.random_joints(rng, 200):
        urdf.update_cfg(q)
        frames = [urdf.get_transform(f"{j.name}_link", BASE_LINK) for j in robot.joints]
        coms = [T[:3, :3] @ urdf.link_map[f"{j.name}_link"].inertial.origin[:3, 3] + T[:3, 3]
                for T, j in zip(frames, robot.joints, strict=True)]
        for i, joint in enumerate(robot.joints):
            axis = frames[i][:3, :3] @ urdf.joint_map[joint.name].axis
            held = sum(
                (axis @ (weight * j.mass)) if joint.kind == "prismatic"
                else axis @ np.cross(c - frames[i][:3, 3], weight * j.mass)
                for j, c in zip(robot.joints[i:], coms[i:], strict=True))
            assert abs(held) <= efforts[i] / EFFORT_MARGIN + 1e-9, (joint.name, held, efforts[i])
