"""Stops from full speed through the whole session (`python -m app bench motion`, and
tests/test_motion_stops.py): each joint alone driven at its max_velocity by the home request,
then the deadman let go (a controlled stop) or the e-stop pressed; the stopping time and distance
measured from the states beside the ones `GET /robot` reports (`output.stopping_figures`).

The stop begins at the last state before the release (the commanded state it brakes from) and
ends at the first state whose measured joints are at rest (AT_REST), so the measured time is the
reported one to within a step.
"""

from __future__ import annotations

import numpy as np

from app.robot import Robot
from app.teleop.mapping import PadMapping, Sample
from app.teleop.motion.output import stopping_figures
from app.teleop.persistence import SavedState
from app.teleop.session import TeleopSession

STEP = 1 / 240  # s: the samples' spacing (the figures are good to one step)
# /s: a measured speed below this is rest. A jerk-limited stop's speed falls to it sqrt(2e-5 / j)
# before the end (at most 3 ms, the mast's), and the servo's own tail falls below it within a step.
AT_REST = 1e-5
AT_SPEED = 1e-9  # relative: a joint this close to max_velocity, not accelerating, is at full speed
OFFSET = 2.5  # m or rad: how far from home the joint starts (room to reach full speed)


def full_speed_stop(robot: Robot, joint: int, emergency: bool) -> dict:
    """Joint `joint` alone from OFFSET off home, homing at full speed, then stopped; the
    measured time (s) and distance (m or rad)."""
    start = np.array(robot.home)
    start[joint] = min(start[joint] + OFFSET, robot.upper[joint] - 0.1)
    session = TeleopSession(robot, saved=SavedState(None, tuple(start)))
    deadman = PadMapping().deadman
    pressed = tuple(i == deadman for i in range(17))
    seq, now = 0, 0.0

    def send(buttons: tuple[bool, ...]) -> None:
        nonlocal seq, now
        seq, now = seq + 1, now + STEP
        session.samples("bench", [Sample(seq, (0.0,) * 4, buttons)], now)

    session.claim("bench", 0.0)
    send((False,) * 17)
    session.command("bench", "home")
    send((False,) * 17)  # homing needs a fresh press
    limit = robot.max_velocity[joint]
    for _ in range(round(30 / STEP)):
        send(pressed)
        command = session.output.state
        if abs(abs(command.velocity[joint]) - limit) <= AT_SPEED * limit \
                and command.acceleration[joint] == 0 and \
                abs(abs(session.state().velocities[joint]) - limit) <= 1e-6 * limit:
            break
    else:
        raise RuntimeError(f"joint {joint} never reached full speed")
    before = session.state()
    if emergency:
        session.command("bench", "estop")
    for _ in range(round(30 / STEP)):
        send(pressed if emergency else (False,) * 17)
        state = session.state()
        if np.all(np.abs(state.velocities) < AT_REST):
            break
    return {"time": state.time - before.time,
            "distance": float(abs(state.joints[joint] - before.joints[joint]))}


def session_stops(robot: Robot) -> list[dict]:
    """Per joint, both stops measured through the session beside the reported figures."""
    rows = []
    for i, reported in enumerate(stopping_figures(robot)):
        row = reported.as_dict()
        for kind, emergency in (("controlled_stop", False), ("estop", True)):
            measured = full_speed_stop(robot, i, emergency)
            row[kind]["measured_time"] = measured["time"]
            row[kind]["measured_distance"] = measured["distance"]
        rows.append(row)
    return rows
