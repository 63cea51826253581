"""REST API end to end, through the real app on a real uvicorn server; IK answers checked by
independent FK. (Input validation: tests/test_validation.py, in process.)"""

import concurrent.futures
import json

import httpx
import numpy as np
import pytest
from conftest import TABLE3
from live_server import HTTP, live_server
from oracle import oracle_errors, oracle_fk
from teleop_client import Pad

from app.pose import quaternion_to_matrix, rpy_to_matrix

pytestmark = pytest.mark.e2e  # a real server (tests/live_server.py) or process


def post(server, path, body):
    return HTTP.post(server.url + path, json=body, timeout=30)


@pytest.mark.parametrize("index", range(4))
def test_solve_table3(server, robot, index):
    position, rpy = TABLE3[index]
    r = post(server, "/solve", {"position": position, "rpy": rpy, "random_seed": 1})
    assert r.status_code == 200
    body = r.json()
    pos, ori = oracle_errors(robot, body["joints"], position, rpy_to_matrix(rpy))
    assert body["reached"] and pos <= 0.005 and ori <= 0.008
    assert np.allclose(body["pose"]["position"], oracle_fk(robot, body["joints"])[:3, 3])
    assert body["method"] == "dpso" and body["evaluations"] > 0


def test_solve_quaternion_tight_and_position_only(server, robot, rng):
    q = robot.random_joints(rng, 1)[0]
    T = oracle_fk(robot, q)
    from app.pose import matrix_to_quaternion
    quat = matrix_to_quaternion(T[:3, :3]).tolist()
    r = post(server, "/solve", {"position": T[:3, 3].tolist(), "quaternion": quat,
                                "tolerance": {"position": 1e-9, "orientation": 1e-9}})
    body = r.json()
    pos, ori = oracle_errors(robot, body["joints"], T[:3, 3], quaternion_to_matrix(quat))
    assert body["reached"] and pos <= 1e-9 and ori <= 1e-9
    r = post(server, "/solve", {"position": T[:3, 3].tolist()})
    body = r.json()
    pos, _ = oracle_errors(robot, body["joints"], T[:3, 3])
    assert body["reached"] and pos <= 0.005 and body["orientation_error"] == 0.0


@pytest.mark.parametrize("method", ["dpso", "dpso-paper", "pso", "jacobian"])
def test_every_method_answers_honestly(server, robot, method):
    position, rpy = TABLE3[3]
    body = post(server, "/solve", {"position": position, "rpy": rpy, "method": method,
                                   "random_seed": 2, "time_budget": 0.1}).json()
    pos, ori = oracle_errors(robot, body["joints"], position, rpy_to_matrix(rpy))
    assert body["position_error"] == pytest.approx(pos, abs=1e-9)
    assert body["reached"] == (pos <= 0.005 and ori <= 0.008)
    assert body["method"] == method


def test_unreachable_is_200_not_reached(server, robot):
    r = post(server, "/solve", {"position": [30, 0, -5], "rpy": [0, 0, 0], "time_budget": 0.05})
    assert r.status_code == 200
    body = r.json()
    assert body["reached"] is False
    q = np.array(body["joints"])
    assert np.all(q >= robot.lower) and np.all(q <= robot.upper)


def test_seed_joints_keeps_the_answer_near(server, robot, rng):
    seed = robot.random_joints(rng, 1)[0]
    T = oracle_fk(robot, seed)
    target = (T[:3, 3] + [0.004, 0, 0]).tolist()
    body = post(server, "/solve", {"position": target, "seed_joints": seed.tolist()}).json()
    assert body["reached"]
    assert np.max(np.abs(np.array(body["joints"]) - seed)) < 0.05


GOOD = {"position": [1.62, 1.62, -5.0], "rpy": [-1.57, 0.78, 0.78]}


def test_batch_chain_is_continuous(server, robot):
    """A reachable trajectory (FK of a joint-space line): chained answers never jump branch."""
    start = np.array([5.0, 0.3, -0.4, 0.8, 0.6, 0.2])
    path = [start + k * np.array([0.02, 0.01, -0.01, 0.015, 0.01, 0.02]) for k in range(40)]
    poses = [oracle_fk(robot, q) for q in path]
    targets = [{"position": T[:3, 3].tolist(), "rpy": list(map(float, _rpy(T)))} for T in poses]
    targets[0]["seed_joints"] = start.tolist()
    r = post(server, "/solve/batch", {"targets": targets, "chain": True})
    assert r.status_code == 200
    body = r.json()
    assert body["reached"] == 40
    joints = np.array([res["joints"] for res in body["results"]])
    for q, T in zip(joints, poses, strict=True):
        pos, ori = oracle_errors(robot, q, T[:3, 3], T[:3, :3])
        assert pos <= 0.005 and ori <= 0.008
    assert np.max(np.abs(np.diff(joints, axis=0))) < 0.1  # no branch jumps along the path


def _rpy(T):
    from scipy.spatial.transform import Rotation
    return Rotation.from_matrix(T[:3, :3]).as_euler("XYZ")


def test_fk(server, robot, rng):
    q = robot.random_joints(rng, 1)[0]
    body = post(server, "/fk", {"joints": q.tolist()}).json()
    T = oracle_fk(robot, q)
    assert np.allclose(body["pose"]["position"], T[:3, 3], atol=1e-12)
    assert np.allclose(rpy_to_matrix(body["pose"]["rpy"]), T[:3, :3], atol=1e-9)
    assert body["within_limits"] is True
    body = post(server, "/fk", {"joints": [1.0, 0, 0, 0, 0, 0]}).json()
    assert body["within_limits"] is False


def test_robot_health_docs(server, robot):
    body = httpx.get(server.url + "/robot").json()
    assert [j["kind"] for j in body["joints"]] == [j.kind for j in robot.joints]
    assert body["joints"][0]["flip"] is True and "intrinsic X-Y-Z" in body["conventions"]["rpy"]
    assert httpx.get(server.url + "/healthz").json()["status"] == "ok"
    spec = httpx.get(server.url + "/openapi.json").json()
    assert "/solve" in spec["paths"] and "/solve/batch" in spec["paths"]
    assert "examples" in json.dumps(spec["components"]["schemas"]["SolveRequest"])
    assert httpx.get(server.url + "/docs").status_code == 200


def _metric(server, line_start: str) -> float:
    """The value of the sample whose line starts with `line_start` (0 when absent)."""
    for line in HTTP.get(server.url + "/metrics").text.splitlines():
        if line.startswith(line_start + " "):
            return float(line.split()[-1])
    return 0.0


def test_metrics_count_solves_requests_and_samples(server):
    solves = 'dpso_solve_seconds_count{method="dpso",source="rest"}'
    requests = 'dpso_http_requests_total{route="/solve",status="200"}'
    samples = 'dpso_teleop_samples_total{outcome="received"}'
    before = {name: _metric(server, name) for name in (solves, requests, samples)}
    post(server, "/solve", GOOD)
    post(server, "/solve", GOOD)
    pad = Pad(server)
    try:
        for _ in range(3):
            pad.sample()
    finally:
        pad.close()
    assert _metric(server, solves) == before[solves] + 2
    assert _metric(server, requests) == before[requests] + 2
    assert _metric(server, samples) == before[samples] + 3
    assert _metric(server, 'dpso_active_clients{role="operator"}') == 0  # the pad has left


def test_metrics_name_every_route_by_its_template(server):
    """The routes Starlette adds itself and the answers given before routing (a 413) are
    counted under their route, not as "unmatched"; only a path no route has is."""
    counted = {'dpso_http_requests_total{route="/openapi.json",status="200"}':
               lambda: httpx.get(server.url + "/openapi.json"),
               'dpso_http_requests_total{route="/solve",status="413"}':
               lambda: httpx.post(server.url + "/solve", content=b"x" * (2 << 20),
                                  headers={"content-type": "application/json"}),
               'dpso_http_requests_total{route="/docs",status="200"}':
               lambda: httpx.get(server.url + "/docs"),
               'dpso_http_requests_total{route="unmatched",status="404"}':
               lambda: httpx.get(server.url + "/no-such-page")}
    for name, request in counted.items():
        before = _metric(server, name)
        request()
        assert _metric(server, name) == before + 1, name


def test_full_queue_answers_503_with_retry_after():
    slow = {"position": [40, 0, -5], "rpy": [0, 0, 0], "time_budget": 0.6}
    with live_server(workers=1) as srv:
        capacity = srv.station.pool.capacity
        with concurrent.futures.ThreadPoolExecutor(capacity + 6) as ex:
            futures = [ex.submit(httpx.post, srv.url + "/solve", json=slow, timeout=60)
                       for _ in range(capacity + 6)]
            responses = [f.result() for f in futures]
        codes = [r.status_code for r in responses]
        assert codes.count(200) >= 1 and codes.count(503) >= 1, codes
        assert set(codes) <= {200, 503}
        assert all(r.headers.get("retry-after") == "1" for r in responses if r.status_code == 503)
        assert 'dpso_solver_queue_rejected_total' in httpx.get(srv.url + "/metrics").text
