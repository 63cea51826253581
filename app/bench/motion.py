"""`python -m app bench motion`: the jerk-limited output stage's cost per control step, Ruckig's
two ways of stepping a variable dt, the stopping figures checked by a simulated stop (the stage
alone, and through the session: `motion_stops`), rate mode's tracking through the whole session
(the stick pushed, held, let go), and the soak's check of every step against every joint's
limits (`motion_soak`).

Goals follow a stick-like path (a smooth wander with jumps) at irregular dt, as samples arrive.
Figures are medians of per-step wall times on this machine (the load average is noted: another
process on the same cores moves them).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
from ruckig import InputParameter, OutputParameter, Ruckig, Trajectory

from app.bench.common import table
from app.bench.motion_soak import check_limits, soak
from app.bench.motion_stops import STEP as STOP_STEP
from app.bench.motion_stops import session_stops
from app.robot import Robot
from app.teleop.mapping import PadMapping, Sample
from app.teleop.motion.output import OutputStage, stopping_figures
from app.teleop.persistence import SavedState
from app.teleop.session import TeleopSession

STEP_DT = (0.008, 0.03)  # s: the spread of sample intervals (a 60 Hz pad, jittered)
PAD_RATE = 60.0  # Hz: the tracking runs' samples
PUSH, COAST = 2.5, 1.5  # s: the stick held deflected, then released (the deadman still held)
UP_TO_SPEED = 1.5  # s into the push: the ramp (the slowest joint's, 1.25 s) is over
SOAK_SECONDS = 60.0  # s of the session's clock
STICKS = {"-x": (-1.0, 0.0, 0.0, 0.0), "diagonal": (-0.6, 0.5, 0.6, 0.0)}


def goal_path(robot: Robot, n: int, seed: int = 11) -> tuple[np.ndarray, np.ndarray]:
    """n goals wandering from home (and jumping now and then), and n step lengths."""
    rng = np.random.default_rng(seed)
    span = robot.upper - robot.lower
    goals, goal = [], np.array(robot.home)
    for _ in range(n):
        jump = rng.random() < 0.01
        goal = rng.uniform(robot.lower, robot.upper) if jump else \
            np.clip(goal + rng.normal(scale=0.002, size=robot.dof) * span, robot.lower,
                    robot.upper)
        goals.append(goal)
    return np.array(goals), rng.uniform(*STEP_DT, size=n)


def _median_us(times: list[float]) -> float:
    return 1e6 * float(np.median(times))


def stage_cost(robot: Robot, goals: np.ndarray, dts: np.ndarray) -> dict:
    """Median and p99 wall time of one control step's stage work over the goal path: `track`
    (the tracking trajectory, and the controlled stop it is checked against where a stop could
    reach a limit) and `rest_joints` (where a stop now would end: every state's stop_joints)."""
    stage = OutputStage(robot, robot.home)
    times = []
    for goal, dt in zip(goals, dts, strict=True):
        start = time.perf_counter()
        stage.track(goal, None, float(dt))
        stage.rest_joints()
        times.append(time.perf_counter() - start)
    return {"median_us": _median_us(times), "p99_us": 1e6 * float(np.percentile(times, 99))}


def stepping_cost(robot: Robot, goals: np.ndarray, dts: np.ndarray) -> dict:
    """Ruckig alone, two ways to step a variable dt: `calculate` + `at_time(dt)` (what the
    stage does) against `update` with its delta_time set each step."""
    dof = robot.dof
    limits = {"max_velocity": robot.max_velocity.tolist(),
              "max_acceleration": (0.5 * robot.max_acceleration).tolist(),
              "max_jerk": (0.5 * robot.max_jerk).tolist()}
    figures = {}
    for name in ("calculate_at_time", "update_delta_time"):
        inp = InputParameter(dof)
        for key, value in limits.items():
            setattr(inp, key, value)
        inp.current_position = list(robot.home)
        inp.current_velocity = inp.current_acceleration = [0.0] * dof
        otg, trajectory, out = Ruckig(dof, 0.01), Trajectory(dof), OutputParameter(dof)
        times = []
        for goal, dt in zip(goals, dts, strict=True):
            start = time.perf_counter()
            inp.target_position = goal.tolist()
            if name == "calculate_at_time":
                otg.calculate(inp, trajectory)
                p, v, a = trajectory.at_time(float(dt))
                inp.current_position, inp.current_velocity, inp.current_acceleration = p, v, a
            else:
                otg.delta_time = float(dt)
                otg.update(inp, out)
                out.pass_to_input(inp)
            times.append(time.perf_counter() - start)
        figures[name] = {"median_us": _median_us(times)}
    return figures


def simulated_stops(robot: Robot, dt: float = 0.005) -> list[dict]:
    """Each joint alone at full speed, then each stop through the stage: measured time and
    distance beside the reported ones."""
    rows = []
    for i, reported in enumerate(stopping_figures(robot)):
        row = {**reported.as_dict()}
        for kind, emergency in (("controlled_stop", False), ("estop", True)):
            start = np.array(robot.home)
            start[i] = robot.lower[i] + 1e-3
            stage = OutputStage(robot, start)
            far, velocity = start.copy(), np.zeros(robot.dof)
            far[i], velocity[i] = robot.upper[i], robot.max_velocity[i]
            for _ in range(10_000):
                if abs(stage.state.velocity[i] - velocity[i]) < 1e-9 and \
                        abs(stage.state.acceleration[i]) < 1e-9:
                    break
                stage.track(far, velocity, dt)
            begin, steps = stage.state.position[i], 0
            while not stage.stop(dt, emergency).resting:
                steps += 1
            row[kind]["measured_time"] = (steps + 1) * dt
            row[kind]["measured_distance"] = float(stage.state.position[i] - begin)
        rows.append(row)
    return rows


class _Timed:
    """The session's output stage, with the wall time of every call into it added up."""

    def __init__(self, stage: OutputStage) -> None:
        self._stage, self.seconds = stage, 0.0

    def __getattr__(self, name: str) -> object:
        attr = getattr(self._stage, name)
        if not callable(attr):
            return attr

        def timed(*args: object, **kwargs: object) -> object:
            start = time.perf_counter()
            try:
                return attr(*args, **kwargs)
            finally:
                self.seconds += time.perf_counter() - start
        return timed


def tracking(robot: Robot, speed: str, axes: tuple[float, ...]) -> dict:
    """Rate mode from home on a simulated clock: the stick held at `axes` for PUSH s, then
    released. Once up to speed, the tool's distance from the target (measured joints) and the
    commanded pose's (the output stage's joints); after the release, how far the tool ever
    passes the target's final position along the motion; per control step, the session's
    wall time (with its state) and the output stage's share of it."""
    session = TeleopSession(robot, saved=SavedState(None, robot.home))
    timed = _Timed(session.output)
    session.output = timed  # type: ignore[assignment]
    deadman = PadMapping().deadman
    pressed = tuple(i == deadman for i in range(17))
    session.claim("bench", 0.0)
    session.samples("bench", [Sample(1, (0.0,) * 4, (False,) * 17)], 0.0)
    session.command("bench", "speed", speed)
    session.samples("bench", [Sample(2, (0.0,) * 4, (False,) * 17)], 0.0)
    tool, commanded, steps, stage, statuses = [], [], [], [], set()
    after = []
    n_push, n = round(PUSH * PAD_RATE), round((PUSH + COAST) * PAD_RATE)
    for k in range(n):
        t = (k + 1) / PAD_RATE
        timed.seconds = 0.0
        start = time.perf_counter()
        session.samples("bench", [Sample(k + 3, axes if k < n_push else (0.0,) * 4, pressed)], t)
        state = session.state()
        steps.append(time.perf_counter() - start)
        stage.append(timed.seconds)
        statuses.add(state.status)
        if k < n_push and t >= UP_TO_SPEED:
            tool.append(state.position_error)
            commanded.append(float(np.linalg.norm(
                robot.fk(timed.state.position)[:3, 3] - state.target.position)))
        elif k >= n_push:
            after.append(state.pose[:3, 3])
    direction = np.asarray(axes[:3]) * (1, -1, -1)  # the mapping's axis signs
    direction = direction / np.linalg.norm(direction)
    # the target stops where the shaped stick comes to rest, some way after the release
    final = session.target.position
    overshoot = max(float(np.dot(p - final, direction)) for p in after)
    return {"speed": speed, "tool_error_mm": 1000 * float(np.median(tool)),
            "tool_error_max_mm": 1000 * float(np.max(tool)),
            "commanded_error_mm": 1000 * float(np.median(commanded)),
            "commanded_error_max_mm": 1000 * float(np.max(commanded)),
            "overshoot_mm": 1000 * max(overshoot, 0.0), "statuses": sorted(statuses),
            "step_us": _median_us(steps), "stage_us": _median_us(stage)}


def run_motion_bench(args: argparse.Namespace, robot: Robot) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    n = 2_000 if args.quick else 20_000
    goals, dts = goal_path(robot, n)
    cost, stepping = stage_cost(robot, goals, dts), stepping_cost(robot, goals, dts)
    stops = simulated_stops(robot)
    through_session = session_stops(robot)
    tracks = [{"stick": name, **tracking(robot, speed, axes)} for name, axes in STICKS.items()
              for speed in ("normal", "fast")]
    seconds = 10.0 if args.quick else SOAK_SECONDS
    limits = check_limits(robot, soak(robot, seconds, seed=1))
    figures = {"steps": n, "stage": cost, "ruckig": stepping, "stops": stops,
               "session_stops": through_session, "tracking": tracks,
               "soak": {"seconds": seconds, **limits.as_dict()},
               "load_1min": os.getloadavg()[0]}
    rows, session_rows = ([[s["joint"], *(f"{s[k][f]:.3f}" for k in ("controlled_stop", "estop")
                                          for f in ("time", "measured_time", "distance",
                                                    "measured_distance"))]
                           for s in table_of] for table_of in (stops, through_session))
    shares = "; ".join(f"{how}: " + ", ".join(f"{name} {100 * share:.2f} %"
                                             for name, share in limits_of.items())
                       for how, limits_of in (("from velocities", limits.from_velocities),
                                              ("from joints", limits.from_joints)))
    header = ["joint", *(f"{k} {f}" for k in ("controlled", "e-stop")
                         for f in ("time s", "measured s", "distance", "measured"))]
    report = "\n".join([
        f"# Motion output stage ({n} steps, dt {STEP_DT[0]}-{STEP_DT[1]} s, load "
        f"{figures['load_1min']:.2f})", "",
        f"- output stage per step: median {cost['median_us']:.1f} us, p99 {cost['p99_us']:.1f} us",
        f"- Ruckig alone: calculate + at_time(dt) {stepping['calculate_at_time']['median_us']:.1f}"
        f" us, update with delta_time {stepping['update_delta_time']['median_us']:.1f} us "
        "(median)", "", "Stops from full speed (distance in m or rad), reported vs simulated through "
        "the stage at 5 ms steps:", "", table(header, rows), "",
        f"The same stops through the session (each joint alone homing at full speed, then the "
        f"deadman let go or the e-stop pressed; samples every {1000 * STOP_STEP:.1f} ms):", "",
        table(header, session_rows), "",
        f"Soak: {seconds:g} s of random stick paths at 60 Hz through the session (deadman "
        "releases, e-stops, mode and speed changes, changes of hands), "
        f"{limits.steps} steps; share within every joint's limits, {shares}; position-limit "
        f"overshoots: {limits.overshoots}", "",
        f"Rate mode through the session (stick held {PUSH} s then let go, {PAD_RATE:g} Hz): "
        f"errors once up to speed (from {UP_TO_SPEED} s), median / max in mm; the tool past "
        "the target's final position after the release; per step, the session's median wall "
        "time and the output stage's share:", "",
        table(["stick", "speed", "tool error", "commanded pose error", "overshoot mm",
               "step us", "stage us", "statuses"],
              [[t["stick"], t["speed"], f"{t['tool_error_mm']:.2f} / {t['tool_error_max_mm']:.2f}",
                f"{t['commanded_error_mm']:.2f} / {t['commanded_error_max_mm']:.2f}",
                f"{t['overshoot_mm']:.2f}", f"{t['step_us']:.0f}", f"{t['stage_us']:.0f}",
                " ".join(t["statuses"])] for t in tracks])])
    print(report)
    (out / "motion.md").write_text(report + "\n")
    (out / "motion.json").write_text(json.dumps(figures, indent=2))
    return 0
