"""`python -m app bench scale`: docker/compose.yaml's scale-out, run on loopback for real.

Docker cannot run here, so the same pieces run as processes: nginx (the Debian package) with
docker/nginx.conf rendered for 127.0.0.1 (its upstreams the replicas' and the station's ports,
its pid, logs and temp files in a scratch directory), N `serve --api-only` replicas and the
station. Three runs of POST /solve from concurrent clients (`teleop.load_level`):
- one replica directly (the baseline),
- through nginx over every replica,
- through nginx while one replica is killed (SIGKILL) a third of the way in: nginx's
  `proxy_next_upstream` sends a dead replica's requests to the next, so none may fail (a 503
  with Retry-After is not a failure: it sheds load when every queue is full, as documented).
Then, through nginx, the station's own routes (its /healthz says `station`). Everything started
is stopped by its PID at the end, also on failure.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path

import httpx

from app.bench.common import table
from app.bench.teleop import load_level, solve_bodies, station_process
from app.client import wait_answering
from app.errors import DpsoError
from app.robot import Robot

NGINX_CONF = Path(__file__).resolve().parents[2] / "docker" / "nginx.conf"
REPLICA_UPSTREAM = re.compile(r"server api:8000([^;]*);")  # its parameters kept per replica
STATION_UPSTREAM = "server station:8000;"
LISTEN = "listen 80;"
REPLICA_WORKERS = 1  # solver threads per replica: N replicas share this machine's cores
START_WITHIN = 20.0  # s for nginx to answer


class ScaleError(DpsoError):
    """The scale-out run cannot start (no nginx, no docker/nginx.conf, a changed config)."""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def render(conf: str, replicas: list[int], station: int, listen: int, prefix: Path) -> str:
    """docker/nginx.conf for loopback: the replicas' and the station's ports for Docker's
    names, 127.0.0.1:`listen` for port 80, and the files nginx writes under `prefix`."""
    for needle in (STATION_UPSTREAM, LISTEN, "http {"):
        if needle not in conf:
            raise ScaleError(f"docker/nginx.conf has no {needle!r} to render for loopback")
    if not REPLICA_UPSTREAM.search(conf):
        raise ScaleError("docker/nginx.conf has no 'server api:8000 ...;' to render for loopback")
    conf = REPLICA_UPSTREAM.sub(lambda m: "\n        ".join(
        f"server 127.0.0.1:{port}{m.group(1)};" for port in replicas), conf)
    conf = conf.replace(STATION_UPSTREAM, f"server 127.0.0.1:{station};")
    conf = conf.replace(LISTEN, f"listen 127.0.0.1:{listen};")
    temp = "".join(f"    {kind}_temp_path {prefix}/{kind};\n"
                   for kind in ("client_body", "proxy", "fastcgi", "uwsgi", "scgi"))
    conf = conf.replace("http {", f"http {{\n    access_log off;\n{temp}", 1)
    return f"pid {prefix}/nginx.pid;\nerror_log {prefix}/error.log warn;\n{conf}"


@contextlib.contextmanager
def nginx(conf: str, port: int) -> Iterator[str]:
    """nginx in the foreground on `conf` (in a scratch prefix); its URL; stopped by its PID."""
    binary = shutil.which("nginx") or ("/usr/sbin/nginx" if Path("/usr/sbin/nginx").exists()
                                       else None)
    if binary is None:
        raise ScaleError("nginx is not installed (Debian: apt-get install nginx)")
    with tempfile.TemporaryDirectory(prefix="dpso-nginx-") as prefix:
        path = Path(prefix) / "nginx.conf"
        path.write_text(conf.replace("{prefix}", prefix))
        proc = subprocess.Popen([binary, "-p", prefix, "-c", str(path), "-g", "daemon off;"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        url = f"http://127.0.0.1:{port}"
        try:
            if not wait_answering(url + "/nginx-health", START_WITHIN, lambda: proc.poll() is None):
                if proc.poll() is not None:
                    raise ScaleError(f"nginx exited: {proc.stderr.read().decode()[-2000:]}")
                raise ScaleError(f"nginx did not answer within {START_WITHIN:.0f} s")
            yield url
        finally:
            if proc.poll() is None:
                os.kill(proc.pid, signal.SIGQUIT)  # graceful: finish the requests in flight
                try:
                    proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    os.kill(proc.pid, signal.SIGKILL)
                    proc.wait(timeout=10)


def scale_figures(robot: Robot, robot_file: str | None, replicas: int, clients: int,
                  seconds: float) -> dict:
    """The three runs' figures (see the module's docstring)."""
    if not NGINX_CONF.exists():
        raise ScaleError(f"{NGINX_CONF} is missing: run from a checkout of the repository")
    bodies = solve_bodies(robot)
    with contextlib.ExitStack() as stack:
        started = [stack.enter_context(station_process(
            robot_file, ("--api-only", "--workers", str(REPLICA_WORKERS))))
            for _ in range(replicas)]
        station = stack.enter_context(station_process(robot_file))
        port = _free_port()
        conf = render(NGINX_CONF.read_text(), [s.port for s in started], station.port, port,
                      Path("{prefix}"))  # nginx() puts its scratch directory there
        proxy = stack.enter_context(nginx(conf, port))
        direct = asyncio.run(load_level(started[0].url, bodies, clients, seconds))
        spread = asyncio.run(load_level(proxy, bodies, clients, seconds))
        victim = started[-1].process
        timer = threading.Timer(seconds / 3, victim.kill)
        timer.start()
        try:
            failover = asyncio.run(load_level(proxy, bodies, clients, seconds))
        finally:
            timer.cancel()
        killed = victim.poll() is not None
        health = httpx.get(proxy + "/healthz", timeout=5).json()
    return {"replicas": replicas, "replica_workers": REPLICA_WORKERS, "clients": clients,
            "seconds": seconds, "cores": os.cpu_count(), "load_1min": os.getloadavg()[0],
            "direct": direct, "nginx": spread, "failover": {**failover, "replica_killed": killed},
            "throughput_ratio": spread["throughput"] / direct["throughput"],
            "through_nginx_role": health.get("role")}


def report(f: dict) -> str:
    rows = [[name, str(r["requests"]), f"{r['throughput']:.0f}", f"{r['median_ms']:.2f}",
             f"{r['p99_ms']:.2f}", json.dumps(r["codes"])]
            for name, r in (("one replica, directly", f["direct"]),
                            (f"nginx over {f['replicas']} replicas", f["nginx"]),
                            ("nginx, one replica killed a third in", f["failover"]))]
    failed = sum(n for code, n in f["failover"]["codes"].items() if int(code) not in (200, 503))
    shed = f["failover"]["codes"].get(503, f["failover"]["codes"].get("503", 0))
    return "\n".join([
        f"# Scale-out on loopback: nginx (docker/nginx.conf) over {f['replicas']} api-only "
        f"replicas ({f['replica_workers']} solver thread each) and the station", "",
        f"POST /solve on random reachable targets, {f['clients']} concurrent clients for "
        f"{f['seconds']:g} s a run, on {f['cores']} cores (load {f['load_1min']:.2f}; the "
        "clients and nginx share them):", "",
        table(["run", "requests", "req/s", "median ms", "p99 ms", "status codes"], rows), "",
        f"Through nginx: {f['throughput_ratio']:.2f}x one replica's throughput. Failover: "
        f"replica killed: {f['failover']['replica_killed']}; failed requests: {failed} (and "
        f"{shed} shed with 503 and Retry-After: every replica's queue was full). The "
        f"station's routes through nginx: /healthz says {f['through_nginx_role']!r}."])


def run_scale_bench(args: argparse.Namespace, robot: Robot) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.replicas < 2:
        raise ScaleError("--replicas must be at least 2 (one is killed in the failover run)")
    figures = scale_figures(robot, args.robot, args.replicas, 8, 3.0 if args.quick else 10.0)
    text = report(figures)
    print(text)
    (out / "scale.md").write_text(text + "\n")
    (out / "scale.json").write_text(json.dumps(figures, indent=2))
    return 0
