"""A particle swarm over joint space, the shared engine of the PSO-based methods."""

from __future__ import annotations

import numpy as np

from app import dh_kernels
from app.ik.base import Problem


class Swarm:
    """Particles, velocities and personal / global bests for one objective rho*pos + sigma*ori.

    Velocities start at zero (Section 2.1) and are clamped to +-vmax; every step clips the
    particles to the joint limits (Step 10). Drawing the random factors here, from the solve's own
    generator, is what makes a fixed random_seed reproduce the answer.
    """

    def __init__(self, problem: Problem, X: np.ndarray, rng: np.random.Generator, *,
                 w: float, w_damp: float, c1: float, c2: float, rho: float, sigma: float,
                 vmax_fraction: float) -> None:
        robot = problem.robot
        self.problem, self.rng = problem, rng
        self.w, self.w_damp, self.c1, self.c2, self.rho, self.sigma = w, w_damp, c1, c2, rho, sigma
        self.lower, self.upper = robot.lower, robot.upper
        self.vmax = vmax_fraction * (self.upper - self.lower)
        self.X = np.clip(np.ascontiguousarray(X, dtype=float), self.lower, self.upper)
        self.V = np.zeros_like(self.X)
        pos, ori = np.empty(len(X)), np.empty(len(X))
        dh_kernels.evaluate(self.X, robot.dh, problem.target_rotation, problem.target_position,
                            problem.orient, pos, ori)
        self.P = self.X.copy()
        self.Perr = np.column_stack([pos, ori])
        self.Pf = rho * pos + sigma * ori
        self.iterations = 0
        self.evaluations = len(X)
        self._pick_best()

    def _pick_best(self) -> None:
        self.best = int(np.argmin(self.Pf))

    @property
    def gbest(self) -> np.ndarray:
        return self.P[self.best]

    @property
    def best_errors(self) -> tuple[float, float]:
        pos, ori = self.Perr[self.best]
        return float(pos), float(ori)

    def step(self) -> None:
        """One iteration of eqs. 6-7 (eq. 17 when c1 = 0), then w = w_d * w (eq. 19)."""
        p = self.problem
        r = self.rng.random((2, *self.X.shape))
        dh_kernels.swarm_step(self.X, self.V, self.P, self.Pf, self.Perr, self.gbest.copy(),
                              r[0], r[1], self.w, self.c1, self.c2, self.vmax, self.lower,
                              self.upper, p.robot.dh, p.target_rotation, p.target_position,
                              p.orient, self.rho, self.sigma)
        self.w *= self.w_damp
        self.iterations += 1
        self.evaluations += len(self.X)
        self._pick_best()

    def ranked(self) -> np.ndarray:
        """Personal bests, best objective first."""
        return self.P[np.argsort(self.Pf)]


def initial_particles(problem: Problem, rng: np.random.Generator, n: int,
                      spread: float) -> np.ndarray:
    """n particles: uniform inside the limits, or, given seed joints, the seed itself and n - 1
    drawn within +-spread of each joint's range around it (so the answer stays near the seed)."""
    robot = problem.robot
    seed = problem.options.seed_joints
    if seed is None:
        return robot.random_joints(rng, n)
    half = spread * (robot.upper - robot.lower)
    X = np.clip(seed + rng.uniform(-half, half, size=(n, robot.dof)), robot.lower, robot.upper)
    X[0] = seed
    return X
