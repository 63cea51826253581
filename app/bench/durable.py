"""Durable before acknowledged (safety R13), measured: a station killed at the worst moments comes
back latched; one stopped cleanly comes back as it was.

Each run chains station processes on one state directory: each does something, is stopped
(SIGKILL or SIGTERM), and the next, started on the same directory, reads the first state an
observer gets before doing the next thing.
Used by `python -m app bench faults` (20 runs each) and tests/test_durable.py (a few).
"""

from __future__ import annotations

import asyncio
import signal
import tempfile

import numpy as np

from app.bench.teleop import first_state, joints_at_rest, operator, send_pad, station_process


async def _estop_acknowledged(url: str) -> None:
    """Drive, send the e-stop command, return the moment its latched state arrives."""
    async with operator(url) as ws:
        for k in range(20):
            await send_pad(ws, 10 + k, (0.6, 0.3, 0, 0), True)
            await asyncio.sleep(1 / 60)
        await ws.command("estop")
        while True:
            msg = await ws.recv_json()
            if msg.get("type") == "state" and msg["estop"]:
                return


async def _driving(url: str) -> list[float]:
    """Drive until the arm moves, and keep sending: the joints of the last state seen."""
    async with operator(url) as ws:
        joints: list[float] = []
        for k in range(40):
            await send_pad(ws, 10 + k, (0.6, 0.3, 0, 0), True)
            msg = await ws.recv_json()
            if msg.get("type") == "state":
                joints = msg["joints"]
            await asyncio.sleep(1 / 60)
        return joints


async def _parked(url: str) -> list[float]:
    """Drive a little, release the deadman, and wait for the arm to rest: its joints."""
    await _driving(url)
    return await joints_at_rest(url)


def _chain(robot_file: str | None) -> list[dict]:
    """One run: four station processes in turn on one state directory, each stopped at once
    after what it was asked (SIGKILL after an acknowledged e-stop, SIGKILL while driving,
    SIGTERM when parked). Each restart's first state is what the stop before it left; the same
    station then does the next act (a station that starts latched is reset by its operator)."""
    acts = [(_estop_acknowledged, signal.SIGKILL), (_driving, signal.SIGKILL),
            (_parked, signal.SIGTERM)]
    results: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="dpso-bench-durable-") as state:
        args = ("--state-dir", state)
        seen: list[float] | None = None
        for k in range(len(acts) + 1):
            with station_process(robot_file, args) as station:
                if k:
                    after = asyncio.run(first_state(station.url))
                    moved = 0.0 if not seen else float(np.max(np.abs(np.subtract(after["joints"],
                                                                                 seen))))
                    results.append({"latched": after["estop"], "reason": after["estop_reason"],
                                    "moved": moved})
                if k < len(acts):
                    act, stop = acts[k]
                    seen = asyncio.run(act(station.url))
                    station.process.send_signal(stop)
                    station.process.wait(timeout=30)
    return results


def restarts(robot_file: str | None, runs: int) -> dict:
    """SIGKILL right after an e-stop is acknowledged, SIGKILL while driving, SIGTERM when
    parked: how many restarts came back latched (and why), and how far the joints were from
    where the arm last reported them."""
    kill_estop, kill_drive, term = zip(*(_chain(robot_file) for _ in range(runs)), strict=True)
    unclean = "the station stopped uncleanly at"
    return {
        "runs": runs,
        "kill_after_estop_latched": sum(r["latched"] for r in kill_estop),
        # the e-stop's own reason survived: it was on disk before its state was sent
        "kill_after_estop_reason_kept": sum("e-stop pressed by" in (r["reason"] or "")
                                            for r in kill_estop),
        "kill_while_driving_latched": sum(r["latched"] and r["reason"].startswith(unclean)
                                          for r in kill_drive),
        "kill_while_driving_moved_max": max(r["moved"] for r in kill_drive),
        "sigterm_latched": sum(r["latched"] for r in term),
        "sigterm_moved_max": max(r["moved"] for r in term),
        "example_reason": kill_drive[0]["reason"],
    }
