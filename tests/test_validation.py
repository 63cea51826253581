"""Input validation of the REST API, in process (FastAPI's TestClient on an api-only app): bad
input is a 422 whose detail names the field, never a 5xx. End to end: tests/test_api.py."""

import json

import pytest
from fastapi.testclient import TestClient
from live_server import station_settings

from app.robot import paper_robot
from app.server.app import create_app

GOOD = {"position": [1.62, 1.62, -5.0], "rpy": [-1.57, 0.78, 0.78]}


@pytest.fixture(scope="module")
def client():
    with TestClient(create_app(paper_robot(), station_settings(token=None, api_only=True))) as c:
        yield c


@pytest.mark.parametrize("patch, field", [
    ({"position": [1, 2]}, "position"),
    ({"position": [1, 2, 3, 4]}, "position"),
    ({"position": "here"}, "position"),
    ({"rpy": [0, 0]}, "rpy"),
    ({"quaternion": [1, 0, 0, 0]}, "not both"),
    ({"method": "simplex"}, "method"),
    ({"tolerance": {"position": -1}}, "tolerance.position"),
    ({"tolerance": {"orientation": 0}}, "tolerance.orientation"),
    ({"time_budget": 0}, "time_budget"),
    ({"time_budget": 1000}, "time_budget"),
    ({"seed_joints": [1, 2, 3]}, "seed_joints"),
    ({"seed_joints": [0, 0, 0, 0, 0, 0]}, "seed_joints"),
    ({"random_seed": -1}, "random_seed"),
    ({"colour": "red"}, "colour"),
])
def test_bad_solve_input_is_422_naming_the_field(client, patch, field):
    r = client.post("/solve", json={**GOOD, **patch})
    assert r.status_code == 422, r.text
    assert field in r.json()["detail"]


@pytest.mark.parametrize("raw, field", [
    (b'{"position": [NaN, 0, -5]}', "position"),
    (b'{"position": [Infinity, 0, -5]}', "position"),
    (b'{"position": [0, 0.8, -5], "rpy": [0, -Infinity, 0]}', "rpy"),
    (b'{"position": [0, 0.8, -5], "seed_joints": [5, 0, 0, 0, NaN, 0]}', "seed_joints"),
    (b'{"position": ', "request"),
    (b'[1, 2, 3]', "request"),
    (b'', "request"),
])
def test_non_finite_and_malformed_bodies_are_422(client, raw, field):
    r = client.post("/solve", content=raw, headers={"content-type": "application/json"})
    assert r.status_code == 422, r.text
    assert field in r.json()["detail"]


def test_batch_limits_and_errors(client):
    assert client.post("/solve/batch", json={"targets": []}).status_code == 422
    r = client.post("/solve/batch", json={"targets": [GOOD] * 1001})
    assert r.status_code == 422 and "targets" in r.json()["detail"]
    r = client.post("/solve/batch", json={"targets": [GOOD, GOOD, GOOD, {"position": [1]}]})
    assert r.status_code == 422 and "targets.3.position" in r.json()["detail"]
    r = client.post("/solve/batch", json={"targets": [GOOD, {**GOOD, "seed_joints": [0] * 6}]})
    assert r.status_code == 422 and "targets[1]" in r.json()["detail"]


@pytest.mark.parametrize("bad", [[1, 2], [1, 2, 3, 4, 5, "x"]])
def test_bad_fk_joints_are_422(client, bad):
    r = client.post("/fk", json={"joints": bad})
    assert r.status_code == 422 and "joints" in r.json()["detail"]


def test_garbage_never_500(client, rng):
    values = [None, True, "x", -1, 0, 1e308, [], {}, [1, 2, 3], [float("1e400")]]
    fields = ["position", "rpy", "quaternion", "method", "seed_joints", "tolerance",
              "time_budget", "random_seed"]
    for _ in range(60):
        body = {f: values[rng.integers(len(values))] for f in fields if rng.random() < 0.5}
        r = client.post("/solve", content=json.dumps(body),
                        headers={"content-type": "application/json"})
        assert r.status_code in (200, 422), (body, r.text)
