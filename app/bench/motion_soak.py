"""The motion soak of `python -m app bench motion` (and tests/test_motion_soak.py): random stick
paths through the whole session at 60 Hz with deadman releases, e-stops and resets, mode and speed
changes and changes of hands, and the check that every step stayed within every joint's limits.

The check reads only what the states report (`time`, `joints`, `velocities`) and the robot's
limits, never the output stage: from the velocities, the acceleration as their difference over
`time` and the jerk as the difference of those; from the joints, the same by finite differences
one order higher. Divided differences of a motion whose velocity, acceleration or jerk stays
within a bound stay within it too (each is that derivative at some instant between the samples),
so a step over a bound is a step the arm really made over it. A position-limit overshoot is a
state whose joints are outside the limits or on them (the simulated arm's hard stops).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from app.robot import Robot
from app.teleop.mapping import SPEEDS, PadMapping, Sample
from app.teleop.persistence import SavedState
from app.teleop.records import TeleopState
from app.teleop.session import TeleopSession

RATE = 60.0  # Hz: the pad's samples, and the control loop's ticks when none come
TOLERANCE = 1e-6  # relative: floating-point slack on a bound (the stage works in doubles)
CLIENTS = ("left", "right")  # the two operators that hand over to each other
# Per second, how often each event happens (a Poisson stream each).
EVENTS = {"release": 1 / 6, "estop": 1 / 12, "mode": 1 / 15, "speed": 1 / 10, "hands": 1 / 20}
PAUSE = (0.3, 1.5)  # s: how long a released deadman, a latch or a hand-over lasts


@dataclass(frozen=True)
class Record:
    """What the check reads of one state."""

    time: float
    joints: np.ndarray
    velocities: np.ndarray

    @classmethod
    def of(cls, state: TeleopState) -> Record:
        return cls(state.time, np.array(state.joints), np.array(state.velocities))


class _Operator:
    """The two clients' pad: a smooth random stick, the deadman, the session's clock."""

    def __init__(self, session: TeleopSession, rng: np.random.Generator) -> None:
        self.session, self.rng = session, rng
        self.client, self.seq, self.now = CLIENTS[0], 0, 0.0
        self.axes = np.zeros(4)
        self.deadman = PadMapping().deadman

    def arm(self) -> None:
        """Claim control and show the deadman released (it arms on being seen up)."""
        self.session.claim(self.client, self.now)
        self.sample(False)

    def sample(self, deadman: bool) -> None:
        self.seq += 1
        buttons = tuple(i == self.deadman and deadman for i in range(17))
        self.session.samples(self.client, [Sample(self.seq, tuple(self.axes.tolist()),
                                                  buttons)], self.now)

    def wander(self) -> None:
        """The stick drifts (a slow random walk, now and then let go to the centre)."""
        if self.rng.random() < 0.005:
            self.axes = np.zeros(4)
        else:
            self.axes = np.clip(self.axes + self.rng.normal(scale=0.06, size=4), -1.0, 1.0)


def soak(robot: Robot, seconds: float, seed: int = 0) -> list[Record]:
    """Drive a session for `seconds` of its clock; the record of every state it reported."""
    rng = np.random.default_rng(seed)
    session = TeleopSession(robot, saved=SavedState(None, robot.home))
    pad = _Operator(session, rng)
    pad.arm()
    records, paused_until, pause = [], 0.0, None
    for k in range(round(seconds * RATE)):
        pad.now = (k + 1) / RATE
        if pause is not None and pad.now >= paused_until:
            _resume(session, pad, pause)
            pause = None
        if pause is None:
            pause = _event(session, pad, rng)
            if pause is not None:
                paused_until = pad.now + rng.uniform(*PAUSE)
        if pause == "hands":  # nobody holds control: the stop goes on at the loop's ticks
            session.tick(pad.now)
        else:
            pad.wander()
            pad.sample(pause is None)
        records.append(Record.of(session.state()))
    return records


def _event(session: TeleopSession, pad: _Operator, rng: np.random.Generator) -> str | None:
    """At most one event this step, by its rate; returns the pause it starts, if any."""
    for name, rate in EVENTS.items():
        if rng.random() >= rate / RATE:
            continue
        if name == "hands":
            session.release(pad.client)
            return name
        if name == "release":
            return name
        action, value = {"estop": ("estop", None),
                         "mode": ("mode", "absolute" if session.safety.mode == "rate" else "rate"),
                         "speed": ("speed", str(rng.choice(SPEEDS)))}[name]
        session.command(pad.client, action, value)
        return "estop" if name == "estop" else None
    return None


def _resume(session: TeleopSession, pad: _Operator, pause: str) -> None:
    """The end of a pause: the e-stop reset, or the other client takes over; the deadman is
    seen released (the rearm every hold asks for)."""
    if pause == "estop":
        session.command(pad.client, "reset")
    if pause == "hands":
        pad.client = CLIENTS[1 - CLIENTS.index(pad.client)]
        pad.arm()
    else:
        pad.sample(False)


@dataclass(frozen=True)
class LimitCheck:
    """Shares of steps within each limit (1.0: every one), by the two ways of measuring, and
    the position-limit overshoots."""

    steps: int
    from_velocities: dict[str, float]  # velocity, acceleration, jerk
    from_joints: dict[str, float]
    overshoots: int

    def as_dict(self) -> dict:
        return {"steps": self.steps, "from_velocities": self.from_velocities,
                "from_joints": self.from_joints, "overshoots": self.overshoots}


def check_limits(robot: Robot, records: list[Record]) -> LimitCheck:
    """Every step's velocity, acceleration and jerk against every joint's limits (see the
    module's docstring), and the states on or past a position limit."""
    t = np.array([r.time for r in records])
    keep = np.concatenate([[True], np.diff(t) > 0])  # a state without a step of its own
    t = t[keep]
    q = np.array([r.joints for r in records])[keep]
    v = np.array([r.velocities for r in records])[keep]
    limits = {"velocity": robot.max_velocity, "acceleration": robot.max_acceleration,
              "jerk": robot.max_jerk}
    dt = np.diff(t)[:, None]
    mean_v = np.diff(q, axis=0) / dt  # velocity over each step
    accel_v = np.diff(v, axis=0) / dt  # acceleration over each step, from the velocities
    # second and third divided differences of the joints, and the second of the velocities
    accel_q = np.diff(mean_v, axis=0) / ((dt[1:] + dt[:-1]) / 2)
    jerk_v = np.diff(accel_v, axis=0) / ((dt[1:] + dt[:-1]) / 2)
    jerk_q = np.diff(accel_q, axis=0) / ((t[3:] - t[:-3])[:, None] / 3)
    within = {name: lambda x, lim=limit: float(np.mean(np.all(
        np.abs(x) <= lim * (1 + TOLERANCE) + 1e-12, axis=1))) for name, limit in limits.items()}
    overshoots = int(np.sum(np.any((q <= robot.lower) | (q >= robot.upper), axis=1)))
    return LimitCheck(
        len(t),
        {"velocity": within["velocity"](v), "acceleration": within["acceleration"](accel_v),
         "jerk": within["jerk"](jerk_v)},
        {"velocity": within["velocity"](mean_v), "acceleration": within["acceleration"](accel_q),
         "jerk": within["jerk"](jerk_q)},
        overshoots)
