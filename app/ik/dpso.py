"""`dpso`: the paper's dual swarm made dependable; the default method.

Kept from the paper: a position swarm (PSO-1, eq. 15, Table 4's parameters) whose best seeds an
orientation swarm (PSO-2, eq. 17 velocity, eq. 18 objective with geodesic orientation error).

Added, and why (`python -m app bench`, section "dpso ablation", 300 random reachable targets;
full figures on 1000 targets in the same report):
1. Damped least-squares polish (`lm.damped_least_squares`, Levenberg-Marquardt on the geometric
   Jacobian) of the swarms' best particles. The paper's steps alone (100 PSO-1 + 50 PSO-2
   iterations, no polish) reached 0.0 % of random targets even at 5 mm / 0.008 rad: a swarm stalls
   centimetres away. The polish converges quadratically inside a solution's basin, which also
   makes tolerances down to 1e-9 reachable, and it aims at POLISH_MARGIN * tolerance.
2. Several candidates per round and restarts with a fresh, re-seeded swarm until the time budget
   is spent: one polish of PSO-1's best reaches under half of the random targets, several
   candidates per round with restarts 100.0 % (1000 targets, at 5 mm and at 1e-6). Up to 8
   candidates, and a candidate whose polish is still above `polish_give_up` after
   `polish_check_at` steps is dropped for the next one (95 % of the candidates that never
   converge are still above 0.1 after 6 steps, against 21 % of those that would): against the
   previous 3 candidates without give-up, on 1000 targets at 1e-6 that cut the median work by
   a quarter and the p99 work by three quarters (the ablation section shows the times).
3. Swarm iterations on a schedule (DpsoSettings.pso1_schedule / pso2_schedule): the first two
   rounds only rank their 48 particles by eq. 15 and polish the best; PSO-1 then PSO-2 iterate
   from the third round on, for the few targets the restarts missed. Measured honestly: on this
   arm the iterations do not raise the success rate (polish without any swarm iterations also
   reaches 100 %) and iterating from the second round made the tail longer; they are kept, from
   the third round, because they are the paper's idea and cost nothing at the median.
4. Each round is one compiled call (app/ik/dpso_kernels.py): Python runs once per round, and
   most solves take one round.
5. Warm start (seed_joints): the answer is the local one, from a downhill-only, step-limited LM
   from the seed (`lm.local_least_squares`, up to `local_iterations` steps). It aims at the
   polish margin, but once well inside the tolerance it does not chase the last millimetres
   further than `near_factor` / `near_slack` allow: near a singular Jacobian those cost
   radians, and the answer inside the tolerance nearest the seed is what teleoperation needs. Only when the
   local solve ends outside the tolerance (a local minimum: no answer on the seed's branch)
   does the search widen: swarms around the seed with a spread that grows each round
   (`warm_spreads`), then the whole joint space; the result's branch says "global" then.
   Before, a 20-iteration Chan polish that was not yet within tolerance near a singular
   Jacobian sent the solve to the widening rounds, which returned the first exact answer
   anywhere (up to a 2 pi turn of a joint away). Measured (500 warm starts 5 mm / 0.005 rad
   from the seed's pose, paper tolerance): all answered locally, p99 largest joint change
   0.11 rad against 0.27 rad for an exact local least-squares reference (scipy) from the same
   seeds; on 200 seeds next to the singular surface, none over 1 rad (2 before the near
   bound, 3 of 60 on main). A continuation (the pose walked from the seed's to the target's
   in 4 steps, each tracked by the same local solve) was tried and dropped: on 3200 warm
   starts 5 mm to 0.5 m away it reached 1 target the direct local solve missed and never a
   nearer answer; the failures are local minima (the solve stalls after ~30 steps).
6. Once an answer is within tolerance but not within the margin (a joint pinned at a limit a few
   mm off, Table 3's pose 1), up to `extra_rounds` more rounds look for an exact one.
7. In a cell (SolveOptions.clearance, a Keepout): both swarms' fitness carries a compiled penalty
   on the closest pair inside the stop distance (base.PENALTY_OFFSET plus PENALTY_WEIGHT per
   metre inside it), so the ranked candidates are clear ones, on whichever IK branch is clear;
   a polished or local answer inside the stop distance is refused (not reached: the search goes
   on). The polish alone cannot leave a colliding branch; the swarm redrawn each round can. A
   round that only ranks its swarm penalises the particles lazily, best plain fitness first,
   until its candidates are exact (`dpso_kernels._ranked_in_cell`). Without a cell the
   penalty is never computed and the answers are the same as before it existed.
   Measured (`python -m app bench cell`): see docs/solver.md, "In the cell".
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from functools import cache, cached_property

import numpy as np

from app.ik import dpso_kernels as dk
from app.ik import lm
from app.ik.base import Attempt, Problem
from app.ik.dpso_paper import PSO1, PSO2, VMAX_FRACTION, particle_count
from app.solve_bounds import PAPER_TIME_ALLOWANCE, PAPER_TOLERANCE_POSITION


@dataclass(frozen=True)
class DpsoSettings:
    """Tuning of the dependable DPSO; the defaults are the measured choice."""

    # Swarm iterations per round (the last entry repeats): the first two rounds only rank their
    # particles, since polishing those reaches most targets; later rounds search longer.
    pso1_schedule: tuple[int, ...] = (0, 0, 2, 4)
    pso2_schedule: tuple[int, ...] = (0, 0, 1, 2)
    extra_rounds: int = 3  # rounds spent looking for an exact answer once one is within tolerance
    position_switch: float = 0.05  # m: PSO-1 hands over once its best is this close
    candidates: int = 8  # particles polished per round (at most)
    polish_iterations: int = 15
    polish_damping: float = 0.1  # Chan-Lawrence k; measured 0.01-1 converge alike, rtb's choice
    polish_max_step: float = 1.0  # rad or m per joint per step: keeps a far start from flying off
    polish_check_at: int = 6  # a candidate still above polish_give_up (pos + ori) after these
    polish_give_up: float = 0.1  # steps is dropped for the next one (-1: never)
    local_iterations: int = 100  # warm start: the local solve's steps
    local_max_step: float = 0.2  # rad or m per joint per step of the local solve
    # Once inside near_inside * tolerance at a joint change c, the local solve stops rather than
    # go past max(near_factor * c, c + near_slack) (rad or m) on its way to the polish margin.
    near_factor: float = 1.2
    near_slack: float = 0.05
    near_inside: float = 0.9
    warm_spreads: tuple[float, ...] = (0.02, 0.1, 0.3)  # fraction of each joint range per round
    pso2_spread: float = 0.05

    @cached_property
    def params(self) -> np.ndarray:
        """The round kernel's settings array (dpso_kernels' params layout), built once."""
        values = {dk.CANDIDATES: self.candidates, dk.POLISH_ITERATIONS: self.polish_iterations,
                  dk.POSITION_SWITCH: self.position_switch, dk.PSO2_SPREAD: self.pso2_spread,
                  dk.VMAX_FRACTION: VMAX_FRACTION, dk.DAMPING: self.polish_damping,
                  dk.MAX_STEP: self.polish_max_step, dk.CHECK_AT: self.polish_check_at,
                  dk.GIVE_UP_ABOVE: self.polish_give_up}
        return _array(values)

    @cached_property
    def local_params(self) -> np.ndarray:
        """The local solve's settings array (lm.local_least_squares' layout), built once."""
        return _array({lm.MAX_ITERATIONS: self.local_iterations, lm.MAX_STEP: self.local_max_step,
                       lm.NEAR_FACTOR: self.near_factor, lm.NEAR_SLACK: self.near_slack,
                       lm.INSIDE: self.near_inside})


def _array(values: dict[int, float]) -> np.ndarray:
    out = np.empty(len(values))
    for index, value in values.items():
        out[index] = value
    return out


DEFAULT_SETTINGS = DpsoSettings()
# The polish aims at a thousandth of the tolerance: convergence is quadratic, so the extra step or
# two costs ~1 us and the operator gets sub-micron answers instead of ones just inside 5 mm.
POLISH_MARGIN = 1e-3
COEFFICIENTS = {name: np.array([c["w"], c["w_damp"], c["c1"], c["c2"], c["rho"], c["sigma"]])
                for name, c in (("pso1", PSO1), ("pso2", PSO2))}
NO_CENTERS = np.zeros((1, 1))  # a cold solve draws uniformly: the centers are not read


@cache
def _particles(dof: int) -> int:
    """Eq. 13 at the paper's E_p and t_allow (48 here), whatever the caller's tolerance: the
    polish, not the swarm size, is what reaches a tight tolerance."""
    return particle_count(dof, PAPER_TIME_ALLOWANCE, PAPER_TOLERANCE_POSITION)


class _Work:
    """The best answer so far (in the kernels' info layout) and the work the solve has spent."""

    def __init__(self, dof: int) -> None:
        self.joints = np.empty(dof)
        self.info = np.zeros(dk.INFO_SIZE)
        self.info[dk.NOT_REACHED], self.info[dk.ERROR] = 1.0, np.inf
        self.local = 0

    def offer(self, problem: Problem, q: np.ndarray, pos: float, ori: float) -> bool:
        """Keep q if it beats the best; True when it is within tolerance and clear of the cell
        (an answer in collision is missed, ranked by its pose error like any other miss)."""
        missed = 0.0 if problem.within(pos, ori) and problem.clear(q) else 1.0
        error = pos + ori if problem.orient else pos
        if (missed, error) < (self.info[dk.NOT_REACHED], self.info[dk.ERROR]):
            self.joints[:] = q
            self.info[dk.NOT_REACHED], self.info[dk.ERROR] = missed, error
        return not missed

    def attempt(self, rounds: int) -> Attempt:
        """The search's answer (branch "global") after `rounds` rounds."""
        info = self.info
        iterations = {"pso1": int(info[dk.PSO1_IT]), "pso2": int(info[dk.PSO2_IT]),
                      "polish": int(info[dk.POLISH_IT]), "local": self.local, "rounds": rounds}
        return Attempt(self.joints, iterations, int(info[dk.EVALUATIONS]))


def solve_dpso(problem: Problem, rng: np.ndarray, deadline: float,
               settings: DpsoSettings = DEFAULT_SETTINGS) -> Attempt:
    work = _Work(problem.robot.dof)
    seed = problem.seed
    if seed is not None:
        local = _local(problem, settings, work)
        if local is not None:
            return local
    centers = NO_CENTERS if seed is None else seed.reshape(1, -1)
    spreads = settings.warm_spreads if seed is not None else ()
    # A warm start that had to widen takes the first answer found near the seed rather than
    # hunt for an exact one on another IK branch.
    extra_rounds = 0 if seed is not None else settings.extra_rounds
    args = (problem.robot.model, problem.goal, problem.orient, problem.tolerances(POLISH_MARGIN),
            rng, centers, _particles(problem.robot.dof))
    cell = problem.cell
    first_reached: int | None = None
    for index in itertools.count():
        exact = dk.dpso_round(*args, spreads[index] if index < len(spreads) else -1.0,
                              _scheduled(settings.pso1_schedule, index),
                              _scheduled(settings.pso2_schedule, index), COEFFICIENTS["pso1"],
                              COEFFICIENTS["pso2"], settings.params, work.joints, work.info, cell)
        if first_reached is None and not work.info[dk.NOT_REACHED]:
            first_reached = index
        if exact or (first_reached is not None and index - first_reached >= extra_rounds) \
                or problem.out_of_time(deadline):
            break
    return work.attempt(index + 1)


def _scheduled(schedule: tuple[int, ...], index: int) -> int:
    return schedule[min(index, len(schedule) - 1)]


def _local(problem: Problem, settings: DpsoSettings, work: _Work) -> Attempt | None:
    """The warm start's local solve from the seed: its answer when within tolerance (and clear
    of the cell), else None with the answer left in `work` (an unreachable target then gets the
    nearest best effort on the seed's own branch unless the wider search does better)."""
    assert problem.seed is not None
    q = problem.seed.copy()
    it, evaluations, pos, ori = lm.local_least_squares(
        q, problem.robot.model, problem.goal, problem.orient, problem.tolerances(POLISH_MARGIN),
        settings.local_params)
    if problem.within(pos, ori) and problem.clear(q):
        return Attempt(q, {"pso1": 0, "pso2": 0, "polish": 0, "local": it, "rounds": 0},
                       evaluations, branch="local")
    work.local = it
    work.info[dk.EVALUATIONS] = evaluations
    work.offer(problem, q, pos, ori)
    return None
