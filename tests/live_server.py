"""Real stations for the end-to-end tests: `station_process`, `python -m app serve` as a process
of its own (the session's shared station: its control loop shares no GIL with the tests'
clients), and `live_server`, uvicorn with the real app in a thread of the test process (for the
tests that read or patch the station's objects: its session, scene, pool or solver)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
from contextlib import contextmanager
from pathlib import Path

import httpx
import uvicorn

from app.client import TeleopClient, wait_answering
from app.config import Settings
from app.robot import paper_robot
from app.server.app import create_app
from app.server.run import WS_PER_MESSAGE_DEFLATE

TOKEN = "test-operator-token"
# The kernels are compiled before any test (conftest); this leaves room for a loaded CI box.
START_WITHIN = 120.0
# One client for the tests' plain requests: each new httpx client builds an SSL context (~40 ms
# of CPU). No kept-alive connections: each request its own, as a new client's was, so none
# outlives the server it went to.
HTTP = httpx.Client(limits=httpx.Limits(max_keepalive_connections=0))


def loopback_socket() -> socket.socket:
    """A socket bound to a free loopback port (the system picks it)."""
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    return s


def free_port() -> int:
    """A port free now, for a process that binds it itself (another may take it meanwhile)."""
    with loopback_socket() as s:
        return s.getsockname()[1]


def wait_healthy(port: int, alive=lambda: True) -> None:
    """Until GET /healthz answers 200 (or START_WITHIN passes, or `alive()` turns False)."""
    if not wait_answering(f"http://127.0.0.1:{port}/healthz", START_WITHIN, alive):
        if not alive():
            raise RuntimeError("the station failed at start-up (see its log)")
        raise RuntimeError(f"the station did not start within {START_WITHIN:.0f} s")


class Endpoint:
    """A running station's addresses, and its session's state as any client reads it."""

    def __init__(self, port: int) -> None:
        self.port = port
        self.url = f"http://127.0.0.1:{port}"
        self.ws_url = f"ws://127.0.0.1:{port}"

    def state(self) -> dict:
        """The session's state now, in its wire form: an observer's welcome carries it."""
        with TeleopClient(self.url, "observer") as observer:
            return observer.first.state.model_dump(mode="json")


class LiveServer(Endpoint):
    def __init__(self, app, port: int) -> None:
        super().__init__(port)
        self.app = app

    @property
    def station(self):
        return self.app.state.station


class StationProcess(Endpoint):
    def __init__(self, process: subprocess.Popen, port: int, log: Path) -> None:
        super().__init__(port)
        self.process, self.log = process, log


@contextmanager
def station_process(token: str = TOKEN, env: dict[str, str] | None = None):
    """`python -m app serve` on a free port with a fresh state directory (so it starts latched)
    and no recording, `env` its extra settings (`DPSO_...`); stopped by its PID at the end,
    killed if SIGTERM is not enough."""
    with tempfile.TemporaryDirectory(prefix="dpso-test-station-") as state:
        port, log = free_port(), Path(state) / "station.log"
        env = {**os.environ, "DPSO_RECORDING__ENABLED": "false", "PYTHONUNBUFFERED": "1",
               **(env or {})}
        with log.open("w") as out:
            proc = subprocess.Popen([sys.executable, "-m", "app", "serve", "--port", str(port),
                                     "--operator-token", token, "--state-dir", f"{state}/state"],
                                    stdout=out, stderr=subprocess.STDOUT, env=env)
        try:
            try:
                wait_healthy(port, lambda: proc.poll() is None)
            except RuntimeError as exc:
                raise RuntimeError(f"{exc}; its log:\n{log.read_text()[-4000:]}") from None
            yield StationProcess(proc, port, log)
        finally:
            if proc.poll() is None:
                os.kill(proc.pid, signal.SIGTERM)
                try:
                    proc.wait(timeout=15)
                except subprocess.TimeoutExpired:
                    os.kill(proc.pid, signal.SIGKILL)
                    proc.wait(timeout=15)


def station_settings(token: str | None = TOKEN, **fields) -> Settings:
    """Settings from these fields and the defaults only (the environment is not read); no state
    directory unless one is given, so a test station starts latched and remembers nothing."""
    return Settings.model_validate({"operator_token": token, "state_dir": None, **fields})


@contextmanager
def live_server(robot=None, token: str = TOKEN, access=None, **fields):
    app = create_app(robot or paper_robot(), station_settings(token, **fields), access)
    # uvicorn serves on a socket bound here: a port only picked here (free_port) could be taken
    # by another worker's station before uvicorn bound it (a run of make test saw "address
    # already in use" on the restart of test_an_unlatched_restart_comes_back...).
    sock = loopback_socket()
    port = sock.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning",
                                           ws_max_size=1 << 20, ws_ping_interval=2.0,
                                           ws_ping_timeout=2.0,
                                           ws_per_message_deflate=WS_PER_MESSAGE_DEFLATE))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    try:
        wait_healthy(port, thread.is_alive)
        yield LiveServer(app, port)
    finally:
        server.should_exit = True
        thread.join(timeout=10)
        sock.close()
