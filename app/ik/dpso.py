"""`dpso`: the paper's dual swarm made dependable; the default method.

Kept from the paper: a position swarm (PSO-1, eq. 15, Table 4's parameters) whose best seeds an
orientation swarm (PSO-2, eq. 17 velocity, eq. 18 objective with geodesic orientation error).

Added, and why (`python -m app bench`, section "dpso ablation", 300 random reachable targets;
full figures on 1000 targets in the same report):
1. Damped least-squares polish (`jacobian.refine`, Levenberg-Marquardt on the geometric Jacobian)
   of the swarms' best particles. The paper's steps alone (100 PSO-1 + 50 PSO-2 iterations, no
   polish) reached 0.0 % of random targets even at 5 mm / 0.008 rad: a swarm stalls centimetres
   away. The polish converges quadratically inside a solution's basin, which also makes
   tolerances down to 1e-9 reachable, and it aims at POLISH_MARGIN * tolerance.
2. Several candidates per round and restarts with a fresh, re-seeded swarm until the time budget
   is spent: one polish of PSO-1's best reached 46-47 %, three candidates per round with restarts
   100.0 % (1000 targets, at 5 mm and at 1e-6: median 0.14 ms, p99 1.2-1.7 ms).
3. Swarm iterations on a schedule (DpsoSettings.pso1_schedule / pso2_schedule): the first round
   only ranks its 48 particles by eq. 15 and polishes the best; PSO-1 then PSO-2 iterate in the
   later rounds, for the targets the first polish missed. Measured honestly: on this arm the
   iterations do not raise the success rate (polish without any swarm iterations also reached
   100 %, p99 0.55 ms vs 1.25 ms with them); they are kept because they are the paper's idea and
   they cost nothing at the median.
4. Warm start: given seed_joints, the seed is polished first (a target 5 mm away: median
   0.038 ms, largest joint change median 0.009 rad), then swarms are drawn around the seed with a
   spread that widens each round, and only the last rounds search the whole joint space; the
   first answer found near the seed is returned rather than an exact one on another branch.
5. Once an answer is within tolerance but not within the margin (a joint pinned at a limit a few
   mm off, Table 3's pose 1), up to `extra_rounds` more rounds look for an exact one.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from app.ik.base import PAPER_TIME_ALLOWANCE, PAPER_TOLERANCE_POSITION, Attempt, Problem
from app.ik.dpso_paper import PSO1, PSO2, VMAX_FRACTION, particle_count
from app.ik.jacobian import refine
from app.ik.swarm import Swarm, initial_particles


@dataclass(frozen=True)
class DpsoSettings:
    """Tuning of the dependable DPSO; the defaults are the measured choice."""

    # Swarm iterations per round (the last entry repeats): the first round only ranks its
    # particles, since polishing those reaches most targets; later rounds search longer.
    pso1_schedule: tuple[int, ...] = (0, 2, 4, 8)
    pso2_schedule: tuple[int, ...] = (0, 1, 2, 4)
    extra_rounds: int = 3  # rounds spent looking for an exact answer once one is within tolerance
    position_switch: float = 0.05  # m: PSO-1 hands over once its best is this close
    candidates: int = 3  # particles polished per round
    polish_iterations: int = 15
    warm_iterations: int = 20
    warm_spreads: tuple[float, ...] = (0.02, 0.1, 0.3)  # fraction of each joint range per round
    pso2_spread: float = 0.05


DEFAULT_SETTINGS = DpsoSettings()
# The polish aims at a thousandth of the tolerance: convergence is quadratic, so the extra step or
# two costs ~1 us and the operator gets sub-micron answers instead of ones just inside 5 mm.
POLISH_MARGIN = 1e-3


class _Best:
    """The best joints seen so far (reached first, then smallest pos + ori) and the work spent."""

    def __init__(self) -> None:
        self.joints: np.ndarray | None = None
        self.key = (True, np.inf)  # (not reached, pos + ori): smaller is better
        self.iterations = {"pso1": 0, "pso2": 0, "polish": 0, "rounds": 0}
        self.evaluations = 0
        self.exact = False

    @property
    def reached(self) -> bool:
        return not self.key[0]

    def polish(self, problem: Problem, q: np.ndarray, max_iter: int) -> bool:
        """Polish q; True when it converged to POLISH_MARGIN * tolerance (nothing left to gain).

        An answer inside the tolerance but not the margin (e.g. a joint pinned at its limit a few
        mm off) is kept, and the caller goes on looking for an exact one within the round.
        """
        joints, it, pos, ori = refine(problem, q, max_iter, margin=POLISH_MARGIN)
        self.iterations["polish"] += it
        self.evaluations += it + 1
        key = (not problem.within(pos, ori), pos + (ori if problem.orient else 0.0))
        if self.joints is None or key < self.key:  # the first is kept even if its error is inf
            self.joints, self.key = joints, key
        self.exact = self.exact or it < max_iter
        return it < max_iter

    def attempt(self) -> Attempt:
        return Attempt(self.joints, dict(self.iterations), self.evaluations)


def solve_dpso(problem: Problem, rng: np.random.Generator, deadline: float,
               settings: DpsoSettings = DEFAULT_SETTINGS) -> Attempt:
    robot, opts = problem.robot, problem.options
    best = _Best()
    seed = opts.seed_joints
    if seed is not None:
        best.polish(problem, seed, settings.warm_iterations)
        if best.reached:  # near the seed beats exact elsewhere: no jump between IK branches
            return best.attempt()
    # Eq. 13 at the paper's E_p and t_allow (48 here), whatever the caller's tolerance: the
    # polish, not the swarm size, is what reaches a tight tolerance.
    n = particle_count(robot.dof, PAPER_TIME_ALLOWANCE, PAPER_TOLERANCE_POSITION)
    spreads = settings.warm_spreads if seed is not None else ()
    first_reached: int | None = None
    # Warm starts take the first answer found near the seed rather than hunt for an exact one
    # on another IK branch.
    extra_rounds = 0 if seed is not None else settings.extra_rounds
    for index in itertools.count():
        _round(problem, rng, n, spreads[index] if index < len(spreads) else None, index,
               settings, best)
        best.iterations["rounds"] = index + 1
        if best.reached and first_reached is None:
            first_reached = index
        if best.exact or (first_reached is not None
                          and index - first_reached >= extra_rounds) \
                or problem.out_of_time(deadline):
            break
    return best.attempt()


def _round(problem: Problem, rng: np.random.Generator, n: int, spread: float | None,
           index: int, settings: DpsoSettings, best: _Best) -> None:
    """One PSO-1 -> PSO-2 -> polish round, recording its best answer in `best`.

    Round `index` runs the swarm iterations its schedule gives.
    """
    k1 = settings.pso1_schedule[min(index, len(settings.pso1_schedule) - 1)]
    k2 = settings.pso2_schedule[min(index, len(settings.pso2_schedule) - 1)]
    robot = problem.robot
    X = robot.random_joints(rng, n) if spread is None else initial_particles(problem, rng, n,
                                                                             spread)
    pso1 = Swarm(problem, X, rng, vmax_fraction=VMAX_FRACTION, **PSO1)
    while pso1.iterations < k1 and pso1.best_errors[0] > settings.position_switch:
        pso1.step()
    best.iterations["pso1"] += pso1.iterations
    best.evaluations += pso1.evaluations
    swarms = [pso1]
    if problem.orient and k2 > 0:
        half = settings.pso2_spread * (robot.upper - robot.lower)
        ranked = pso1.ranked()
        m = max(2, n // 2)
        X2 = ranked[np.arange(m) % len(ranked)] + rng.uniform(-half, half, (m, robot.dof))
        X2[0] = ranked[0]
        pso2 = Swarm(problem, X2, rng, vmax_fraction=VMAX_FRACTION, **PSO2)
        for _ in range(k2):
            pso2.step()
        best.iterations["pso2"] += pso2.iterations
        best.evaluations += pso2.evaluations
        swarms.insert(0, pso2)
    for q in _candidates(swarms, settings.candidates):
        if best.polish(problem, q, settings.polish_iterations):
            return


def _candidates(swarms: list[Swarm], k: int) -> list[np.ndarray]:
    """The k best personal bests, taken in turn from each swarm (best swarm first)."""
    ranked = [s.ranked() for s in swarms]
    out: list[np.ndarray] = []
    for i in range(k):
        for r in ranked:
            if len(out) < k and i < len(r):
                out.append(r[i])
    return out
