"""The REST client's HTTP: `wait_answering`, what every station start in the tests and
benchmarks waits on (True once the address answers 200, False soon when nothing answers in time
or the process it waits for has died, not fooled by another answer), and the one verifying TLS
context every client shares unless its caller sets TLS itself."""

from __future__ import annotations

import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest
from live_server import free_port

from app.client import StationClient, _default_tls, _http_args, wait_answering


class _Answers(BaseHTTPRequestHandler):
    """200 on /ok, 503 elsewhere."""

    def do_GET(self) -> None:
        self.send_response(200 if self.path == "/ok" else 503)
        self.send_header("content-length", "0")
        self.end_headers()

    def log_message(self, *args: object) -> None:
        pass


@pytest.fixture
def server():
    httpd = ThreadingHTTPServer(("127.0.0.1", 0), _Answers)
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{httpd.server_address[1]}"
    finally:
        httpd.shutdown()
        httpd.server_close()
        thread.join(timeout=5)


def test_an_address_that_answers_200_is_ready(server) -> None:
    assert wait_answering(server + "/ok", 5.0)


def test_an_answer_other_than_200_is_waited_past_until_the_deadline(server) -> None:
    start = time.monotonic()
    assert not wait_answering(server + "/busy", 0.5)
    assert 0.5 <= time.monotonic() - start < 3.0


def test_nothing_listening_is_not_ready_by_the_deadline() -> None:
    start = time.monotonic()
    assert not wait_answering(f"http://127.0.0.1:{free_port()}/healthz", 0.5)
    assert 0.5 <= time.monotonic() - start < 3.0


def test_a_dead_process_ends_the_wait_at_once() -> None:
    start = time.monotonic()
    assert not wait_answering(f"http://127.0.0.1:{free_port()}/healthz", 30.0, lambda: False)
    assert time.monotonic() - start < 1.0


def test_clients_share_one_verifying_context_built_once() -> None:
    shared = _http_args({})["verify"]
    assert shared is _default_tls() and shared.verify_mode.name == "CERT_REQUIRED"
    assert _http_args({"headers": {"x": "1"}})["verify"] is shared


@pytest.mark.parametrize("tls", [{"verify": False}, {"cert": "client.pem"}, {"trust_env": False}])
def test_a_callers_own_tls_settings_are_kept(tls) -> None:
    assert _http_args(dict(tls)) == tls


@pytest.mark.parametrize("tls", [{}, {"verify": False}])
def test_a_client_talks_to_a_server_with_either_context(server, tls) -> None:
    with StationClient(server, **tls) as client:
        assert client._http.get("/ok").status_code == 200
