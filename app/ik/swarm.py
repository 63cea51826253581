"""A particle swarm over joint space, stepped from Python: the engine of `pso` and `dpso-paper`
(which stop on conditions the paper words per iteration); `dpso` runs the same kernels inside
one compiled round (app/ik/dpso_kernels.py)."""

from __future__ import annotations

import numpy as np

from app.ik import swarm_kernels
from app.ik.base import Problem


class Swarm:
    """Particles, velocities and personal / global bests for one objective rho*pos + sigma*ori.

    Velocities start at zero (Section 2.1) and are clamped to +-vmax; every step clips the
    particles to the joint limits (Step 10). The random factors come from the solve's own
    generator state `rng`, which is what makes a fixed random_seed reproduce the answer.
    """

    def __init__(self, problem: Problem, X: np.ndarray, rng: np.ndarray, *,
                 w: float, w_damp: float, c1: float, c2: float, rho: float, sigma: float,
                 vmax_fraction: float) -> None:
        robot = problem.robot
        self.problem, self.rng = problem, rng
        self.w, self.w_damp, self.c1, self.c2, self.rho, self.sigma = w, w_damp, c1, c2, rho, sigma
        self.vmax_fraction = vmax_fraction
        self.X = np.clip(np.ascontiguousarray(X, dtype=float), robot.lower, robot.upper)
        self.V = np.zeros_like(self.X)
        self.P = np.empty_like(self.X)
        self.Pf = np.empty(len(X))
        self.Perr = np.empty((len(X), 2))
        self.best = swarm_kernels.swarm_init(self.X, self.P, self.Pf, self.Perr, robot.model,
                                             problem.goal, problem.orient, rho, sigma,
                                             swarm_kernels.NO_CELL)
        self.iterations = 0
        self.evaluations = len(X)

    @property
    def gbest(self) -> np.ndarray:
        return self.P[self.best]

    @property
    def objective(self) -> float:
        """The best particle's objective: the y axis of the convergence plots (Figs. 2-3)."""
        return float(self.Pf[self.best])

    @property
    def best_errors(self) -> tuple[float, float]:
        """(pos, ori) of the best particle; ori is 0 when the objective has no orientation."""
        pos, ori = self.Perr[self.best]
        return float(pos), float(ori)

    def step(self) -> None:
        """One iteration of eqs. 6-7 (eq. 17 when c1 = 0), then w = w_d * w (eq. 19)."""
        p = self.problem
        self.best = swarm_kernels.swarm_step(
            self.X, self.V, self.P, self.Pf, self.Perr, self.best, self.rng, self.w, self.c1,
            self.c2, self.rho, self.sigma, self.vmax_fraction, p.robot.model, p.goal, p.orient,
            swarm_kernels.NO_CELL)
        self.w *= self.w_damp
        self.iterations += 1
        self.evaluations += len(self.X)


def particles(problem: Problem, rng: np.ndarray, n: int, center: np.ndarray | None,
              spread: float) -> np.ndarray:
    """n particles: uniform inside the limits (center None), or `center` itself and n - 1 drawn
    within +-spread of each joint's range around it, clipped to the limits."""
    model = problem.robot.model
    X = np.empty((n, problem.robot.dof))
    if center is None:
        swarm_kernels.random_joints(X, model, rng)
    else:
        swarm_kernels.around(X, np.ascontiguousarray(center, dtype=float).reshape(1, -1),
                             spread, model, rng)
    return X
