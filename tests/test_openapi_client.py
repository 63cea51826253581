"""The OpenAPI document as a third-party generator reads it: `openapi-python-client` builds a
client from the station's /openapi.json with --fail-on-warning, and that client's calls parse
what the station really answers, successes and errors alike (one error model everywhere)."""

import importlib
import os
import subprocess
import sys
from pathlib import Path

import httpx
import jsonschema
import numpy as np
import pytest
from oracle import oracle_fk
from scipy.spatial.transform import Rotation

pytestmark = pytest.mark.e2e
BIN = Path(sys.executable).parent


@pytest.fixture(scope="module")
def generated(server, tmp_path_factory):
    """The generated client package, imported, and a client of the station."""
    out = tmp_path_factory.mktemp("generated")
    spec = out / "openapi.json"
    spec.write_text(httpx.get(server.url + "/openapi.json", timeout=10).text)
    done = subprocess.run([str(BIN / "openapi-python-client"), "generate", "--path", str(spec),
                           "--fail-on-warning", "--meta", "none",
                           "--output-path", str(out / "station_client")],
                          capture_output=True, text=True, timeout=120,
                          env={**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}"})
    assert done.returncode == 0, done.stdout + done.stderr
    assert "Warning" not in done.stdout + done.stderr
    sys.path.insert(0, str(out))
    try:
        package = importlib.import_module("station_client")
        importlib.import_module("station_client.models")
        yield package, package.Client(base_url=server.url, timeout=httpx.Timeout(10.0))
    finally:
        sys.path.remove(str(out))


def api(package, name):
    return next(importlib.import_module(f"station_client.api.{tag}.{name}")
                for tag in ("ik", "kinematics", "ops", "recordings", "teleop")
                if (Path(package.__file__).parent / "api" / tag / f"{name}.py").exists())


def test_the_model_routes_parse_into_typed_answers(generated, robot):
    package, client = generated
    models = package.models
    # /robot: the generated Joint.from_dict cannot read a property named `d` (its own local
    # variable is `d`: openapi-python-client 0.29's bug, of the kind its #781 fixed for
    # `field`), and `d` is the DH parameter's contract name; so its answer is checked against
    # the document's schema instead, with an independent validator.
    spec = httpx.get(client._base_url + "/openapi.json").json()
    document = {**spec["components"]["schemas"]["RobotResponse"],
                "components": spec["components"]}
    answer = httpx.get(client._base_url + "/robot").json()
    jsonschema.validate(answer, document)
    assert [j["name"] for j in answer["joints"]] == [j.name for j in robot.joints]
    assert answer["joints"][0]["mass"] == pytest.approx(robot.joints[0].mass)
    urdf = api(package, "robot_urdf").sync(client=client)
    assert isinstance(urdf, str) and urdf.startswith("<?xml") and "<inertial>" in urdf
    health = api(package, "healthz").sync(client=client)
    assert isinstance(health, models.HealthResponse) and health.status == "ok"
    assert health.role == "station"
    settings = api(package, "settings").sync(client=client)
    assert settings.teleop.stale_after > 0 and settings.operator_token == "**********"
    assert "dpso_http_requests_total" in api(package, "metrics").sync(client=client)
    schema = api(package, "teleop_schema").sync(client=client)
    assert isinstance(schema, models.TeleopSchemaResponse)
    assert isinstance(api(package, "list_recordings").sync(client=client), list)
    layout = api(package, "foxglove_layout").sync(client=client)
    assert isinstance(layout, models.FoxgloveLayoutOut)
    assert "3D!recording" in layout.config_by_id.additional_properties


def test_solve_and_fk_answers_agree_with_an_independent_fk(generated, robot):
    package, client = generated
    models = package.models
    q = np.array(robot.home) + 0.1
    T = oracle_fk(robot, q)
    rpy = Rotation.from_matrix(T[:3, :3]).as_euler("XYZ").tolist()
    body = models.SolveRequest(position=T[:3, 3].tolist(), rpy=rpy, random_seed=1)
    answer = api(package, "solve").sync(client=client, body=body)
    assert isinstance(answer, models.SolveResponse) and answer.reached
    assert np.linalg.norm(oracle_fk(robot, answer.joints)[:3, 3] - T[:3, 3]) <= 5e-3
    fk = api(package, "fk").sync(client=client, body=models.FKRequest(joints=q.tolist()))
    assert np.allclose(fk.pose.position, T[:3, 3], atol=1e-9)


def test_every_error_parses_into_the_one_error_model(generated, server):
    package, client = generated
    error = package.models.ErrorResponse
    bad = package.models.SolveRequest(position=[1.0, 0.5, -5.0], time_budget=1e9)
    answer = api(package, "solve").sync_detailed(client=client, body=bad)
    assert answer.status_code == 422 and isinstance(answer.parsed, error)
    assert "time_budget" in answer.parsed.detail
    missing = api(package, "download").sync_detailed("20260101T000000Z-none", client=client)
    assert missing.status_code == 404 and isinstance(missing.parsed, error)
    assert "no recording" in missing.parsed.detail
    # the answers given before routing: the generated models read them as well
    too_big = httpx.post(server.url + "/fk", content=b"x" * (2 << 20),
                         headers={"content-type": "application/json"})
    assert too_big.status_code == 413
    assert "1048576 bytes" in error.from_dict(too_big.json()).detail
    shape = httpx.post(server.url + "/fk", json={"joints": "six"})
    parsed = error.from_dict(shape.json())
    assert shape.status_code == 422 and parsed.errors[0].loc[:2] == ["body", "joints"]
