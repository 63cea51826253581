"""Position priority (`SolveOptions(priority="position")`): the position within its tolerance
whenever it is reachable, and there the smallest orientation error the solver can find.

This is the paper's dual swarm taken at its word. Section 3.2 gives PSO-1 the position and lets
PSO-2 "adjust the joint variables in such a way that the end effector position remains the same
but the desired orientation is obtained" (Step 8). On this 6-DOF arm a position leaves a 3-D
family of joint vectors whose orientations cover only part of SO(3), and a full pose target is
often outside it (a third of the absolute-mode square, `python -m app bench`, section "Position
priority"). The pose solve then answers `reached: false` with a compromise on both errors. Here
the compromise is explicit: PSO-1 ranks the swarm on the position, PSO-2 on eq. 18 around its
best, and each of the best candidates of both is solved by a constrained least-squares polish
(`priority_kernels.constrained_solve`: the position held to first order at every step,
the orientation minimised in what it leaves free, joint limits as an active set). The best answer
is the one with the position within tolerance and the smallest geodesic orientation error.

- Cold: rounds of that search until the full pose is reached, or the best minimum has been found
  by `agreement` candidates (the same constrained minimum from independent starts: the search
  has most likely seen the best basin), after at least `min_rounds` and at most `max_rounds`
  rounds. A position that is not reached keeps the search going to the time budget, as the
  position solve does.
- Warm (seed_joints): the local path first, the same constrained solve from the seed with
  steps capped at `local_max_step` (the answer stays on the seed's branch, downhill from it;
  branch "local"). Only if it does not reach the position does the search widen: swarms around
  the seed with growing spreads, then the whole joint space, stopping at the first round that
  reaches the position; among minima within `agree` of each other the one nearest the seed wins.
- In a cell (SolveOptions.clearance): the swarms and the pose round carry its penalty as dpso's
  do, and an answer inside its stop distance has missed the position (`offer`'s `blocked`): a
  local one sends the search wider.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np

from app import dh_kernels
from app.ik import dpso_kernels as dk
from app.ik import lm
from app.ik import priority_kernels as pk
from app.ik.base import Attempt, Problem
from app.ik.dpso import (
    COEFFICIENTS,
    NO_CENTERS,
    POLISH_MARGIN,
    _particles,
    _scheduled,
)
from app.ik.dpso import DEFAULT_SETTINGS as DPSO_SETTINGS
from app.ik.dpso_paper import VMAX_FRACTION
from app.pose import Target

NO_SEED = np.empty(0)


@dataclass(frozen=True)
class PrioritySettings:
    """Tuning of position priority; the defaults are the measured choice (bench, section
    "Position priority")."""

    pso1_schedule: tuple[int, ...] = (0, 0, 2, 4)
    pso2_schedule: tuple[int, ...] = (0, 0, 1, 2)
    position_switch: float = 0.05  # m: PSO-1 hands over once its best is this close
    pso2_spread: float = 0.05
    candidates: int = 8  # constrained solves per round
    iterations: int = 40  # steps of one constrained solve from a swarm candidate
    max_step: float = 1.0  # rad or m per joint per step (the trust radius' ceiling)
    band: float = 0.5  # the orientation descends once the position is within band * tolerance
    damping: float = 1e-3  # initial Levenberg damping
    stall: float = 1e-5  # a step lowering the merit by less than this of it: done
    agree: float = 1e-4  # rad: two minima this close are the same one
    agreement: int = 3  # candidates that found the best minimum before a cold search stops
    min_rounds: int = 2
    max_rounds: int = 4
    local_pose_iterations: int = 6  # warm start: steps of the pose's local solve tried first
    local_iterations: int = 100  # warm start: the local constrained solve's steps
    local_max_step: float = 0.2  # rad or m per joint per step of the local solve
    near_factor: float = 1.2  # as DpsoSettings: the reached local answer nearest the seed
    near_slack: float = 0.05
    near_inside: float = 0.9
    warm_spreads: tuple[float, ...] = (0.02, 0.1, 0.3)
    pose_first: bool = True  # cold: the pose solve's first round first
    extra_rounds: int = 3  # rounds looking for an exact answer once one is within tolerance
    near_miss: float = 2.0  # best orientation error within this many tolerances:
    near_miss_rounds: int = 12  # search up to this many rounds for the full pose
    position_check: int = 12  # steps to bring the position inside its band, or give up
    orientation_check: int = 8  # then steps to come within give_up_margin of the best
    give_up_margin: float = 0.3  # rad
    newton_switch: float = 0.05  # m: Newton steps once the position is this close (PSO-1 hands
    # over to PSO-2 at the same distance) or within band * tolerance

    @cached_property
    def params(self) -> np.ndarray:
        return _array({pk.POSITION_SWITCH: self.position_switch, pk.PSO2_SPREAD: self.pso2_spread,
                       pk.VMAX_FRACTION: VMAX_FRACTION})

    @cached_property
    def local_pose(self) -> np.ndarray:
        """lm.local_least_squares' settings for the warm start's brief pose solve (dpso's,
        capped at local_pose_iterations)."""
        values = DPSO_SETTINGS.local_params.copy()
        values[lm.MAX_ITERATIONS] = self.local_pose_iterations
        return values

    @cached_property
    def search(self) -> np.ndarray:
        """constrained_solve' settings for the swarm's candidates."""
        return self._settings(self.iterations, self.max_step, math.inf)

    @cached_property
    def local(self) -> np.ndarray:
        """constrained_solve' settings for the warm start's local solve."""
        return self._settings(self.local_iterations, self.local_max_step, self.near_factor)

    def _settings(self, iterations: int, max_step: float, near_factor: float) -> np.ndarray:
        return _array({pk.MAX_ITERATIONS: iterations, pk.MAX_STEP: max_step, pk.BAND: self.band,
                       pk.DAMPING: self.damping, pk.STALL: self.stall,
                       pk.NEAR_FACTOR: near_factor, pk.NEAR_SLACK: self.near_slack,
                       pk.INSIDE: self.near_inside, pk.CANDIDATES: self.candidates,
                       pk.AGREE: self.agree, pk.POSITION_CHECK: self.position_check,
                       pk.ORIENTATION_CHECK: self.orientation_check,
                       pk.GIVE_UP_MARGIN: self.give_up_margin,
                       pk.NEWTON_SWITCH: self.newton_switch})


def _array(values: dict[int, float]) -> np.ndarray:
    out = np.empty(len(values))
    for index, value in values.items():
        out[index] = value
    return out


DEFAULT_SETTINGS = PrioritySettings()


class _Work:
    """The pose round's best answer so far (dpso_kernels' info layout) and the work spent."""

    def __init__(self, dof: int) -> None:
        self.joints = np.empty(dof)
        self.info = np.zeros(dk.INFO_SIZE)
        self.info[dk.NOT_REACHED], self.info[dk.ERROR] = 1.0, np.inf
        self.local = 0

    def attempt(self, rounds: int) -> Attempt:
        """The search's answer (branch "global") after `rounds` rounds."""
        info = self.info
        iterations = {"pso1": int(info[dk.PSO1_IT]), "pso2": int(info[dk.PSO2_IT]),
                      "polish": int(info[dk.POLISH_IT]), "local": self.local, "rounds": rounds}
        return Attempt(self.joints, iterations, int(info[dk.EVALUATIONS]))


class _Best:
    """The best answer so far in priority_round's info layout, and the work spent."""

    def __init__(self, dof: int) -> None:
        self.joints = np.empty(dof)
        self.info = np.zeros(pk.INFO_SIZE)
        self.info[pk.MISSED] = 1.0
        self.info[pk.ERROR] = self.info[pk.CHANGE] = np.inf
        self.local = 0

    @property
    def position_reached(self) -> bool:
        return not self.info[pk.MISSED]

    def attempt(self, rounds: int) -> Attempt:
        info = self.info
        iterations = {"pso1": int(info[pk.PSO1_IT]), "pso2": int(info[pk.PSO2_IT]),
                      "polish": int(info[pk.STEPS]), "local": self.local, "rounds": rounds}
        return Attempt(self.joints, iterations, int(info[pk.EVALUATIONS]))


def solve_position_priority(problem: Problem, rng: np.ndarray, deadline: float,
                            settings: PrioritySettings = DEFAULT_SETTINGS) -> Attempt:
    """Position priority for a target with an orientation (a position-only target is the
    position solve itself: `ik.solve` sends it to the method)."""
    robot, seed = problem.robot, problem.seed
    model, goal, tol = robot.model, problem.goal, problem.tolerances(POLISH_MARGIN)
    best = _Best(robot.dof)
    if seed is not None:
        q = seed.copy()
        evaluations = it = 0
        if settings.local_pose_iterations > 0:
            # The pose's own local solve first, briefly: where the pose is reached next to the
            # seed (most warm starts, in 2-3 steps) the answer is exactly priority "pose"'s.
            it, evaluations, pos, ori = lm.local_least_squares(q, model, goal, True, tol,
                                                               settings.local_pose)
            if problem.within(pos, ori) and problem.clear(q):
                return Attempt(q, {"pso1": 0, "pso2": 0, "polish": 0, "local": it, "rounds": 0},
                               evaluations, branch="local")
            q[:] = seed
        it_c, ev_c, pos, ori = pk.constrained_solve(q, model, goal, tol, settings.local,
                                                            math.inf)
        it, evaluations = it + it_c, evaluations + ev_c
        clear = problem.clear(q)
        if pos <= problem.options.tolerance_position and clear:
            return Attempt(q, {"pso1": 0, "pso2": 0, "polish": 0, "local": it, "rounds": 0},
                           evaluations, branch="local")
        best.local = it
        best.info[pk.EVALUATIONS] = evaluations
        pk.offer(q, pos, ori, tol, seed, settings.agree, best.joints, best.info, not clear)
    centers = NO_CENTERS if seed is None else seed.reshape(1, -1)
    spreads = settings.warm_spreads if seed is not None else ()
    args = (model, goal, tol, rng, centers, _particles(robot.dof))
    pose_work, reached_at = None, None
    for index in itertools.count():
        if seed is None and settings.pose_first:
            pose, pose_work = _pose_round(problem, rng, index, pose_work)
            if pose is not None:
                pose.iterations["polish"] += int(best.info[pk.STEPS])
                pose.evaluations += int(best.info[pk.EVALUATIONS])
                return pose
            if not pose_work.info[dk.NOT_REACHED]:  # within tolerance, not exact
                pos, ori = dh_kernels.errors(pose_work.joints, model, goal, True)
                pk.offer(pose_work.joints.copy(), pos, ori, tol, NO_SEED, settings.agree,
                         best.joints, best.info, False)  # reached by the pose round: clear
        exact = pk.priority_round(*args, spreads[index] if index < len(spreads) else -1.0,
                                  _scheduled(settings.pso1_schedule, index),
                                  _scheduled(settings.pso2_schedule, index),
                                  COEFFICIENTS["pso1"], COEFFICIENTS["pso2"], settings.params,
                                  settings.search, NO_SEED if seed is None else seed,
                                  best.joints, best.info, problem.cell)
        rounds = index + 1
        if exact or problem.out_of_time(deadline):
            break
        if not best.position_reached:
            continue
        if seed is not None:
            break
        ori = best.info[pk.ERROR]
        if ori <= problem.options.tolerance_orientation:
            # Within tolerance but not exact (a joint at a limit, or the pose just inside the
            # reachable set's edge): a few more rounds look for an exact answer, as dpso's do.
            if reached_at is None:
                reached_at = rounds
            if rounds - reached_at >= settings.extra_rounds:
                break
        elif ori <= settings.near_miss * problem.options.tolerance_orientation:
            # A near miss: a full-pose answer may still exist on another branch.
            if rounds >= settings.near_miss_rounds:
                break
        elif rounds >= settings.max_rounds or (
                rounds >= settings.min_rounds and best.info[pk.AGREED] >= settings.agreement):
            break
    return best.attempt(rounds)


def _pose_round(problem: Problem, rng: np.ndarray, index: int, work: _Work | None
                ) -> tuple[Attempt | None, _Work]:
    """Round `index` of the pose solve (dpso's, its swarm schedule): most reachable poses are
    answered here exactly as priority "pose" answers them; None when it found no exact answer.
    `work` (dpso's best answer so far) carries its best joints and info from round to round."""
    robot = problem.robot
    work = _Work(robot.dof) if work is None else work
    settings = DPSO_SETTINGS
    exact = dk.dpso_round(robot.model, problem.goal, True, problem.tolerances(POLISH_MARGIN),
                          rng, NO_CENTERS, _particles(robot.dof), -1.0,
                          _scheduled(settings.pso1_schedule, index),
                          _scheduled(settings.pso2_schedule, index), COEFFICIENTS["pso1"],
                          COEFFICIENTS["pso2"], settings.params, work.joints, work.info,
                          problem.cell)
    return (work.attempt(index + 1) if exact else None), work


def warm_up(problem: Problem) -> None:
    """Load every kernel this module calls with the argument types real solves use (numba loads
    or compiles one version per type on first call): `ik.warm_up` calls it with a small arm.
    Each path runs once: the priority rounds cold (without the pose round, which may answer
    first), the local solve, the offer of a pose round's answer, and the widened search."""
    robot = problem.robot
    q = np.array(robot.home, dtype=float)
    cold = replace(DEFAULT_SETTINGS, pose_first=False, max_rounds=1)
    solve_position_priority(problem, problem.options.random_state(), time.perf_counter(), cold)
    seeded = replace(problem, seed=q.copy())
    solve_position_priority(seeded, problem.options.random_state(), time.perf_counter(), cold)
    far = replace(seeded, target=Target(problem.target.position + 1e3, problem.target.rotation))
    solve_position_priority(far, problem.options.random_state(), time.perf_counter(), cold)
    info = np.zeros(pk.INFO_SIZE)
    pos, ori = dh_kernels.errors(q, robot.model, problem.goal, True)
    pk.offer(q.copy(), pos, ori, problem.tolerances(POLISH_MARGIN), NO_SEED,
             DEFAULT_SETTINGS.agree, q.copy(), info, False)
