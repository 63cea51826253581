"""`python -m app bench faults`: the station's safety figures under floods, faults and hostile clients.

Every phase starts its own station process (`python -m app serve`, as an operator would) and
talks to it over real sockets on 127.0.0.1; each is bounded in count and time. Load that would
distort the operator's own measurements (REST clients, observer swarms) runs in a separate
process. The tests (tests/test_ws_safety.py, tests/test_rest_*.py) assert the behaviours; this
measures how fast they hold.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import multiprocessing
import signal
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from app.bench.durable import restarts
from app.bench.netfaults import SilentLink
from app.bench.stalls import stalled_estops, step_times
from app.bench.teleop import TOKEN, first_state, joints_at_rest, operator, send_pad, station_process
from app.client import AsyncStationClient, AsyncTeleopClient, StationClient, StationError
from app.pose import matrix_to_quaternion
from app.robot import Robot
from app.wire.statuses import MOVING

HOSTILE_FRAMES = (
    '{"type": "gamepad", "seq": ' + "9" * 4400 + ', "axes": [], "buttons": []}',
    "[" * 5000 + "]" * 5000,
    '{"type": "command", "action": ["home"]}',
    '{"type": "command", "action": "mode", "value": {"a": [1]}}',
    '{"type": "gamepad", "seq": 1, "axes": [1e999], "buttons": []}',
    '{"type": "gamepad", "seq": "1", "axes": [true], "buttons": []}',
    '{"type": {"nested": 1}}',
    "not json at all",
    '{"type": "gamepad", "seq": 1, "axes": [], "buttons": [], "x' + "y" * 9000 + '": 1}',
)


def _percentile(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else math.nan


# ----- flood then release ----------------------------------------------------------------------------
async def _flood_then_stop(url: str, stop: str, rate: float, seconds: float) -> dict:
    """Stream `rate` samples/s for `seconds` (deadman held, stick pushed), then release the deadman
    (or press the pad's e-stop once) and keep streaming for a second: how long until a state says
    the arm stopped, and how many `moving` states came after the stop was sent."""
    states: list[tuple[float, dict]] = []
    async with operator(url) as ws:
        seq = 100

        async def receive() -> None:
            while True:
                msg = await ws.recv_json(timeout=20)
                if msg.get("type") == "state":
                    states.append((time.perf_counter(), msg))
                    if msg["seq"] >= last_seq[0]:
                        return

        last_seq = [math.inf]
        receiver = asyncio.create_task(receive())
        start = time.perf_counter()
        sent = 0
        stop_seq, stop_at = None, None
        while time.perf_counter() - start < seconds + 1.0:
            due = int((time.perf_counter() - start) * rate) - sent
            for _ in range(max(due, 0)):
                seq += 1
                sent += 1
                after_stop = stop_seq is not None
                held = stop == "estop" or not after_stop
                estop = stop == "estop" and stop_seq is None and time.perf_counter() - start >= seconds
                if stop_seq is None and time.perf_counter() - start >= seconds:
                    stop_seq, stop_at = seq, time.perf_counter()
                    held = stop == "estop"
                await send_pad(ws, seq, (0.8, 0.4, 0.0, 0.0), held, estop=estop)
            await asyncio.sleep(0.001)
        last_seq[0] = seq
        await asyncio.wait_for(receiver, timeout=20)
        if stop == "estop":
            await send_pad(ws, seq + 1, (0, 0, 0, 0), False)
            await ws.command("reset")
    assert stop_at is not None and stop_seq is not None
    stopped = [(t, s) for t, s in states if s["seq"] >= stop_seq]
    first = next(((t, s) for t, s in stopped if s["status"] not in MOVING), None)
    moving_after = sum(1 for t, s in states if t >= first[0] and s["status"] in MOVING) \
        if first else len(stopped)
    return {"stop": stop, "rate": rate, "sent": sent, "states": len(states),
            "obeyed_ms": 1000 * (first[0] - stop_at) if first else math.nan,
            "status": first[1]["status"] if first else None, "moving_after": moving_after}


# ----- steady stream with REST load ----------------------------------------------------------------
def _rest_load_process(url: str, targets: list[dict], clients: int, seconds: float) -> dict:
    """In its own process: `clients` REST clients posting /solve for `seconds`."""

    async def run() -> dict:
        codes: dict[int, int] = {}
        stop_at = time.perf_counter() + seconds

        async def worker(k: int) -> None:
            async with AsyncStationClient(url) as c:
                while time.perf_counter() < stop_at:
                    try:
                        await c.solve(**targets[k % len(targets)])
                        status = 200
                    except StationError as exc:
                        status = exc.status
                    codes[status] = codes.get(status, 0) + 1
                    k += clients

        await asyncio.gather(*(worker(i) for i in range(clients)))
        return {"codes": codes}

    return asyncio.run(run())


async def _stream_rtt(url: str, rate: float, seconds: float, window: float = 5.0) -> dict:
    """Round trips of a `rate` Hz stream (deadman held, a small circle), per `window` s."""
    sent_at: dict[int, float] = {}
    rtts: list[tuple[float, float]] = []
    async with operator(url) as ws:
        seq0, total = 1000, int(rate * seconds)

        async def receive() -> None:
            while True:
                msg = await ws.recv_json(timeout=10)
                if msg.get("type") == "state" and msg["seq"] in sent_at:
                    now = time.perf_counter()
                    rtts.append((now, 1000 * (now - sent_at[msg["seq"]])))
                    if msg["seq"] == seq0 + total:
                        return

        receiver = asyncio.create_task(receive())
        start = time.perf_counter()
        for k in range(1, total + 1):
            phase = 2 * math.pi * k / (rate * 6.0)
            sent_at[seq0 + k] = time.perf_counter()
            await send_pad(ws, seq0 + k, (0.4 * math.sin(phase), 0.4 * math.cos(phase), 0, 0),
                           True)
            delay = start + k / rate - time.perf_counter()
            if delay > 0:
                await asyncio.sleep(delay)
        await asyncio.wait_for(receiver, timeout=15)
    windows = []
    for w in range(math.ceil(seconds / window)):
        chunk = [r for t, r in rtts if start + w * window <= t < start + (w + 1) * window]
        windows.append({"median": _percentile(chunk, 50), "p99": _percentile(chunk, 99)})
    all_rtt = [r for _, r in rtts]
    return {"rate": rate, "states": len(rtts), "sent": total, "median": _percentile(all_rtt, 50),
            "p99": _percentile(all_rtt, 99), "windows": windows}


def _solve_targets(robot: Robot, n: int = 300) -> list[dict]:
    T = robot.fk_batch(robot.random_joints(np.random.default_rng(5), n))
    return [{"position": t[:3, 3].tolist(), "quaternion": matrix_to_quaternion(t[:3, :3]).tolist(),
             "random_seed": i} for i, t in enumerate(T)]


def _with_rest_load(url: str, robot: Robot, seconds: float) -> dict:
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(1) as pool:
        load = pool.apply_async(_rest_load_process, (url, _solve_targets(robot), 4, seconds + 2))
        time.sleep(1.0)  # the load is running before the stream starts
        stream = asyncio.run(_stream_rtt(url, 140, seconds))
        rest = load.get(timeout=seconds + 60)
    return {**stream, "rest_codes": rest["codes"]}


# ----- observers -------------------------------------------------------------------------------------
def _observer_process(url: str, n: int, silent: int, seconds: float, ready) -> dict:
    """In its own process: n observers, `silent` of which never read after their welcome."""

    async def run() -> dict:
        received = [0] * n

        async def observer(i: int) -> None:
            async with await AsyncTeleopClient.connect(url, "observer", max_size=None,
                                                       max_queue=4, open_timeout=30) as client:
                ws = client.ws
                ready.put(i)
                if i < silent:
                    await asyncio.sleep(seconds)
                    return
                stop_at = time.monotonic() + seconds
                while time.monotonic() < stop_at:
                    try:
                        await asyncio.wait_for(ws.recv(), timeout=1)
                        received[i] += 1
                    except TimeoutError:
                        pass

        results = await asyncio.gather(*(observer(i) for i in range(n)), return_exceptions=True)
        failures = sum(isinstance(r, BaseException) for r in results)
        reading = received[silent:]
        return {"failures": failures, "states_per_observer_per_s":
                float(np.median(reading)) / seconds if reading else 0.0}

    return asyncio.run(run())


async def _stale_delay(url: str) -> float:
    """ms from the last sample of a 60 Hz stream to the `stale` state the operator receives."""
    async with operator(url) as ws:
        for k in range(30):
            await send_pad(ws, 10 + k, (0.2, 0, 0, 0), True)
            await asyncio.sleep(1 / 60)
        last = time.perf_counter()
        while True:
            msg = await ws.recv_json(timeout=5)
            if msg.get("type") == "state" and msg["status"] == "stale":
                return 1000 * (time.perf_counter() - last)


def _observer_swarm(url: str, n: int, silent: int, seconds: float) -> dict:
    ctx = multiprocessing.get_context("spawn")
    with ctx.Manager() as manager, ctx.Pool(1) as pool:
        ready = manager.Queue()
        swarm = pool.apply_async(_observer_process, (url, n, silent, seconds + 15, ready))
        deadline = time.monotonic() + 60
        joined = 0
        while joined < n and time.monotonic() < deadline:
            ready.get(timeout=60)
            joined += 1
        stream = asyncio.run(_stream_rtt(url, 60, seconds))
        stale = asyncio.run(_stale_delay(url))
        observers = swarm.get(timeout=seconds + 90)
    return {**stream, "observers": n, "silent": silent, "joined": joined, "stale_ms": stale,
            **observers}


def observer_phase(url: str, quick: bool) -> dict:
    """The fault bench's swarm (also run alone, N times, by `bench observers`): 200 observers,
    20 of them never reading, while the operator streams at 60 Hz for 20 s."""
    return _observer_swarm(url, 60 if quick else 200, 6 if quick else 20, 8 if quick else 20)


# ----- restart with a latched e-stop ------------------------------------------------------------------
async def _latch_and_read(url: str) -> list[float]:
    async with operator(url) as ws:
        for k in range(40):
            await send_pad(ws, 10 + k, (0.6, 0.3, 0, 0), True)
            await asyncio.sleep(1 / 60)
        await send_pad(ws, 60, (0, 0, 0, 0), True, estop=True)
        while True:
            msg = await ws.recv_json()
            if msg.get("type") == "state" and msg["seq"] == 60:
                break
    return await joints_at_rest(url)  # the e-stop brakes the arm to rest first


def _restart(robot_file: str | None) -> dict:
    with tempfile.TemporaryDirectory(prefix="dpso-bench-restart-") as state:
        args = ("--state-dir", state)
        with station_process(robot_file, args) as station:
            joints = asyncio.run(_latch_and_read(station.url))
            t0 = time.perf_counter()
            station.process.send_signal(signal.SIGTERM)
            station.process.wait(timeout=30)
            stop_s = time.perf_counter() - t0
        with station_process(robot_file, args) as station:
            after = asyncio.run(first_state(station.url))
        (Path(state) / "safety-state.json").write_text("{garbage")
        with station_process(robot_file, args) as station:
            corrupt = asyncio.run(first_state(station.url))
    return {"latched_after_restart": after["estop"], "status_after_restart": after["status"],
            "joints_moved": float(np.max(np.abs(np.subtract(after["joints"], joints)))),
            "stop_s": stop_s, "corrupt_file_latched": corrupt["estop"],
            "corrupt_message": corrupt["estop_reason"]}


# ----- silent link loss ------------------------------------------------------------------------------
async def _silent_link_takeover(url: str, port: int) -> dict:
    link = SilentLink(port)
    try:
        lost = await AsyncTeleopClient.connect(f"ws://127.0.0.1:{link.port}/ws/teleop",
                                               "operator", TOKEN, max_size=None)
        await send_pad(lost, 1, (0, 0, 0, 0), False)
        if lost.first.state.estop:
            await lost.command("reset")
        for k in range(60):
            await send_pad(lost, 2 + k, (0.3, 0, 0, 0), True)
            await asyncio.sleep(1 / 60)
        link.go_silent()
        cut = time.perf_counter()
        async with await AsyncTeleopClient.connect(url, "operator", TOKEN, max_size=None) as ws:
            msg = ws.first.model_dump()  # control_held while the lost link is not yet stale
            while True:
                if msg.get("type") == "welcome" and msg["role"] == "operator":
                    took = time.perf_counter() - cut
                    break
                if msg.get("type") == "welcome":
                    await asyncio.sleep(0.1)
                    await ws.command("take", token=TOKEN)
                msg = await ws.recv_json(timeout=10)
            await ws.command("release")
        lost.ws.transport.abort()
    finally:
        link.close()
    return {"control_back_s": took}


# ----- wrong tokens ----------------------------------------------------------------------------------
async def _guessing(url: str, seconds: float) -> dict:
    import websockets

    checked = refused = sockets = 0
    stop_at = time.perf_counter() + seconds
    while time.perf_counter() < stop_at:
        async with await AsyncTeleopClient.connect(url, "observer", max_size=None) as ws:
            sockets += 1
            try:
                while True:
                    await ws.command("take", token=f"guess-{checked + refused}")
                    msg = await ws.recv_json()
                    if msg.get("code") == "bad_token":
                        checked += 1
                    elif msg.get("code") == "too_many_attempts":
                        refused += 1
            except websockets.ConnectionClosed:
                pass
    return {"guesses_checked_per_s": checked / seconds, "refused": refused,
            "sockets_opened": sockets, "guesses_per_socket": (checked + refused) / max(sockets, 1)}


# ----- malformed frames ------------------------------------------------------------------------------
async def _malformed(url: str) -> dict:
    """The hostile corpus twice (inside the bad-frame budget: every frame answered, the socket
    stays), then a flood of bad frames on another socket: how many it answered before closing."""
    import websockets

    codes: dict[str, int] = {}
    async with await AsyncTeleopClient.connect(url, "observer", max_size=None) as ws:
        for frame in HOSTILE_FRAMES * 2:
            await ws.send_raw(frame)
            while True:
                msg = await ws.recv_json()
                if msg.get("type") == "error":
                    codes[msg["code"]] = codes.get(msg["code"], 0) + 1
                    break
        await ws.ping()
        while (await ws.recv_json()).get("type") != "pong":
            pass
    answered = 0
    async with await AsyncTeleopClient.connect(url, "observer", max_size=None) as ws:
        with contextlib.suppress(websockets.ConnectionClosed):
            for _ in range(200):
                await ws.send_raw("not json")
            while True:  # count the errors it answered before it closed the socket
                answered += (await ws.recv_json()).get("type") == "error"
    return {"frames": 2 * len(HOSTILE_FRAMES), "errors": sum(codes.values()), "codes": codes,
            "flood_closed_after": answered}


# ----- REST: abandoned batches and SIGTERM ------------------------------------------------------------
def _unreachable_batch(n: int, budget: float) -> list[dict]:
    return [{"position": [30.0, 0.0, -5.0], "time_budget": budget, "random_seed": i}
            for i in range(n)]


def _abandoned_batches(url: str, robot: Robot) -> dict:
    import httpx

    with StationClient(url, timeout=0.5) as impatient:
        for _ in range(3):  # three clients give up after 0.5 s on hours of work
            with contextlib.suppress(httpx.TimeoutException):
                impatient.solve_batch(_unreachable_batch(1000, 10.0))
    t0 = time.perf_counter()
    latencies = []
    targets = _solve_targets(robot, 30)
    with StationClient(url) as client:
        for target in targets:
            s = time.perf_counter()
            try:
                client.solve(**target)
                code = 200
            except StationError as exc:
                code = exc.status
            latencies.append((1000 * (time.perf_counter() - s), code))
        idle_after = math.nan
        while time.perf_counter() - t0 < 30:
            if client.get("/healthz").get("solver_queue") == 0:
                idle_after = time.perf_counter() - t0
                break
            time.sleep(0.05)
    return {"solve_median_ms": float(np.median([lat for lat, _ in latencies])),
            "solve_codes": sorted({c for _, c in latencies}), "solver_idle_after_s": idle_after}


def _sigterm_mid_batch(robot_file: str | None) -> dict:
    with station_process(robot_file) as station:
        worker = threading.Thread(target=lambda: _ignore_errors(
            lambda: StationClient(station.url, timeout=60).solve_batch(
                _unreachable_batch(200, 10.0))), daemon=True)
        worker.start()
        time.sleep(1.0)
        t0 = time.perf_counter()
        station.process.send_signal(signal.SIGTERM)
        try:
            station.process.wait(timeout=30)
            exit_s = time.perf_counter() - t0
        except Exception:
            exit_s = math.inf
    return {"exit_s": exit_s}


def _ignore_errors(fn) -> None:
    with contextlib.suppress(Exception):
        fn()


# ----- the report ------------------------------------------------------------------------------------
def run_fault_bench(args: argparse.Namespace, robot: Robot) -> int:
    quick, rf = args.quick, args.robot
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    figures: dict = {}
    with station_process(rf) as station:
        figures["release"] = asyncio.run(_flood_then_stop(station.url, "release", 2000,
                                                          1.5 if quick else 3))
        figures["estop"] = asyncio.run(_flood_then_stop(station.url, "estop", 2000,
                                                        1.5 if quick else 3))
        figures["rest_load"] = _with_rest_load(station.url, robot, 8 if quick else 30)
        figures["malformed"] = asyncio.run(_malformed(station.url))
        figures["silent_link"] = asyncio.run(_silent_link_takeover(station.url, station.port))
        figures["abandoned"] = _abandoned_batches(station.url, robot)
    with station_process(rf) as station:
        figures["observers"] = observer_phase(station.url, quick)
    with tempfile.NamedTemporaryFile("w+", suffix=".log") as log, \
            station_process(rf, stderr=log) as station:
        figures["guessing"] = asyncio.run(_guessing(station.url, 3 if quick else 5))
        log.flush()
        figures["tracebacks_in_log"] = Path(log.name).read_text().count("Traceback")
    figures["restart"] = _restart(rf)
    figures["sigterm"] = _sigterm_mid_batch(rf)
    figures["stalled"] = stalled_estops(rf, 5 if quick else 50, 1.0 if quick else 3.0)
    figures["steps"] = step_times(robot, 1000 if quick else 10_000)
    figures["durable"] = restarts(rf, 2 if quick else 20)
    report = _report(figures, quick)
    print(report)
    (out / "faults.md").write_text(report + "\n")
    (out / "faults.json").write_text(json.dumps(figures, indent=2, default=str))
    return 0


def _fail_safe_rows(f: dict) -> list[tuple[str, str]]:
    """Safety R9-R13: the e-stop while a solve hangs, the longest step, kill -9 restarts."""
    rows = []
    for how, label in (("command", "`estop` command"), ("button", "pad e-stop")):
        s = f["stalled"][how]
        rows.append((f"{label} while a solve hangs {s['stall_s']:.0f} s ({s['tries']} tries)",
                     f"frame read -> latched state sent (the station's `server_ms`): p50 "
                     f"{s['server_p50_ms']:.1f} ms, p99 {s['server_p99_ms']:.1f} ms; sent -> "
                     f"received at the operator p50 {s['p50_ms']:.1f} ms, p99 "
                     f"{s['p99_ms']:.1f} ms (max {s['max_ms']:.1f}); at an observer p99 "
                     f"{s['observer_p99_ms']:.1f} ms; arm moved after it "
                     f"{s['moved_after_latch']:.1e}"))
    for mode, t in f["steps"].items():
        rows.append((f"{t['steps']} random {mode}-mode steps after the warm-up (in process)",
                     f"median {t['median_ms']:.2f} ms, p99 {t['p99_ms']:.2f} ms, longest "
                     f"{t['max_ms']:.2f} ms, first {t['first_ms']:.2f} ms"))
    d = f["durable"]
    n = d["runs"]
    rows += [
        ("SIGKILL right after the `estop` state arrived", f"{d['kill_after_estop_latched']}/{n} "
         f"restarts latched, {d['kill_after_estop_reason_kept']}/{n} with the e-stop's reason"),
        ("SIGKILL while driving", f"{d['kill_while_driving_latched']}/{n} restarts latched "
         f"\"stopped uncleanly\"; joints within {d['kill_while_driving_moved_max']:.3f} of the "
         "last state"),
        ("SIGTERM, parked", f"{d['sigterm_latched']}/{n} restarts latched; joints moved "
         f"{d['sigterm_moved_max']:.1e}"),
    ]
    return rows


def _report(f: dict, quick: bool) -> str:
    r, e, load, obs = f["release"], f["estop"], f["rest_load"], f["observers"]
    windows = " / ".join(f"{w['p99']:.1f}" for w in load["windows"])
    rows = [
        ("deadman released during a 2000/s flood", f"obeyed after {r['obeyed_ms']:.1f} ms "
         f"(`{r['status']}`), {r['moving_after']} `moving` states after it; "
         f"{r['states']} states for {r['sent']} samples"),
        ("pad e-stop during a 2000/s flood", f"obeyed after {e['obeyed_ms']:.1f} ms "
         f"(`{e['status']}`), {e['moving_after']} `moving` states after it"),
        ("140 samples/s + 4 REST clients", f"round trip median {load['median']:.1f} ms, p99 "
         f"{load['p99']:.1f} ms; p99 per 5 s: {windows} ms; REST codes {load['rest_codes']}"),
        (f"{obs['observers']} observers ({obs['silent']} never read), 60 Hz",
         f"round trip median {obs['median']:.1f} ms, p99 {obs['p99']:.1f} ms; `stale` "
         f"{obs['stale_ms']:.0f} ms after the last sample; "
         f"{obs['states_per_observer_per_s']:.1f} states/s per observer"),
        ("restart with a latched e-stop", f"latched after restart: {f['restart']['latched_after_restart']}"
         f" (`{f['restart']['status_after_restart']}`), joints moved "
         f"{f['restart']['joints_moved']:.1e}; corrupt file -> latched: "
         f"{f['restart']['corrupt_file_latched']}"),
        ("silent link loss (no FIN, no pongs)", f"another operator has control after "
         f"{f['silent_link']['control_back_s']:.2f} s"),
        ("wrong-token guessing", f"{f['guessing']['guesses_checked_per_s']:.1f} guesses checked/s; "
         f"{f['guessing']['guesses_per_socket']:.1f} per socket before it closes; "
         f"{f['guessing']['refused']} refused by the backoff"),
        ("malformed frames", f"{f['malformed']['errors']}/{f['malformed']['frames']} answered "
         f"with an error code, socket still open; a flood of bad frames is closed after "
         f"{f['malformed']['flood_closed_after']}; tracebacks in the server log: "
         f"{f['tracebacks_in_log']}"),
        ("3 abandoned batches (1000 unreachable x 10 s)",
         f"`/solve` median {f['abandoned']['solve_median_ms']:.1f} ms right after "
         f"(codes {f['abandoned']['solve_codes']}); solver idle after "
         f"{f['abandoned']['solver_idle_after_s']:.2f} s"),
        ("SIGTERM mid-batch", f"exited after {f['sigterm']['exit_s']:.2f} s"),
        *_fail_safe_rows(f),
    ]
    return "\n".join([f"# Fault benchmark{' (quick)' if quick else ''}", "",
                      "| fault | figure |", "|---|---|",
                      *[f"| {a} | {b} |" for a, b in rows]])
