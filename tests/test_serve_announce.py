"""`serve` prints the station's URLs only once the station answers (issue 19: a URL printed
before that was opened onto "connection refused"), and only the station's (viser's own banner,
with its private port, is silenced)."""

from __future__ import annotations

import contextlib
import io
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from types import SimpleNamespace
from typing import ClassVar

import pytest
from live_server import HTTP, station_process

from app.server import run
from app.server.app import _viser_server


class _Health(BaseHTTPRequestHandler):
    answers: ClassVar[list[str]] = []

    def do_GET(self) -> None:
        self.answers.append(self.path)
        self.send_response(200 if self.path == "/healthz" else 404)
        self.end_headers()
        self.wfile.write(b'{"status": "ok"}')

    def log_message(self, *args) -> None:
        pass


def _announced(server: SimpleNamespace, base: str) -> str:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        run._announce_when_up(server, base, ["console: x", "observers: y"])
    return out.getvalue()


def test_the_urls_are_printed_once_the_station_answers():
    httpd = ThreadingHTTPServer(("127.0.0.1", 0), _Health)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    try:
        base = f"http://127.0.0.1:{httpd.server_address[1]}"
        assert _announced(SimpleNamespace(started=True, should_exit=False), base) == \
            "console: x\nobservers: y\n"
        assert _Health.answers == ["/healthz"]
    finally:
        httpd.shutdown()
        httpd.server_close()


def test_nothing_is_printed_for_a_station_that_stops_before_it_answers():
    # should_exit before it started: the loop ends without a request or a line
    assert _announced(SimpleNamespace(started=False, should_exit=True), "http://127.0.0.1:9") == ""


def test_viser_prints_no_url_of_its_own(capsys):
    server = _viser_server()
    try:
        out = capsys.readouterr().out
        assert str(server.get_port()) not in out and "http://" not in out
    finally:
        server.stop()


@pytest.mark.e2e
def test_the_access_log_has_a_line_per_request_unless_it_is_turned_off():
    """uvicorn's line per request (on by default; `--no-access-log` / DPSO_ACCESS_LOG=false
    for replicas behind a proxy that logs them: it is ~0.06 ms of a /solve round trip)."""
    for env, logged in (({}, True), ({"DPSO_ACCESS_LOG": "false"}, False)):
        with station_process(env=env) as station:
            assert HTTP.get(station.url + "/robot").status_code == 200
            assert HTTP.get(station.url + "/healthz").status_code == 200
            text = station.log.read_text()  # written before the answer went out
        assert ('"GET /robot HTTP/1.1" 200' in text) == logged, text[-2000:]
        assert "Application startup complete" in text  # the rest of the log is there either way
