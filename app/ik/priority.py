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
- The whole solve is one compiled call that releases the GIL (app/ik/priority_solve_kernel.py),
  as dpso's is: the same answers as the rounds stepped from Python (219 of 220 cold, out of
  reach and warm targets bit for bit, the other cut by its time budget).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from app.ik import lm
from app.ik import priority_kernels as pk
from app.ik import priority_solve_kernel as sk
from app.ik.base import Attempt, Problem
from app.ik.dpso import (
    COEFFICIENTS,
    NOT_CANCELLED,
    POLISH_MARGIN,
    _particles,
    _scheduled,
)
from app.ik.dpso import DEFAULT_SETTINGS as DPSO_SETTINGS
from app.ik.dpso_paper import VMAX_FRACTION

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

    @cached_property
    def packed(self) -> np.ndarray:
        """Everything the solve kernel reads, as its one settings array
        (priority_solve_kernel's layout, built once)."""
        pose = DPSO_SETTINGS
        pose_rounds = max(len(pose.pso1_schedule), len(pose.pso2_schedule))
        rounds = max(len(self.pso1_schedule), len(self.pso2_schedule))
        head = [self.local_pose_iterations, self.pose_first, self.extra_rounds, self.near_miss,
                self.near_miss_rounds, self.max_rounds, self.min_rounds, self.agreement,
                pose_rounds, rounds, len(self.warm_spreads)]
        schedules = [steps for schedule, n in (((pose.pso1_schedule, pose.pso2_schedule),
                                                pose_rounds),
                                               ((self.pso1_schedule, self.pso2_schedule), rounds))
                     for i in range(n) for steps in (_scheduled(schedule[0], i),
                                                     _scheduled(schedule[1], i))]
        return np.concatenate([np.array(head, dtype=float), COEFFICIENTS["pso1"],
                               COEFFICIENTS["pso2"], self.params, self.search, self.local,
                               self.local_pose, pose.params, np.array(schedules, dtype=float),
                               np.array(self.warm_spreads, dtype=float)])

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


def solve_position_priority(problem: Problem, rng: np.ndarray, deadline: float,
                            settings: PrioritySettings = DEFAULT_SETTINGS) -> Attempt:
    """Position priority for a target with an orientation (a position-only target is the
    position solve itself: `ik.solve` sends it to the method), in one compiled call
    (app/ik/priority_solve_kernel.py)."""
    robot, dof = problem.robot, problem.robot.dof
    q, report = np.empty(dof), np.zeros(sk.REPORT_SIZE)
    cancel = problem.options.cancel
    caps, obstacles, limits = problem.cell
    sk.priority_solve(robot.model, problem.goal, problem.tolerances(POLISH_MARGIN), rng,
                      NO_SEED if problem.seed is None else problem.seed, _particles(dof),
                      settings.packed, caps, obstacles, limits, deadline,
                      NOT_CANCELLED if cancel is None else cancel.flag, q, report)
    r = report.tolist()
    iterations = {"pso1": int(r[sk.PSO1_IT]), "pso2": int(r[sk.PSO2_IT]),
                  "polish": int(r[sk.POLISH_IT]), "local": int(r[sk.LOCAL_IT]),
                  "rounds": int(r[sk.ROUNDS])}
    return Attempt(q, iterations, int(r[sk.EVALUATIONS]),
                   branch="local" if r[sk.LOCAL] else "global",
                   settled=(r[sk.POSITION_ERROR], r[sk.ORIENTATION_ERROR]))
