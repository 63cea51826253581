"""Hostile input on REST never gets a 5xx, a hang or unbounded work (real uvicorn servers).

Each case here was measured on the code before the hardening: 500s from 1e155 and from a
5e-324 s budget, null joints, "reached" at a 1e308 m tolerance, batches that ran for hours after
their client had gone and survived SIGTERM, a 200 MB body read into memory.
"""

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
from browser_support import BROWSER_ARGS, CHROMIUM, TEST_HOOKS, without_3d_view
from live_server import HTTP, free_port

from app import ik
from app.client import wait_answering
from app.ik import Cancel, SolveError, SolveOptions
from app.ik.base import Attempt, Problem
from app.ik.dpso import solve_dpso
from app.ik.dpso_paper import MAX_PARTICLES, particle_count
from app.pose import Target
from app.server import guards, rest

pytestmark = pytest.mark.e2e  # a real server (tests/live_server.py) or process

GOOD = {"position": [1.62, 1.62, -5.0], "rpy": [-1.57, 0.78, 0.78]}
UNREACHABLE = {"position": [40.0, 0.0, -5.0], "rpy": [0.0, 0.0, 0.0], "time_budget": 10.0}
REPO = Path(__file__).resolve().parents[1]



@pytest.fixture(scope="module")
def server(local_server):
    """A station in this process: these tests read its solver pool's queue."""
    return local_server


def post(server, path, body, **kwargs):
    return HTTP.post(server.url + path, json=body, timeout=kwargs.pop("timeout", 30), **kwargs)


def eventually(condition, timeout: float = 5.0) -> bool:
    """Poll condition() until it holds (True) or `timeout` seconds pass (False)."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


def idle(server, timeout: float = 5.0) -> bool:
    """No solve running or queued, within `timeout` s."""
    return eventually(lambda: server.station.pool.pending == 0, timeout)


@contextlib.contextmanager
def open_request(server, path: str, body: dict):
    """A POST sent on a raw connection that stays open, unanswered, until the block ends; then
    the client is gone."""
    data = json.dumps(body).encode()
    with socket.create_connection(("127.0.0.1", server.port)) as sock:
        sock.sendall(b"POST %s HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
                     b"Content-Length: %d\r\n\r\n%s" % (path.encode(), len(data), data))
        yield


# ----- bounds and strict numbers -----------------------------------------------------------------
@pytest.mark.parametrize("patch, field", [
    ({"position": [1e155, 0, 0]}, "position.0"),
    ({"position": [1e308, 0, 0], "method": "jacobian"}, "position.0"),
    ({"time_budget": 5e-324, "method": "pso"}, "time_budget"),
    ({"time_budget": 5e-324, "method": "dpso-paper"}, "time_budget"),
    ({"time_budget": 10.5}, "time_budget"),
    ({"tolerance": {"position": 1e308}}, "tolerance.position"),
    ({"tolerance": {"position": 1e-13}}, "tolerance.position"),
    ({"tolerance": {"orientation": 3.2}}, "tolerance.orientation"),
    ({"rpy": [0, 1e6, 0]}, "rpy.1"),
    ({"rpy": None, "quaternion": [1e-200, 0, 0, 0]}, "quaternion"),
    ({"rpy": None, "quaternion": [1e308, 1e308, 0, 0]}, "quaternion.0"),
    ({"seed_joints": [5, 0, 0, 0, 0, 1e300]}, "seed_joints.5"),
    ({"random_seed": 2**63}, "random_seed"),
    # strict numbers: no strings, no booleans, no floats for integers
    ({"position": ["1", 0, -5]}, "position.0"),
    ({"position": [True, 0, -5]}, "position.0"),
    ({"time_budget": "0.1"}, "time_budget"),
    ({"tolerance": {"orientation": False}}, "tolerance.orientation"),
    ({"random_seed": 1.5}, "random_seed"),
    ({"random_seed": "7"}, "random_seed"),
    ({"method": 1}, "method"),
])
def test_out_of_range_or_loose_numbers_are_422_naming_the_field(server, patch, field):
    r = post(server, "/solve", {**GOOD, **patch})
    assert r.status_code == 422, r.text
    assert r.json()["detail"].startswith(field)


def test_ints_are_numbers_and_errors_do_not_echo_huge_input(server):
    r = post(server, "/solve", {"position": [1, 2, -5], "time_budget": 1, "random_seed": 3})
    assert r.status_code == 200 and np.all(np.isfinite(r.json()["joints"]))
    r = post(server, "/solve", {**GOOD, "method": "x" * 100_000})
    assert r.status_code == 422 and "method" in r.json()["detail"] and len(r.content) < 2000
    assert post(server, "/solve/batch", {"targets": [GOOD], "chain": 1}).status_code == 422
    assert post(server, "/fk", {"joints": ["5", 0, 0, 0, 0, 0]}).status_code == 422


@pytest.mark.parametrize("raw", [
    b'{"position": [' + b"1" * 5000 + b", 0, -5]}",  # an int past Python's 4300-digit limit
    b"[" * 100_000 + b"]" * 100_000,  # nested past the recursion limit
    b'\xff\xfe{"position": [1, 0, -5]}',  # not UTF-8
    b'{"position": [1, 0, -5]',
    b'{"position": [1, 0, -5]} trailing',
], ids=["long-int", "deep", "not-utf8", "truncated", "trailing"])
@pytest.mark.parametrize("path", ["/solve", "/solve/batch", "/fk"])
def test_unparseable_bodies_are_422_with_a_detail(server, path, raw):
    r = HTTP.post(server.url + path, content=raw, timeout=30,
                   headers={"content-type": "application/json"})
    assert r.status_code == 422, r.text
    assert r.json()["detail"].startswith("request: the body is not")


# ----- the solvers: root causes and the finite guarantee -----------------------------------------
def test_eq13_never_divides_by_an_underflowed_budget():
    assert particle_count(6, 5e-324, 0.005) == MAX_PARTICLES
    assert particle_count(6, 0.25, 0.005) == 48  # the paper's N


def test_dpso_keeps_a_candidate_when_every_error_is_infinite(robot):
    """Its best used to stay None (500) when pos + ori overflowed; ik.solve now refuses such
    targets, so the solver is called directly."""
    problem = Problem(robot, Target.build([1e155, 0, 0]), SolveOptions(time_budget=0.01))
    attempt = solve_dpso(problem, problem.options.random_state(), time.perf_counter() + 0.01)
    assert attempt.joints is not None and np.all(np.isfinite(attempt.joints))


def test_ik_solve_refuses_far_targets_and_loose_options(robot):
    with pytest.raises(SolveError, match="position"):
        ik.solve(robot, Target.build([1001, 0, -5]))
    for options in ({"tolerance_position": 1.5}, {"tolerance_orientation": 3.2},
                    {"time_budget": 5e-5}):
        with pytest.raises(SolveError, match=next(iter(options))):
            SolveOptions(**options)


@pytest.mark.parametrize("seed", [None, [5.0, 0.1, 0.2, 0.3, 0.4, 0.5]])
def test_ik_solve_answers_finite_joints_when_a_method_does_not(robot, monkeypatch, seed):
    monkeypatch.setitem(ik.METHODS, "diverges",
                        lambda problem, rng, deadline: Attempt(np.full(robot.dof, np.nan), {}, 0))
    result = ik.solve(robot, Target.build(GOOD["position"], GOOD["rpy"]), "diverges",
                      SolveOptions(seed_joints=seed))
    fallback = 0.5 * (robot.lower + robot.upper) if seed is None else seed
    np.testing.assert_allclose(result.joints, fallback)
    assert result.reached is False and np.isfinite(result.position_error)


@pytest.mark.parametrize("method", ["dpso", "dpso-paper", "pso"])  # jacobian has no rounds (~1 ms)
def test_a_cancelled_solve_stops_after_its_first_round(robot, method):
    cancel = Cancel()
    cancel.set("test")
    target = Target.build(UNREACHABLE["position"], UNREACHABLE["rpy"])
    result = ik.solve(robot, target, method, SolveOptions(time_budget=10, cancel=cancel))
    swarm_steps = {k: v for k, v in result.iterations.items() if k in ("pso", "pso1", "pso2")}
    assert all(v == 0 for v in swarm_steps.values()), result.iterations
    assert result.iterations.get("rounds", 1) == 1 and np.all(np.isfinite(result.joints))
    assert cancel.reason == "test"


# ----- body limit ---------------------------------------------------------------------------------
def raw_exchange(port: int, head: bytes, chunks: tuple[bytes, ...] = ()) -> bytes:
    """Send head and chunks on a fresh connection, then read until the server closes it; a
    server that waited for more body would hit the 10 s socket timeout instead."""
    with socket.create_connection(("127.0.0.1", port), timeout=10) as sock:
        sock.sendall(head)
        for chunk in chunks:
            sock.sendall(chunk)
        data = b""
        while piece := sock.recv(65536):
            data += piece
        return data


def test_a_declared_oversize_body_is_413_before_any_is_sent(server):
    reply = raw_exchange(server.port, b"POST /solve HTTP/1.1\r\nHost: x\r\n"
                                      b"Content-Type: application/json\r\n"
                                      b"Content-Length: 200000000\r\n\r\n")
    assert reply.startswith(b"HTTP/1.1 413") and b'"detail"' in reply


def test_a_chunked_body_is_413_once_past_the_limit(server):
    """1 MiB + 1 byte in chunks, and the body never ends (its last chunk not even closed): the
    server answers anyway. (Nothing is sent past the limit: bytes the server never reads would
    make its close a reset that could swallow the answer.)"""
    block = b" " * 65536
    full = b"%x\r\n%s\r\n" % (len(block), block)
    chunks = (*[full] * (guards.MAX_BODY_BYTES // len(block)), b"1\r\n ")
    reply = raw_exchange(server.port, b"POST /solve HTTP/1.1\r\nHost: x\r\n"
                                      b"Content-Type: application/json\r\n"
                                      b"Transfer-Encoding: chunked\r\n\r\n", chunks)
    assert reply.startswith(b"HTTP/1.1 413") and b'"detail"' in reply


def test_bodies_up_to_the_limit_are_read_chunked_or_not(server):
    body = httpx.Request("POST", "/", json=GOOD).content
    padded = body + b" " * (guards.MAX_BODY_BYTES - len(body))
    headers = {"content-type": "application/json"}
    assert httpx.post(server.url + "/solve", content=padded, headers=headers).status_code == 200
    r = httpx.post(server.url + "/solve", content=padded + b" ", headers=headers)
    assert r.status_code == 413 and "detail" in r.json()
    chunked = httpx.post(server.url + "/solve", content=iter([padded[:1000], padded[1000:]]),
                         headers=headers)
    assert chunked.status_code == 200 and chunked.json()["reached"]


# ----- security headers -----------------------------------------------------------------------------
@pytest.mark.parametrize("path, policy", [
    ("/", guards.PAGE_CSP), ("/observer", guards.PAGE_CSP), ("/static/style.css", guards.PAGE_CSP),
    ("/healthz", guards.PAGE_CSP), ("/viser/", guards.VISER_CSP), ("/docs", guards.DOCS_CSP),
    ("/redoc", guards.DOCS_CSP)])
def test_security_headers(server, path, policy):
    r = httpx.get(server.url + path, timeout=10)
    assert r.status_code == 200
    twin = f"http://localhost:{server.port}"  # the 3D view's second site (127.0.0.1 <-> localhost)
    assert r.headers["content-security-policy"] == policy.format(frames=twin)
    assert "default-src 'self'" in policy and "frame-ancestors 'self'" in policy
    assert "unsafe" not in policy or path == "/viser/" or policy == guards.DOCS_CSP
    assert r.headers["x-content-type-options"] == "nosniff"
    assert r.headers["referrer-policy"] == "no-referrer"


@pytest.mark.skipif(not os.path.exists(CHROMIUM), reason=f"{CHROMIUM} is not installed")
def test_the_pages_work_under_their_policy(server):
    """No CSP violation on the console and the observer page: their scripts run, and the
    console's token field does not reload the page on Enter. (The viser
    iframe is not loaded here; tests/test_browser.py checks that it renders under its policy.)"""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=BROWSER_ARGS)
        try:
            for path in ("/", "/observer"):
                page = browser.new_page()
                page.add_init_script(TEST_HOOKS)
                without_3d_view(page)
                violations: list[str] = []
                page.on("console", lambda m, v=violations: v.append(m.text)
                        if "Content Security Policy" in m.text else None)
                page.goto(server.url + path)
                assert page.evaluate("typeof window.__teleop") == "object"
                if path == "/":
                    page.evaluate("window.__notReloaded = true")
                    page.press("#token", "Enter")
                    page.wait_for_timeout(300)
                    assert page.evaluate("window.__notReloaded === true")
                assert not violations, (path, violations)
                page.close()
        finally:
            browser.close()


# ----- batches: a time cap, cancellation, their own lane -----------------------------------------
def test_a_batch_stops_at_its_time_cap(server, robot, monkeypatch):
    monkeypatch.setattr(rest, "BATCH_TIME_CAP", 1.0)
    r = post(server, "/solve/batch", {"targets": [UNREACHABLE] * 5}, timeout=20)
    assert r.status_code == 200
    body = r.json()
    assert body["complete"] is False and "time cap of 1 s" in body["detail"]
    assert len(body["results"]) < 5
    for result in body["results"]:
        q = np.array(result["joints"])
        assert np.all(np.isfinite(q)) and np.all(q >= robot.lower) and np.all(q <= robot.upper)
    assert idle(server)
    monkeypatch.undo()  # the next batch under the usual cap (1 s of a loaded machine is little)
    done = post(server, "/solve/batch", {"targets": [GOOD] * 3}).json()
    assert done["complete"] is True and done["detail"] is None and done["reached"] == 3


@pytest.mark.parametrize("path, body", [("/solve", UNREACHABLE),
                                        ("/solve/batch", {"targets": [UNREACHABLE] * 20})])
def test_the_work_stops_when_the_client_disconnects(server, path, body):
    """10 s (or 200 s) of solving, abandoned: the thread is free again at once."""
    assert idle(server)
    with open_request(server, path, body):
        assert eventually(lambda: server.station.pool.pending == 1)
    assert idle(server), "the solve kept running after its client left"


def test_solve_answers_while_batches_fill_their_lane(server):
    assert idle(server)
    slow = {"targets": [UNREACHABLE] * 20}  # 200 s of work each, cut at the 30 s cap
    # The batch lane with workers=2: one batch running, one queued.
    with open_request(server, "/solve/batch", slow), open_request(server, "/solve/batch", slow):
        assert eventually(lambda: server.station.pool.pending == 2)
        r = post(server, "/solve", GOOD, timeout=10)
        assert r.status_code == 200 and r.json()["reached"]
        assert server.station.pool.pending == 2  # answered while both batches were there
        full = post(server, "/solve/batch", {"targets": [GOOD]}, timeout=10)
        assert full.status_code == 503 and full.headers["retry-after"] == "1"
    assert idle(server)


# ----- SIGTERM ---------------------------------------------------------------------------------------

def test_sigterm_mid_batch_exits_within_5_s(tmp_path):
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    with open(tmp_path / "serve.log", "wb") as log:
        proc = subprocess.Popen([sys.executable, "-m", "app", "serve", "--port", str(port),
                                 "--operator-token", "t"], cwd=REPO, stdout=log, stderr=log)
    try:
        assert wait_answering(url + "/healthz", 60), "the server did not start"
        replies: list = []
        batch = threading.Thread(target=lambda: replies.append(httpx.post(
            url + "/solve/batch", json={"targets": [UNREACHABLE] * 50}, timeout=30)))
        batch.start()
        assert eventually(lambda: httpx.get(url + "/healthz", timeout=5).json()["solver_queue"])
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=5)
        assert proc.returncode in (0, -signal.SIGTERM)
        batch.join(timeout=5)
        assert replies and replies[0].status_code == 503, (tmp_path / "serve.log").read_text()
        assert replies[0].headers["retry-after"] == "1"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
