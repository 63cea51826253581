"""`python -m app bench recording`: what the recorder's thread spends per state, today's JSON
record alone against it with what Foxglove draws (/tf and /target, app/foxglove_topics.py),
alternated in one run on the same states (random joints, oriented targets).

The writer keeps up while a state costs it far less than the time between states (a control
step, 20 ms at most); what it does not keep up with is dropped and counted (`recording.queue`).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

from app import foxglove_topics as fox
from app.recording import STATE, ControlEvent, _Begin, _File, _FoxgloveScene, _Record
from app.robot import Robot
from app.server.states import state_message
from app.teleop.control import TICK_PERIOD
from app.teleop.session import TeleopSession

STATES, QUICK_STATES = 3000, 300


def measure(robot: Robot, n: int) -> dict:
    """Median microseconds per state for each way of writing it, and bytes per state (before
    compression) of the JSON state and of /tf and /target."""
    import numpy as np

    base = state_message(TeleopSession(robot).state())
    rng = np.random.default_rng(2026)
    texts = [base.model_copy(update={"joints": q.tolist()}).model_dump_json()
             for q in robot.random_joints(rng, n)]
    scene = _FoxgloveScene(robot, None)  # the cell is written once, not per state
    json_only, full = [], []
    with tempfile.TemporaryDirectory() as directory:
        file = _File.open(Path(directory), robot, _Begin(ControlEvent(event="claim", client="bench"),
                                                         None, time.time_ns()), scene)
        for text in texts:
            at = time.time_ns()
            t0 = time.perf_counter()
            file._write(STATE, text.encode(), at)  # what a state cost before /tf and /target
            t1 = time.perf_counter()
            file.add(_Record(STATE, text, at))  # the same, and /tf and /target
            full.append(time.perf_counter() - t1)
            json_only.append(t1 - t0)
        file.finish("bench", time.time_ns(), 0)
    state = json.loads(texts[0])
    foxglove = len(scene.frames.transforms(state["joints"], 0)) + len(
        fox.target_update(state["target"], 0))
    before, after = statistics.median(json_only) * 1e6, statistics.median(full) * 1e6
    return {"states": n, "json_us": before, "with_foxglove_us": after, "ratio": after / before,
            "step_share_%": 100 * after * 1e-6 / TICK_PERIOD,
            "json_bytes": len(texts[0]), "foxglove_bytes": foxglove,
            "load_1min": os.getloadavg()[0]}


def run_recording_bench(args: argparse.Namespace, robot: Robot) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    r = measure(robot, QUICK_STATES if args.quick else STATES)
    report = "\n".join([
        f"# Recorder's thread per state ({r['states']} states, load {r['load_1min']:.2f})", "",
        "| JSON state only (us) | with /tf and /target (us) | ratio | share of a 20 ms step "
        "| bytes: JSON state, /tf + /target (before zstd) |", "|---|---|---|---|---|",
        f"| {r['json_us']:.1f} | {r['with_foxglove_us']:.1f} | {r['ratio']:.1f}x "
        f"| {r['step_share_%']:.2f} % | {r['json_bytes']}, {r['foxglove_bytes']} |"])
    print(report)
    (out / "recording.md").write_text(report + "\n")
    (out / "recording.json").write_text(json.dumps(r, indent=2))
    return 0
