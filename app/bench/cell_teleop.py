"""`python -m app bench cell`, the teleop figure: random stick paths through the session in the
vessel cell, in rate and in absolute mode, each state's joints measured again by coal.

- Violations: steps whose state has any pair closer than stop_distance - 1 mm, by coal on
  capsules from the Python FK (`cell.reference_pairs`), not the kernels: must be 0.
- Away and along: each rate step that starts with a pair closer than slow_distance is also
  taken without the cell (the same policy, other limits, seed, status memory and shaped stick
  command, from the same state and the output stage's same commanded state); where that step
  brings no near pair closer, the cell's step must keep >= 95 % of its motion: the ratio of the
  two target steps' lengths (translation, or the angle of a pure turn).
- Both get SOLVE_BUDGET of IK per step (the station's default is 4 ms), so that the comparison is
  the cell's, not a loaded machine's.
- Cost: the avoidance limit's own time per rate step and the closest pair's per state (every
  state carries it), median and p99.
"""

from __future__ import annotations

import multiprocessing
import time
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np

from app.bench.cell import reference_pairs
from app.bench.common import table
from app.cell import Cell, CellClearance
from app.errors import DpsoError
from app.pose import Target, geodesic_angle
from app.robot import Robot
from app.teleop.mapping import SPEEDS, Command, Sample
from app.teleop.motion.forecast import Forecast
from app.teleop.motion.hysteresis import StatusMemory
from app.teleop.motion.limits import ClearanceLimit, StepContext
from app.teleop.motion.outcome import Outcome
from app.teleop.motion.output import OutputStage
from app.teleop.motion.policies import RatePolicy
from app.teleop.motion.solver import StepSolver
from app.teleop.persistence import SavedState
from app.teleop.records import TeleopConfig
from app.teleop.safety import EstopLatch
from app.teleop.session import TeleopSession
from app.teleop.warm_up import random_samples, released

MODES = ("rate", "absolute")
STEP_SECONDS = 0.05
PATH_STEPS = 30  # 1.5 s of stick per path
# m: a path starts where the closest pair is this far apart, near enough to meet obstacles
START_CLEARANCE = (0.03, 0.3)
KEPT = 0.95  # of the motion without the cell, for a step away from or along an obstacle
VIOLATION = 1e-3  # m under stop_distance that counts as a violation
KEPT_VIOLATIONS = 20  # per mode and process: where they happened (`replay`'s key, the step)
# s of IK per step, for the session and its twin without the cell alike: on a shared machine the
# station's 4 ms is often cut short by other processes, and the comparison must not be the load's
SOLVE_BUDGET = 0.02
CHECKED_WITHIN = 0.25  # m: coal measures the obstacle pairs whose bounding spheres are closer


class Timed:
    """A callable's own time per call, in microseconds."""

    def __init__(self, call) -> None:
        self.call, self.us = call, []

    def __call__(self, *args):
        start = time.perf_counter_ns()
        try:
            return self.call(*args)
        finally:
            self.us.append((time.perf_counter_ns() - start) / 1e3)


def _starts(robot: Robot, clearance: CellClearance, rng: np.random.Generator, n: int
            ) -> list[np.ndarray]:
    """n random joint vectors whose closest pair is START_CLEARANCE apart, away from
    singularities."""
    out: list[np.ndarray] = []
    low, high = START_CLEARANCE
    while len(out) < n:
        q = robot.random_joints(rng, 1)[0]
        if low <= clearance.distance(q) <= high and \
                robot.singularity(q).min_singular_value > TeleopConfig().singularity_slow:
            out.append(q)
    return out


class Shaped:
    """The session's command shaper, keeping the command it shaped last (the one its rate
    policy was given: the stick ramped as the joints can follow)."""

    def __init__(self, step) -> None:
        self.step, self.last = step, None

    def __call__(self, *args) -> Command:
        self.last = self.step(*args)
        return self.last


def _free_step(session: TeleopSession, free: RatePolicy, command: Command, joints: np.ndarray,
               target: Target, goal: np.ndarray, memory: StatusMemory, motion: OutputStage
               ) -> Outcome:
    """The step the session's rate policy takes without the cell from the same state, on the
    same shaped command (`motion`: an output stage at the session's commanded state before
    its step)."""
    c = session.config
    solver = StepSolver(session.robot, (c.tolerance_position, c.tolerance_orientation),
                        c.solve_budget, max(session.safety.seq, 0), session.seams)
    ctx = StepContext(session.robot, joints, target, goal, STEP_SECONDS, solver, motion)
    return free.step(command, ctx, memory)


def _length(start: Target, end: Target) -> float:
    """A target step's length: its translation (m), or for a pure turn its angle (rad)."""
    moved = float(np.linalg.norm(end.position - start.position))
    if moved > 1e-9 or start.rotation is None or end.rotation is None:
        return moved
    return geodesic_angle(start.rotation, end.rotation)


def teleop_figures(robot: Robot, clearance: CellClearance, paths: int, seed: int = 2026,
                   jobs: int = 1) -> dict:
    """The module's figures over `paths` random stick paths per mode, split over `jobs`
    processes (each its own share of the paths, from its own seed: seed + its index)."""
    shares = [paths // jobs + (k < paths % jobs) for k in range(max(jobs, 1))]
    if len(shares) == 1:
        parts = [_teleop_part(robot, clearance, paths, seed)]
    else:
        spawn = multiprocessing.get_context("spawn")  # no fork of numba's or coal's threads
        with ProcessPoolExecutor(len(shares), mp_context=spawn) as pool:
            parts = list(pool.map(_teleop_part_of, [(robot, clearance.cell, n, seed + k)
                                                     for k, n in enumerate(shares) if n]))
    return _merged(parts, paths)


def _teleop_part_of(args: tuple[Robot, Cell, int, int]) -> dict:
    """One process's share (a picklable entry point: the clearance is built again there)."""
    robot, cell, paths, seed = args
    return _teleop_part(robot, CellClearance(robot, cell), paths, seed)


@dataclass(frozen=True)
class StickPath:
    """One random stick path: where it starts, at what speed, and its samples."""

    mode: str
    index: int
    start: np.ndarray
    speed: str
    samples: list[Sample]

    def replay_key(self, seed: int, paths: int) -> str:
        """What `bench cell --replay` takes to run this path again."""
        return f"{seed}:{paths}:{self.mode}:{self.index}"


def _paths(robot: Robot, clearance: CellClearance, config: TeleopConfig,
           rng: np.random.Generator, paths: int) -> Iterator[StickPath]:
    """`paths` random stick paths per mode, rate then absolute, all drawn from `rng` in this
    order (so one path is drawn again from the same seed and count)."""
    for mode in MODES:
        for index, q in enumerate(_starts(robot, clearance, rng, paths)):
            speed = SPEEDS[int(rng.integers(len(SPEEDS)))]
            yield StickPath(mode, index, q, speed, random_samples(config, rng, PATH_STEPS))


def _session(robot: Robot, config: TeleopConfig, clearance: CellClearance, path: StickPath
             ) -> TeleopSession:
    """A session in the cell at the path's start, mode and speed, the bench in control."""
    session = TeleopSession(robot, config, SavedState(None, tuple(path.start), path.mode,
                                                      path.speed),
                            estop=EstopLatch(), clearance=clearance)
    session.claim("bench", 0.0)
    session.samples("bench", [released(0)], 0.0)
    return session


def _teleop_part(robot: Robot, clearance: CellClearance, paths: int, seed: int) -> dict:
    """The raw counts and samples of `paths` random stick paths per mode."""
    config = TeleopConfig(solve_budget=SOLVE_BUDGET, min_solve_budget=SOLVE_BUDGET)
    stop, slow = config.stop_distance, config.slow_distance
    out: dict = {"stop_distance": stop, "slow_distance": slow, "closest_us": [], "limit_us": []}
    for mode in MODES:
        out[mode] = {"steps": 0, "violations": 0, "where": [], "least": np.inf, "collision": 0,
                     "near": 0, "ratios": []}
    stage = Forecast(robot)
    for path in _paths(robot, clearance, config, np.random.default_rng(seed), paths):
        figures = out[path.mode]
        session = _session(robot, config, clearance, path)
        limit = next(x for x in session._rate.pose_limits if isinstance(x, ClearanceLimit))
        limit.apply = timed_limit = Timed(limit.apply)  # type: ignore[method-assign]
        session._shaper.step = shaped = Shaped(session._shaper.step)  # type: ignore[method-assign]
        free = RatePolicy(session.workspace, *(
            tuple(x for x in limits if not isinstance(x, ClearanceLimit))
            for limits in (session._rate.pose_limits, session._rate.position_limits)))
        now = 0.0
        for steps_in_path, sample in enumerate(path.samples):
            shaped.last = None
            joints, target, goal = session.joints, session.target, session.goal.copy()
            memory, commanded = session._memory, session.output.state
            d0 = {(p.link, p.other): p.distance for p in clearance.within(joints, slow)}
            now += STEP_SECONDS
            session.samples("bench", [sample], now)
            state = session.state()
            start = time.perf_counter_ns()
            clearance.closest(state.joints)  # what the state paid for its clearance
            out["closest_us"].append((time.perf_counter_ns() - start) / 1e3)
            figures["steps"] += 1
            distance = reference_pairs(clearance, state.joints, CHECKED_WITHIN)[0][0]
            figures["least"] = min(figures["least"], float(distance))
            if distance < stop - VIOLATION:
                figures["violations"] += 1
                if len(figures["where"]) < KEPT_VIOLATIONS:
                    figures["where"].append({
                        "replay": path.replay_key(seed, paths), "step": steps_in_path,
                        "speed": path.speed, "distance": float(distance),
                        "status": state.status, "joints": state.joints.tolist()})
            figures["collision"] += state.status == "collision"
            if path.mode != "rate" or not d0 or shaped.last is None:
                continue
            figures["near"] += 1
            free_step = _free_step(session, free, shaped.last, joints, target, goal, memory,
                                   stage.start_at(commanded))
            after = {(p.link, p.other): p.distance
                     for p in clearance.within(free_step.goal, 1.0)}
            free_length = _length(target, free_step.target)
            if free_length > 1e-9 and all(after.get(k, np.inf) >= d - 1e-4
                                          for k, d in d0.items()):
                figures["ratios"].append(_length(target, state.target) / free_length)
        out["limit_us"] += timed_limit.us
    return out


def replay(robot: Robot, clearance: CellClearance, key: str) -> list[dict]:
    """One path of the bench again, from its replay key (SEED:PATHS:MODE:INDEX, as a violation
    names it): each step's status, closest pair by coal, joints and commanded velocities."""
    try:
        seed_text, paths_text, mode, index_text = key.split(":")
        seed, paths, index = int(seed_text), int(paths_text), int(index_text)
    except ValueError:
        raise DpsoError(f"--replay takes SEED:PATHS:MODE:INDEX (as a violation names it), "
                        f"got {key!r}") from None
    if mode not in MODES or not 0 <= index < paths:
        raise DpsoError(f"--replay: the mode is one of {list(MODES)} and the index is in "
                        f"[0, {paths}), got {key!r}")
    config = TeleopConfig(solve_budget=SOLVE_BUDGET, min_solve_budget=SOLVE_BUDGET)
    path = next(p for p in _paths(robot, clearance, config, np.random.default_rng(seed), paths)
                if (p.mode, p.index) == (mode, index))
    session = _session(robot, config, clearance, path)
    trace, now = [], 0.0
    for step, sample in enumerate(path.samples):
        now += STEP_SECONDS  # as the bench's own clock adds up
        session.samples("bench", [sample], now)
        state = session.state()
        pairs = reference_pairs(clearance, state.joints, CHECKED_WITHIN)
        trace.append({"step": step, "status": state.status, "message": state.message,
                      "distance": float(pairs[0][0]), "pair": list(pairs[0][1:]),
                      "joints": state.joints.tolist(),
                      "velocities": session.output.state.velocity.tolist(),
                      "axes": list(sample.axes)})
    return trace


def _merged(parts: list[dict], paths: int) -> dict:
    """The figures of all the parts together."""
    first = parts[0]
    out: dict = {"paths_per_mode": paths, "steps_per_path": PATH_STEPS,
                 "step_seconds": STEP_SECONDS, "stop_distance": first["stop_distance"],
                 "slow_distance": first["slow_distance"]}
    for mode in ("rate", "absolute"):
        r = np.array([x for p in parts for x in p[mode]["ratios"]])
        out[mode] = {"steps": sum(p[mode]["steps"] for p in parts),
                     "violations": sum(p[mode]["violations"] for p in parts),
                     "violations_first": [w for p in parts for w in p[mode]["where"]],
                     "least_distance_m": min(p[mode]["least"] for p in parts),
                     "steps_collision_status": sum(p[mode]["collision"] for p in parts),
                     "steps_starting_near": sum(p[mode]["near"] for p in parts),
                     "away_or_along_steps": len(r),
                     "away_or_along_kept_95": float(np.mean(r >= KEPT)) if len(r) else None,
                     "away_or_along_ratio_min": float(r.min()) if len(r) else None,
                     "away_or_along_ratio_median": float(np.median(r)) if len(r) else None}
    costs = (("avoidance limit per rate step", "limit_us"), ("closest pair per state",
                                                             "closest_us"))
    out["cost_us"] = {name: {"median": float(np.median(v)), "p99": float(np.percentile(v, 99))}
                      for name, key in costs if (v := [x for p in parts for x in p[key]])}
    return out


def teleop_report(f: dict) -> str:
    """The teleop figure as Markdown."""
    rows = []
    for mode in ("rate", "absolute"):
        m = f[mode]
        kept = m["away_or_along_kept_95"]
        rows.append([mode, str(m["steps"]), str(m["violations"]), f"{m['least_distance_m']:.4f}",
                     str(m["steps_collision_status"]), str(m["away_or_along_steps"]),
                     "-" if kept is None else f"{100 * kept:.1f} %",
                     "-" if kept is None else f"{m['away_or_along_ratio_min']:.3f}"])
    cost = [[k, f"{v['median']:.1f}", f"{v['p99']:.1f}"] for k, v in f["cost_us"].items()]
    return "\n".join([
        f"## Teleop in the cell: {f['paths_per_mode']} random stick paths per mode, "
        f"{f['steps_per_path']} steps of {1000 * f['step_seconds']:.0f} ms each", "",
        f"Violations: states with a pair closer than stop_distance - 1 mm "
        f"({f['stop_distance'] - VIOLATION:.3f} m) by coal. Away or along: rate steps starting "
        f"within slow_distance ({f['slow_distance']} m) that, taken without the cell, bring no "
        "near pair closer; kept: their target step with the cell at >= 95 % of it without.", "",
        table(["mode", "steps", "violations", "least m (coal)", "collision status",
               "away/along steps", "kept >= 95 %", "least ratio"], rows), "",
        table(["cost", "median us", "p99 us"], cost), "",
        *(f"- {mode} violation: step {w['step']} of `--replay {w['replay']}` "
          f"({w['speed']}, {w['status']}): {w['distance']:.4f} m"
          for mode in ("rate", "absolute") for w in f[mode]["violations_first"][:10])])
