"""Random stick steps on a scratch session: what warms every kernel a control step can call, and
what the step-time benchmark measures (`python -m app bench steps`).

`ik.warm_up` loads the solvers' kernels; a control step calls more than the solvers (the
singularity measure, position priority's rounds on the real arm's types, the slow-down's extra
solves), and numba compiles one version per argument type on first call. So the station runs a
scratch session through both modes and homing before it accepts an operator (safety: no step
compiles while an operator drives).
"""

from __future__ import annotations

import time

import numpy as np

from app import ik
from app.cell import CellClearance
from app.robot import Robot
from app.teleop.mapping import Sample
from app.teleop.persistence import SavedState
from app.teleop.records import TeleopConfig
from app.teleop.safety import EstopLatch
from app.teleop.session import TeleopSession

BUTTONS = 17
WARM_UP_STEPS = 120  # per mode: enough to meet the slow-down and position priority paths


def random_samples(config: TeleopConfig, rng: np.random.Generator, n: int, start_seq: int = 1
                   ) -> list[Sample]:
    """`n` position-pad samples with the deadman held: sticks on a random walk, at full
    deflection now and then, the d-pad's pitch and roll pressed at random."""
    m = config.mapping
    axes = np.zeros(4)
    samples = []
    for k in range(n):
        axes = np.clip(axes + rng.normal(0.0, 0.25, 4), -1.0, 1.0)
        if rng.random() < 0.05:
            axes = rng.choice([-1.0, 1.0], 4) * (rng.random(4) < 0.5)
        buttons = [False] * BUTTONS
        buttons[m.deadman] = True
        for b in (m.pitch_up, m.pitch_down, m.roll_left, m.roll_right):
            buttons[b] = bool(rng.random() < 0.1)
        samples.append(Sample(start_seq + k, tuple(axes.tolist()), tuple(buttons)))
    return samples


def drive(session: TeleopSession, samples: list[Sample], dt: float, client: str = "warm-up"
          ) -> list[float]:
    """Feed the samples one step each, `dt` apart on the session's clock; the wall time of
    each step, in seconds."""
    times = []
    now = 1000.0
    for sample in samples:
        now += dt
        start = time.perf_counter()
        session.samples(client, [sample], now)
        times.append(time.perf_counter() - start)
    return times


def armed_session(robot: Robot, config: TeleopConfig, mode: str,
                  clearance: CellClearance | None = None) -> TeleopSession:
    """A session with an operator, nothing latched, the deadman armed (sample 0), in `mode`
    (in the cell of `clearance`, when given)."""
    session = TeleopSession(robot, config, SavedState(None, robot.home, mode), estop=EstopLatch(),
                            clearance=clearance)
    session.claim("warm-up", 1000.0)
    session.samples("warm-up", [released(0)], 1000.0)
    return session


def released(seq: int) -> Sample:
    return Sample(seq, (0.0,) * 4, (False,) * BUTTONS)


def warm_up_session(robot: Robot, config: TeleopConfig,
                    clearance: CellClearance | None = None) -> None:
    """Load every kernel a control step can call (see the module's docstring), the avoidance's
    too when the station has a cell."""
    ik.warm_up()
    rng = np.random.default_rng(0)
    for mode in ("rate", "absolute"):
        session = armed_session(robot, config, mode, clearance)
        drive(session, random_samples(config, rng, WARM_UP_STEPS), config.default_dt)
        session.command("warm-up", "home")
        session.samples("warm-up", [released(WARM_UP_STEPS + 1)], 2000.0)
        drive(session, random_samples(config, rng, 5, WARM_UP_STEPS + 2), config.default_dt)
