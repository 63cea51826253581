"""`python -m app bench rest`: where one POST /solve's time goes, and what a replica serves.

- The split, in this process, over the same reachable targets (medians): the request's JSON
  parsed and validated, the target and options built, the solve, the answer built, then
  validated and serialised by the response model (what FastAPI does with it).
- Through uvicorn, an `--api-only` replica in its own process: one client's sequential round
  trip on a keep-alive connection, and 8 clients' requests/s (httpx, in this process) with the
  CPU seconds the replica used, so requests/s per core of the server.
- `/solve/batch` on that replica, every thread of it pinned to one core and then to all: the
  batch's own solve_time_ms and the round trip, so what more cores buy a batch.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import http.client
import json
import os
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np
from pydantic import TypeAdapter

from app import ik
from app.bench.common import table
from app.bench.teleop import load_level, solve_bodies, station_process
from app.robot import Robot
from app.server.rest import options_of
from app.wire.rest import SolveRequest, SolveResponse

SEQUENTIAL_ROUNDS = 3  # passes over the targets; the first warms the replica and is not counted
CLIENTS = 8
BATCH_RUNS = 5  # batches per core count, alternated twice (medians)


def _median_us(fn: Callable[[object], object], items: Iterable[object]) -> float:
    times = []
    for item in items:
        start = time.perf_counter()
        fn(item)
        times.append(time.perf_counter() - start)
    return 1e6 * float(np.median(times))


def split(robot: Robot, bodies: list[dict]) -> dict:
    """Median microseconds of each part of a /solve, in process."""
    raw = [json.dumps(b).encode() for b in bodies]
    requests = [SolveRequest.model_validate_json(r) for r in raw]
    results: list[ik.IKResult] = []

    def solve(req: SolveRequest) -> None:
        results.append(ik.solve(robot, req.target(), req.method, options_of(req)))

    for req in requests[:20]:  # the kernels compiled and warm
        solve(req)
    del results[:]
    solve_us = _median_us(solve, requests)
    answers = [r.as_dict() for r in results]
    response = TypeAdapter(SolveResponse)
    return {
        "parse_request_us": _median_us(SolveRequest.model_validate_json, raw),
        "target_and_options_us": _median_us(lambda r: (r.target(), options_of(r)), requests),
        "solve_us": solve_us,
        "answer_us": _median_us(lambda r: r.as_dict(), results),
        "serialise_response_us": _median_us(
            lambda a: response.dump_json(response.validate_python(a)), answers),
    }


def _cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of a process so far (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def sequential(url: str, bodies: list[dict], pid: int) -> dict:
    """One client, one keep-alive connection: round trip, the solve time the server reports, and
    the server's CPU per request (process `pid`)."""
    parts = urlsplit(url)
    conn = http.client.HTTPConnection(parts.hostname, parts.port, timeout=30)
    encoded = [json.dumps(b) for b in bodies]
    trips, solves = [], []
    cpu = 0.0
    try:
        for round_ in range(SEQUENTIAL_ROUNDS):
            if round_ == 1:
                cpu = _cpu_seconds(pid)
            for body in encoded:
                start = time.perf_counter()
                conn.request("POST", "/solve", body, {"Content-Type": "application/json"})
                response = conn.getresponse()
                answer = json.loads(response.read())
                if response.status != 200:
                    raise RuntimeError(f"/solve answered {response.status}: {answer}")
                if round_:
                    trips.append(time.perf_counter() - start)
                    solves.append(answer["solve_time_ms"])
        cpu = _cpu_seconds(pid) - cpu
    finally:
        conn.close()
    return {"requests": len(trips), "server_cpu_ms_per_request": 1e3 * cpu / len(trips),
            "round_trip_median_ms": 1e3 * float(np.median(trips)),
            "round_trip_p99_ms": 1e3 * float(np.percentile(trips, 99)),
            "solve_median_ms": float(np.median(solves))}


def rest_figures(robot: Robot, robot_file: str | None, quick: bool) -> dict:
    bodies = solve_bodies(robot, 100 if quick else 300)
    figures: dict = {"cores": os.cpu_count(), "split": split(robot, bodies)}
    with station_process(robot_file, ("--api-only",)) as replica:
        figures["sequential"] = sequential(replica.url, bodies, replica.process.pid)
        cpu = _cpu_seconds(replica.process.pid)
        load = asyncio.run(load_level(replica.url, bodies, CLIENTS, 3 if quick else 10))
        cpu = _cpu_seconds(replica.process.pid) - cpu
        figures["batch"] = batch_scaling(replica.url, bodies if quick else solve_bodies(
            robot, 1000), replica.process.pid)
    figures["clients"] = {**load, "server_cpu_s": cpu,
                          "per_server_core": load["requests"] / cpu if cpu else None}
    return figures


def _pin(pid: int, cpus: set[int]) -> None:
    """Every thread of process `pid` onto `cpus` (threads it starts later inherit it)."""
    for tid in os.listdir(f"/proc/{pid}/task"):
        with contextlib.suppress(OSError):  # a thread that ended meanwhile
            os.sched_setaffinity(int(tid), cpus)


def batch_scaling(url: str, bodies: list[dict], pid: int) -> dict:
    """One /solve/batch of all the bodies, BATCH_RUNS times with the replica on one core, then
    on every core, twice over: medians of the batch's solve_time_ms and of the round trip."""
    parts = urlsplit(url)
    conn = http.client.HTTPConnection(parts.hostname, parts.port, timeout=60)
    body = json.dumps({"targets": bodies})
    every = os.sched_getaffinity(pid)
    runs: dict[int, list[tuple[float, float]]] = {1: [], len(every): []}
    reached = len(bodies)
    try:
        for _ in range(2):
            for cores, cpus in ((1, {min(every)}), (len(every), every)):
                _pin(pid, cpus)
                for _ in range(BATCH_RUNS):
                    start = time.perf_counter()
                    conn.request("POST", "/solve/batch", body, {"Content-Type": "application/json"})
                    response = conn.getresponse()
                    answer = json.loads(response.read())
                    if response.status != 200:
                        raise RuntimeError(f"/solve/batch answered {response.status}: "
                                           f"{str(answer)[:300]}")
                    runs[cores].append((answer["solve_time_ms"], time.perf_counter() - start))
                    reached = min(reached, answer["reached"])
    finally:
        _pin(pid, every)
        conn.close()
    f = {"targets": len(bodies), "cores": len(every), "fewest_reached": reached}
    for cores, v in runs.items():
        name = "one_core" if cores == 1 else "every_core"
        f[f"{name}_solve_ms"] = float(np.median([s for s, _ in v]))
        f[f"{name}_round_trip_ms"] = 1e3 * float(np.median([w for _, w in v]))
    f["speedup"] = f["one_core_solve_ms"] / f["every_core_solve_ms"]
    return f


def report(f: dict) -> str:
    s, seq, many, b = f["split"], f["sequential"], f["clients"], f["batch"]
    parts = [("request JSON parsed and validated", s["parse_request_us"]),
             ("target and solver options built", s["target_and_options_us"]),
             ("the solve (target and options included)", s["solve_us"]),
             ("answer built", s["answer_us"]),
             ("answer validated and serialised (response model)", s["serialise_response_us"])]
    per_core = many["per_server_core"]
    return "\n".join([
        f"## Where a /solve's time goes (in process, medians, {f['cores']} cores)", "",
        table(["part", "us"], [[name, f"{us:.1f}"] for name, us in parts]), "",
        "## Through uvicorn (an --api-only replica in its own process)", "",
        f"- sequential, one keep-alive client: round trip median {seq['round_trip_median_ms']:.3f}"
        f" ms, p99 {seq['round_trip_p99_ms']:.3f} ms; the solve inside it "
        f"{seq['solve_median_ms']:.3f} ms; the replica's CPU "
        f"{seq['server_cpu_ms_per_request']:.3f} ms a request ({seq['requests']} requests)",
        f"- {many['clients']} clients: {many['throughput']:.0f} requests/s, latency median "
        f"{many['median_ms']:.2f} ms, p99 {many['p99_ms']:.2f} ms, codes {many['codes']}; the "
        f"replica used {many['server_cpu_s']:.2f} CPU s: "
        + (f"{per_core:.0f} requests/s per server core" if per_core else "no CPU time measured"),
        "  (the clients run in the bench's process, on the same cores)",
        f"- /solve/batch of {b['targets']} targets, the replica on one core, then on "
        f"{b['cores']}: the batch's own time {b['one_core_solve_ms']:.1f} -> "
        f"{b['every_core_solve_ms']:.1f} ms ({b['speedup']:.2f}x; at least "
        f"{b['fewest_reached']} reached in each), round trip "
        f"{b['one_core_round_trip_ms']:.1f} -> {b['every_core_round_trip_ms']:.1f} ms: only the "
        "solves run on every core; each target's validation, answer and JSON are Python, on "
        "one core at a time"])


def run_rest_bench(args: argparse.Namespace, robot: Robot) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    figures = rest_figures(robot, args.robot, args.quick)
    text = f"# REST /solve benchmark ({robot.name})\n\n{report(figures)}"
    print(text)
    (out / "rest.md").write_text(text + "\n")
    (out / "rest.json").write_text(json.dumps(figures, indent=2) + "\n")
    return 0
