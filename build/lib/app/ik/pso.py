"""`pso`: classical single-swarm PSO on the combined objective, the paper's Fig. 2 baseline.

The swarm has eq. 13's size and Table 4's PSO-1 parameters (w = 0.5 damped by 0.99, c1 = c2 = 1.5)
and minimises position error (m) + geodesic orientation error (rad) until both are within
tolerance, up to 1000 iterations or the time budget.
"""

from __future__ import annotations

import numpy as np

from app.ik.base import Attempt, Problem
from app.ik.dpso_paper import (
    PSO1,
    PSO1_MAX_ITERATIONS,
    VMAX_FRACTION,
    WARM_SPREAD,
    particle_count,
    run_swarm,
)
from app.ik.swarm import Swarm, particles

CLASSICAL = {**PSO1, "rho": 1.0, "sigma": 1.0}


def solve_pso(problem: Problem, rng: np.ndarray, deadline: float) -> Attempt:
    robot, opts = problem.robot, problem.options
    history: list[float] | None = [] if opts.record_history else None
    n = particle_count(robot.dof, opts.time_budget, opts.tolerance_position)
    swarm = Swarm(problem, particles(problem, rng, n, problem.seed, WARM_SPREAD), rng,
                  vmax_fraction=VMAX_FRACTION, **CLASSICAL)
    run_swarm(swarm, lambda s: problem.within(*s.best_errors), PSO1_MAX_ITERATIONS, deadline,
              history)
    return Attempt(swarm.gbest.copy(), {"pso": swarm.iterations}, swarm.evaluations,
                   history or [])
