"""The cell at the REST edge and at start: GET /cell, the capsules and clearance of POST /fk
(against FK and coal computed apart from the station), and a bad --cell refused in one line."""

import httpx
import numpy as np
import pytest
from cli_runner import call_cli
from fastapi.testclient import TestClient
from oracle import _dh, oracle_fk
from scipy.spatial.transform import Rotation

from app.bench.cell import capsule, distance, shape
from app.cell import load_cell
from app.config import Settings
from app.server.app import create_app
from app.teleop.records import TeleopConfig


def api_client(robot, **settings):
    config = Settings.model_validate({"operator_token": "t", "state_dir": None, "api_only": True,
                                      **settings})
    return TestClient(create_app(robot, config))


@pytest.fixture(scope="module")
def vessel(robot):
    with api_client(robot, cell="vessel") as client:
        yield client


def oracle_capsules(robot, q):
    """Each joint's segments from the textbook DH transform (tests/oracle.py's), split at its
    middle: along z_{i-1} by d_i, then along x_i by a_i; a segment that can have no length left
    out."""
    T = np.eye(4)
    out = []
    for joint, qj in zip(robot.joints, q, strict=True):
        sign = -1.0 if joint.flip else 1.0
        theta = joint.theta + (sign * qj if joint.kind == "revolute" else 0.0)
        d = joint.d + (sign * qj if joint.kind == "prismatic" else 0.0)
        start = T[:3, 3].copy()
        T = T @ _dh(theta, d, 0.0, 0.0)  # Rz(theta) Tz(d)
        middle = T[:3, 3].copy()
        T = T @ _dh(0.0, 0.0, joint.a, joint.alpha)  # Tx(a) Rx(alpha)
        if joint.d != 0.0 or joint.kind == "prismatic":
            out.append((joint.name, joint.radius, start, middle))
        if joint.a != 0.0:
            out.append((joint.name, joint.radius, middle, T[:3, 3].copy()))
    return out


def test_get_cell_lists_the_obstacles_links_distances_and_pairs(vessel, robot):
    body = vessel.get("/cell").json()
    cell = load_cell("vessel")
    assert body["cell"] == "vessel"
    assert [o["name"] for o in body["obstacles"]] == [o.name for o in cell.obstacles]
    assert body["obstacles"][0] == {"name": "floor", "kind": "plane", "point": [0, 0, -11],
                                    "normal": [0, 0, 1], "center": None, "size": None,
                                    "rpy": None, "radius": None, "length": None}
    links = [(name, radius) for name, radius, _, _ in oracle_capsules(robot, robot.home)]
    assert [(x["link"], x["radius"]) for x in body["links"]] == links
    assert (body["slow_distance"], body["stop_distance"]) == (0.10, 0.02)
    names = [name for name, _ in links]
    far_links = [[names[k], names[m]] for k in range(len(names)) for m in range(k + 2, len(names))]
    assert far_links == [["mast", "elbow"], ["mast", "tool"], ["upper_arm", "tool"]]
    assert body["pairs"] == [[n, o.name] for n in names for o in cell.obstacles] + far_links


def test_without_a_cell_get_cell_is_empty_and_fk_has_no_clearance(robot):
    with api_client(robot) as client:
        body = client.get("/cell").json()
        fk = client.post("/fk", json={"joints": list(robot.home)}).json()
    assert body["cell"] is None and body["obstacles"] == [] and body["pairs"] == []
    assert [x["link"] for x in body["links"]] == ["mast", "upper_arm", "elbow", "tool"]
    assert fk["clearance"] is None and len(fk["capsules"]) == 4


def test_fk_capsules_and_clearance_agree_with_independent_fk_and_coal(vessel, robot, rng):
    cell = load_cell("vessel")
    for q in robot.random_joints(rng, 20):
        body = vessel.post("/fk", json={"joints": q.tolist()}).json()
        expected = oracle_capsules(robot, q)
        assert [c["link"] for c in body["capsules"]] == [name for name, *_ in expected]
        for got, (_, radius, a, b) in zip(body["capsules"], expected, strict=True):
            assert got["radius"] == radius
            np.testing.assert_allclose(got["a"], a, atol=1e-12)
            np.testing.assert_allclose(got["b"], b, atol=1e-12)
        shapes = [(name, capsule(a, b, radius)) for name, radius, a, b in expected]
        pairs = [(distance(s, shape(o)), name, o.name) for name, s in shapes for o in cell.obstacles]
        pairs += [(distance(shapes[k][1], shapes[m][1]), shapes[k][0], shapes[m][0])
                  for k in range(len(shapes)) for m in range(k + 2, len(shapes))]
        best = min(pairs)
        got = body["clearance"]
        if best[0] > 1e-6:  # apart: the distance and (unless two tie) the pair
            assert got["distance"] == pytest.approx(best[0], abs=1e-6)
            if sorted(pairs)[1][0] - best[0] > 1e-6:
                assert (got["link"], got["other"]) == best[1:]
        else:
            assert got["distance"] <= 1e-6


def test_a_bad_cell_file_stops_serve_with_its_line_and_field(tmp_path):
    bad = tmp_path / "cell.json"
    bad.write_text('{"obstacles": [\n  {"name": "ball", "kind": "sphere", "center": [0, 0, 0], '
                   '"radius": -1}\n]}\n')
    out = call_cli("serve", "--cell", str(bad))
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert out.stderr.strip().splitlines() == [
        f"error: settings: cell: cell file {bad} line 2: obstacles[0].radius: must be positive, "
        "got -1"]
    missing = call_cli("serve", "--cell", str(tmp_path / "none.json"))
    assert missing.returncode == 2 and "shipped cells: vessel" in missing.stderr


def test_the_avoidance_distances_are_settings_checked_at_load():
    assert TeleopConfig().slow_distance == 0.10 and TeleopConfig().stop_distance == 0.02
    with pytest.raises(ValueError, match="slow_distance must be above"):
        Settings.model_validate({"teleop": {"slow_distance": 0.02, "stop_distance": 0.05}})
    with pytest.raises(ValueError, match="stop_distance must be positive"):
        Settings.model_validate({"teleop": {"stop_distance": 0.0}})


def test_a_station_with_a_cell_shows_the_closest_pair_in_its_states_and_scene(robot):
    """The one live station here: the cell reaches the session, the states and the scene."""
    from live_server import live_server
    from teleop_client import Pad

    with live_server(robot, cell="vessel") as live:
        pad = Pad(live, role="observer")
        state = pad.first["state"]
        collision = pad.first["statuses"]["collision"]
        assert (collision["level"], collision["label"]) == ("warn", "NEAR OBSTACLE")
        assert "obstacle" in collision["plain"]  # the visitors' words
        pad.client.close()
        fk = httpx.post(f"{live.url}/fk", json={"joints": state["joints"]}).json()
        assert state["clearance"] == fk["clearance"] and fk["clearance"]["distance"] > 0
        assert httpx.get(f"{live.url}/cell").json()["cell"] == "vessel"
        scene = live.station.scene
        assert scene.closest_line is not None
        assert scene.closest_colour(fk["clearance"]["distance"]) == (47, 191, 113)


def test_solve_and_batch_keep_clear_of_the_cell_unless_a_call_turns_it_off(vessel, robot):
    """Targets whose plain answer (that seed, no cell) collides: through /solve and /solve/batch
    the station's answer reaches them (independent FK) clear of the cell (coal); with
    `"clearance": false` the same call answers the plain, colliding joints."""
    from test_cell_ik import COAL_SLACK, STOP, _blocked_targets, _coal_clearance

    from app.cell import CellClearance

    clearance = CellClearance(robot, load_cell("vessel"))
    blocked = _blocked_targets(robot, clearance, 3)
    bodies = [{"position": t.position.tolist(), "random_seed": seed,
               "quaternion": np.roll(Rotation.from_matrix(t.rotation).as_quat(), 1).tolist()}
              for seed, t in blocked]
    batch = vessel.post("/solve/batch", json={"targets": bodies}).json()["results"]
    for body, batched in zip(bodies, batch, strict=True):
        for answer in (vessel.post("/solve", json=body).json(), batched):
            assert answer["reached"] and answer["detail"] is None, answer
            T = oracle_fk(robot, answer["joints"])
            assert np.linalg.norm(T[:3, 3] - body["position"]) <= 0.005
            assert _coal_clearance(clearance, np.array(answer["joints"])) >= STOP - COAL_SLACK
        plain = vessel.post("/solve", json={**body, "clearance": False}).json()
        assert _coal_clearance(clearance, np.array(plain["joints"])) < STOP - COAL_SLACK
