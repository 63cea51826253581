"""`python -m app bench teleop` and `python -m app bench load`: the station under traffic.

The station runs as its own process (`python -m app serve` on a free 127.0.0.1 port), exactly as
an operator would start it; the clients here talk to it over real sockets. Every loop is bounded
in count and time and the server is stopped at the end.

teleop: a 60 Hz gamepad stream along a path through the workspace (rate mode, deadman held):
  per-sample server latency (receipt -> state broadcast, measured by the server), round trip,
  largest joint step per sample; then rising sample rates to find the highest one sustained with
  a round-trip p99 <= 16 ms.
load: POST /solve from 1..8 concurrent clients on random reachable targets: throughput, latency,
  503s.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import socket
import subprocess
import sys
import time
from contextlib import asynccontextmanager, contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.client import AsyncStationClient, AsyncTeleopClient, StationError, wait_answering
from app.pose import matrix_to_quaternion
from app.robot import Robot
from app.wire.teleop import Welcome

TOKEN = "bench-operator-token"
DEADMAN, ESTOP = 4, 1
RATES = (60, 120, 250, 500, 750, 1000, 1500, 2000)
P99_BUDGET_MS = 16.0
LOOP_SECONDS = 6.0


@dataclass
class Station:
    """A station process the benchmark started: its URL and the process itself."""

    url: str
    process: subprocess.Popen
    port: int


@contextmanager
def station_process(robot_file: str | None, extra_args: tuple[str, ...] = (),
                    stderr=subprocess.DEVNULL, port: int | None = None,
                    launcher: tuple[str, ...] = ("-m", "app")):
    """Start `python -m app serve` on a free port (state in a fresh directory unless
    `extra_args` says otherwise) and stop it afterwards. `launcher`: what runs instead of
    `-m app` (a fault injector, `app.bench.inject`)."""
    import tempfile

    if port is None:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
    state = tempfile.TemporaryDirectory(prefix="dpso-bench-state-")
    cmd = [sys.executable, *launcher, "serve", "--port", str(port), "--operator-token", TOKEN]
    if "--state-dir" not in extra_args:
        cmd += ["--state-dir", state.name]
    if robot_file:
        cmd += ["--robot", robot_file]
    proc = subprocess.Popen([*cmd, *extra_args], stdout=subprocess.DEVNULL, stderr=stderr,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    url = f"http://127.0.0.1:{port}"
    try:
        if not wait_answering(url + "/healthz", 120, lambda: proc.poll() is None, every=0.1):
            if proc.poll() is not None:
                raise RuntimeError("the station exited during start-up")
            raise RuntimeError("the station did not start within 120 s")
        yield Station(url, proc, port)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
        state.cleanup()


async def send_pad(client: AsyncTeleopClient, seq: int, axes: tuple[float, ...], deadman: bool,
                   estop: bool = False) -> None:
    """One sample with the deadman (and the pad's e-stop) as given, stamped in perf_counter ms
    (the round trip is measured against the `client_time` echoed back)."""
    pressed = [DEADMAN] if deadman else []
    if estop:
        pressed.append(ESTOP)
    await client.send_sample(axes, pressed, seq=seq, t=time.perf_counter() * 1000)


async def first_state(url: str) -> dict:
    """The session's state now, as an observer's welcome carries it."""
    async with await AsyncTeleopClient.connect(url, "observer", max_size=None) as ws:
        return ws.first.state.model_dump()


async def joints_at_rest(url: str, within: float = 15.0) -> list[float]:
    """The arm's joints once it has come to rest (a stop brakes for up to a second or so): the
    same joints in two observers' first states 0.3 s apart."""
    joints = (await first_state(url))["joints"]
    for _ in range(round(within / 0.3)):
        await asyncio.sleep(0.3)
        joints, before = (await first_state(url))["joints"], joints
        if joints == before:
            return joints
    raise RuntimeError(f"the arm did not come to rest within {within:.0f} s")


@asynccontextmanager
async def operator(url: str, arm: bool = True):
    """An operator (app.client): hello, the e-stop reset (a station starts latched), the deadman
    armed; control is released at the end so the next phase can take it at once."""
    async with await AsyncTeleopClient.connect(url, "operator", TOKEN, max_size=None) as ws:
        welcome = ws.first
        if not (isinstance(welcome, Welcome) and welcome.role == "operator"):
            raise RuntimeError(f"could not take control: {welcome}")
        if arm:
            await send_pad(ws, 1, (0, 0, 0, 0), False)
            if welcome.state.estop:
                await ws.command("reset")
            await send_pad(ws, 2, (0, 0, 0, 0), False)
            while (await ws.recv_json()).get("seq") != 2:
                pass
        yield ws
        await ws.command("release")
        while True:
            msg = await ws.recv_json()
            if msg.get("type") == "welcome":
                break


async def _home(ws: AsyncTeleopClient) -> None:
    """Drive the arm home (deadman held) so that every run starts from the same pose."""
    await ws.command("home")
    await send_pad(ws, 3, (0, 0, 0, 0), False)  # homing needs a fresh deadman press
    deadline = time.monotonic() + 30
    seq = 4
    while time.monotonic() < deadline:
        await send_pad(ws, seq, (0, 0, 0, 0), True)
        seq += 1
        msg = await ws.recv_json()
        if msg.get("type") == "state" and msg["status"] == "holding" and msg["seq"] > 4:
            break
        await asyncio.sleep(1 / 60)
    while True:  # let the replies to the homing samples drain (well inside the 250 ms watchdog)
        try:
            await ws.recv_json(timeout=0.1)
        except TimeoutError:
            break
    await send_pad(ws, seq, (0, 0, 0, 0), False)  # deadman up: re-armed even if it went stale
    await ws.recv_json()


async def _stream(url: str, rate: float, seconds: float) -> dict:
    """Send samples at `rate` Hz along a figure-eight for `seconds`; collect the states."""
    async with operator(url) as ws:
        await _home(ws)
        states: list[dict] = []
        received_at: list[float] = []
        total = int(rate * seconds)

        async def receive() -> None:
            """Until the state of the last sample: under load the control loop coalesces
            samples, so there may be fewer states than samples, never a backlog."""
            while not states or states[-1]["seq"] < seq0 + total:
                msg = await ws.recv_json()
                if msg.get("type") == "state" and msg["seq"] > seq0:
                    states.append(msg)
                    received_at.append(time.perf_counter() * 1000)

        receiver = asyncio.create_task(receive())
        start = time.perf_counter()
        seq0 = 10**6
        # Whole closed loops of ~6 s (every run starts and ends at home's pose), small enough to
        # stay inside the reachable workspace at home's orientation.
        period = seconds / max(1, round(seconds / LOOP_SECONDS))
        for k in range(1, total + 1):
            phase = 2 * math.pi * (time.perf_counter() - start) / period
            axes = (0.6 * math.sin(phase), 0.6 * math.sin(2 * phase), 0.2 * math.cos(phase),
                    0.3 * math.sin(phase))
            await send_pad(ws, seq0 + k, axes, True)
            delay = start + k / rate - time.perf_counter()
            if delay > 0:
                await asyncio.sleep(delay)
        sent_for = time.perf_counter() - start
        try:
            await asyncio.wait_for(receiver, timeout=10)
        except TimeoutError:
            receiver.cancel()
    rtt = np.array([r - s["client_time"] for s, r in zip(states, received_at, strict=True)
                    if s.get("client_time") is not None])
    server_ms = np.array([s.get("server_ms", np.nan) for s in states], dtype=float)
    joints = np.array([s["joints"] for s in states])
    steps = np.abs(np.diff(joints, axis=0)).max(axis=1) if len(joints) > 1 else np.zeros(1)
    statuses: dict[str, int] = {}
    for s in states:
        statuses[s["status"]] = statuses.get(s["status"], 0) + 1
    return {"rate": rate, "sent": total, "received": len(states),
            "achieved_rate": total / sent_for if sent_for > 0 else 0.0,
            "server_ms_median": float(np.nanmedian(server_ms)) if len(server_ms) else math.nan,
            "server_ms_p99": float(np.nanpercentile(server_ms, 99)) if len(server_ms) else math.nan,
            "rtt_ms_median": float(np.median(rtt)) if len(rtt) else math.nan,
            "rtt_ms_p99": float(np.percentile(rtt, 99)) if len(rtt) else math.nan,
            "max_joint_step": float(steps.max()), "statuses": statuses,
            "max_position_error": float(max((s["position_error"] for s in states
                                             if s["status"] == "moving"), default=0))}


def _hot_path(robot: Robot, samples: int, pause: float) -> float:
    """Median ms of one control step (session step, state, its validated JSON), in this process,
    with `pause` s between steps (0: back to back)."""
    from app.server.states import state_message
    from app.teleop.mapping import Sample
    from app.teleop.persistence import SavedState
    from app.teleop.session import TeleopSession

    session = TeleopSession(robot, saved=SavedState(None, robot.home))
    session.claim("bench", 0.0)
    pressed = tuple(i == DEADMAN for i in range(17))
    session.samples("bench", [Sample(1, (0.0,) * 4, (False,) * 17)], 0.0)
    times = []
    for k in range(2, samples + 2):
        phase = 2 * math.pi * k / 360
        axes = (0.6 * math.sin(phase), 0.6 * math.sin(2 * phase), 0.2 * math.cos(phase), 0.0)
        t0 = time.perf_counter()
        session.samples("bench", [Sample(k, axes, pressed)], k / 60)
        state_message(session.state()).model_dump_json()
        times.append(1000 * (time.perf_counter() - t0))
        if pause:
            time.sleep(pause)
    return float(np.median(times))


def _teleop(url: str, quick: bool) -> tuple[str, dict]:
    from app.robot import paper_robot

    robot = paper_robot()
    hot = {"back_to_back_ms": _hot_path(robot, 300 if quick else 3000, 0.0),
           "at_60hz_ms": _hot_path(robot, 60 if quick else 600, 1 / 60)}
    main = asyncio.run(_stream(url, 60, 5 if quick else 30))
    ramp = []
    for rate in RATES:
        r = asyncio.run(_stream(url, rate, 1.5 if quick else 4))
        ramp.append(r)
        if r["rtt_ms_p99"] > P99_BUDGET_MS:
            break
    sustained = max((r["rate"] for r in ramp if r["rtt_ms_p99"] <= P99_BUDGET_MS), default=0)
    rows = [f"| {r['rate']} | {r['achieved_rate']:.0f} | {r['received']}/{r['sent']} | "
            f"{r['server_ms_median']:.3f} | {r['server_ms_p99']:.3f} | {r['rtt_ms_median']:.3f} | "
            f"{r['rtt_ms_p99']:.3f} | {r['max_joint_step']:.4f} |" for r in [main, *ramp]]
    text = "\n".join([
        f"60 Hz stream for {5 if quick else 30} s along a figure-eight (rate mode, deadman held): "
        f"statuses {main['statuses']}, largest position error while `moving` "
        f"{main['max_position_error']:.2e} m",
        "",
        "Round trip: a sample's send to the state that applied it (the newest of a coalesced "
        "batch); states/samples below 1 means the control loop coalesced.",
        "",
        "| asked Hz | sent Hz | states | server ms median | server ms p99 | round trip ms median |"
        " round trip ms p99 | largest joint step |",
        "|---|---|---|---|---|---|---|---|", *rows, "",
        f"Highest sample rate sustained with round-trip p99 <= {P99_BUDGET_MS:.0f} ms: "
        f"**{sustained} samples/s**", "",
        f"One control step in-process (session step, state, validated JSON; median): "
        f"{hot['back_to_back_ms']:.3f} ms back to back, {hot['at_60hz_ms']:.3f} ms with a 60 Hz "
        "pause between steps (an idle core's cold caches and clock: the server ms above at 60 Hz "
        "include that, and the hand-over from the websocket reader to the control thread)."])
    return text, {"stream_60hz": main, "ramp": ramp, "sustained_rate": sustained, "hot_path": hot}


async def load_level(url: str, targets: list[dict], clients: int, seconds: float) -> dict:
    """`clients` concurrent clients POSTing /solve for `seconds`: throughput, latency, codes."""
    latencies: list[float] = []
    codes: dict[int, int] = {}
    stop_at = time.perf_counter() + seconds

    async def worker(offset: int) -> None:
        async with AsyncStationClient(url) as client:
            k = offset
            while time.perf_counter() < stop_at:
                t0 = time.perf_counter()
                try:
                    await client.solve(**targets[k % len(targets)])
                    status = 200
                except StationError as exc:  # 503: the queue was full
                    status = exc.status
                latencies.append(1000 * (time.perf_counter() - t0))
                codes[status] = codes.get(status, 0) + 1
                k += clients

    t0 = time.perf_counter()
    await asyncio.gather(*(worker(i) for i in range(clients)))
    elapsed = time.perf_counter() - t0
    lat = np.array(latencies)
    return {"clients": clients, "requests": len(lat), "throughput": len(lat) / elapsed,
            "median_ms": float(np.median(lat)), "p99_ms": float(np.percentile(lat, 99)),
            "codes": codes}


def solve_bodies(robot: Robot, n: int = 500) -> list[dict]:
    """/solve bodies of n random reachable targets (the FK of random joints)."""
    T = robot.fk_batch(robot.random_joints(np.random.default_rng(11), n))
    return [{"position": t[:3, 3].tolist(), "quaternion": matrix_to_quaternion(t[:3, :3]).tolist(),
             "random_seed": i} for i, t in enumerate(T)]


def _load(url: str, robot: Robot, quick: bool) -> tuple[str, dict]:
    targets = solve_bodies(robot)
    levels = [asyncio.run(load_level(url, targets, c, 2 if quick else 8)) for c in (1, 2, 4, 8)]
    rows = [f"| {r['clients']} | {r['requests']} | {r['throughput']:.0f} | {r['median_ms']:.2f} | "
            f"{r['p99_ms']:.2f} | {r['codes']} |" for r in levels]
    text = "\n".join(["POST /solve on random reachable targets (dpso, paper tolerance), "
                      "httpx clients in one process, station with 2 solver workers:", "",
                      "| clients | requests | req/s | latency median ms | latency p99 ms | "
                      "status codes |", "|---|---|---|---|---|---|", *rows])
    return text, {"levels": levels}


def run_teleop_bench(args: argparse.Namespace, robot: Robot) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with station_process(args.robot) as station:
        url = station.url
        if args.suite == "teleop":
            title, (text, figures) = "Teleop websocket", _teleop(url, args.quick)
        else:
            title, (text, figures) = "REST /solve under load", _load(url, robot, args.quick)
    report = f"# {title} benchmark ({robot.name}, station in its own process)\n\n{text}"
    print(report)
    (out / f"{args.suite}.md").write_text(report + "\n")
    (out / f"{args.suite}.json").write_text(json.dumps(figures, indent=2))
    return 0
