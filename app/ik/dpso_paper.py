"""`dpso-paper`: the paper's Dual PSO exactly as Section 3.2 (Steps 1-10) describes it.

Step 1: N particles uniform inside the limits (around seed_joints when given), N from eq. 13.
Steps 2-6: PSO-1 on eq. 15 (position error) with eqs. 6-7 and Table 4 (w = 0.5 damped by 0.99
each iteration, eq. 19; c1 = c2 = 1.5)
until the global best is within E_p. Step 7: M particles around PSO-1's best, M from eq. 16 with
d = 10. Step 8: PSO-2 with eq. 17 (no cognitive term; w = 0.5 damped by 0.9; c2 = 1) on eq. 18
(rho = 0.25, sigma = 0.75). Step 9: stop when the orientation is within E_o. Step 10: every move
is clipped to the joint limits.

Where the paper is ambiguous or breaks, the reading chosen here (paper's numbers kept as defaults):
- eq. 13 gives N = 6 * 10 / (0.25 * 5) = 48 only with E_p in millimetres; it is read so, and N is
  clamped to [MIN_PARTICLES, MAX_PARTICLES] because a tight tolerance would ask for millions.
- eq. 16 measures t_PSO1 in seconds: the paper's MATLAB run took ~0.2 s, here PSO-1 takes
  ~0.2 ms, so M = it * t / (E_o * d) falls below one particle. M is eq. 16 floored at the 34
  particles the paper itself ran PSO-2 with (Section 5.1: "48 * 20 + 34 * 12") and capped at N.
- "around the global best": PSO-1's best is kept as one particle and the others are drawn
  uniformly within +-PSO2_SPREAD of each joint's range around it.
- eq. 18 differences roll, pitch and yaw, which wraps at +-pi and is meaningless at pose 3's
  pitch = pi/2 gimbal lock; ||O_d - O_c|| is read as the geodesic angle between the orientations,
  the distance that RPY difference approximates away from the singularity.
- Step 9 stops on orientation alone; the answer must also keep PSO-1's position, so PSO-2 stops
  when both are within tolerance. Each swarm also stops at an iteration cap (PSO-1: 1000, as in
  the classical baseline; PSO-2: 200, by which w = 0.5 * 0.9^k has long frozen the swarm) or at
  the time budget, and the best particle found is returned either way.
- Velocities are clamped to +-VMAX_FRACTION of each joint's range (Section 2.1's v_max).
"""

from __future__ import annotations

import math
import time

import numpy as np

from app.ik.base import Attempt, Problem
from app.ik.swarm import Swarm, initial_particles

PSO1 = {"w": 0.5, "w_damp": 0.99, "c1": 1.5, "c2": 1.5, "rho": 1.0, "sigma": 0.0}
PSO2 = {"w": 0.5, "w_damp": 0.9, "c1": 0.0, "c2": 1.0, "rho": 0.25, "sigma": 0.75}
EQ16_D = 10.0
PAPER_PSO2_PARTICLES = 34
PSO1_MAX_ITERATIONS = 1000
PSO2_MAX_ITERATIONS = 200
PSO2_SPREAD = 0.1
VMAX_FRACTION = 0.2
MIN_PARTICLES, MAX_PARTICLES = 8, 1000
WARM_SPREAD = 0.05  # seed_joints given: PSO-1 starts within +-5 % of each range around it


def particle_count(dof: int, time_allowance: float, tolerance_position: float) -> int:
    """Eq. 13, N = n_dof * 10 / (t_allow * E_p), with E_p in millimetres, clamped.

    Compared before dividing: a tiny budget times a tiny tolerance can underflow to zero.
    """
    denominator = time_allowance * tolerance_position * 1000.0
    if denominator * MAX_PARTICLES <= dof * 10:
        return MAX_PARTICLES
    return int(min(max(round(dof * 10 / denominator), MIN_PARTICLES), MAX_PARTICLES))


def pso2_particle_count(it_pso1: int, t_pso1: float, tolerance_orientation: float, n: int) -> int:
    """Eq. 16, M = it_PSO1 * t_PSO1 / (E_o * d), floored at the paper's 34, capped at N."""
    m = math.ceil(it_pso1 * t_pso1 / (tolerance_orientation * EQ16_D))
    return int(min(max(m, PAPER_PSO2_PARTICLES), n))


def combined_error(swarm: Swarm) -> float:
    """pos + ori of the swarm's best: the y axis of the convergence plots (Figs. 2-3)."""
    pos, ori = swarm.best_errors
    return pos + ori


def run_swarm(swarm: Swarm, done, max_iterations: int, deadline: float,
              history: list[float] | None) -> None:
    """Step the swarm until done(swarm), the iteration cap, the deadline or a cancel."""
    while (not done(swarm) and swarm.iterations < max_iterations
           and not swarm.problem.out_of_time(deadline)):
        swarm.step()
        if history is not None:
            history.append(combined_error(swarm))


def solve_dpso_paper(problem: Problem, rng: np.random.Generator, deadline: float) -> Attempt:
    robot, opts = problem.robot, problem.options
    history: list[float] | None = [] if opts.record_history else None
    n = particle_count(robot.dof, opts.time_budget, opts.tolerance_position)
    start = time.perf_counter()
    X = initial_particles(problem, rng, n, WARM_SPREAD)
    pso1 = Swarm(problem, X, rng, vmax_fraction=VMAX_FRACTION, **PSO1)
    run_swarm(pso1, lambda s: s.best_errors[0] <= opts.tolerance_position,
              PSO1_MAX_ITERATIONS, deadline, history)
    t_pso1 = time.perf_counter() - start
    iterations = {"pso1": pso1.iterations, "pso2": 0}
    if not problem.orient:
        return Attempt(pso1.gbest.copy(), iterations, pso1.evaluations, history or [])
    m = pso2_particle_count(pso1.iterations, t_pso1, opts.tolerance_orientation, n)
    spread = PSO2_SPREAD * (robot.upper - robot.lower)
    X = pso1.gbest + rng.uniform(-spread, spread, size=(m, robot.dof))
    X[0] = pso1.gbest
    pso2 = Swarm(problem, X, rng, vmax_fraction=VMAX_FRACTION, **PSO2)
    run_swarm(pso2, lambda s: problem.within(*s.best_errors), PSO2_MAX_ITERATIONS, deadline,
              history)
    iterations["pso2"] = pso2.iterations
    return Attempt(pso2.gbest.copy(), iterations, pso1.evaluations + pso2.evaluations,
                   history or [])
