"""What the benchmark sections share: run records, tables, targets and the FK check.

Every error is recomputed from FK of the returned joints (never the solver's own figure), times
include failures, and each figure is a median (or a percentile) over many runs.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from app import ik
from app.ik import SolveOptions
from app.pose import Target
from app.robot import Robot

LOOSE = (0.005, 0.008)  # the paper's E_p, E_o
STRICT = (1e-4, 1e-3)  # TRAC-IK's protocol
TIGHT = (1e-6, 1e-6)
TOLERANCES = {"5 mm / 0.008 rad": LOOSE, "1e-4 m / 1e-3 rad": STRICT, "1e-6 m / 1e-6 rad": TIGHT}


@dataclass
class Run:
    """Outcome of many solves of one method at one tolerance (errors checked by FK)."""

    label: str
    ok: np.ndarray
    ms: np.ndarray
    evaluations: np.ndarray | None = None  # None for third-party solvers (not reported)

    def row(self, *references: Run | None) -> list[str]:
        ratios = ["-" if r is None else f"{np.median(self.ms) / np.median(r.ms):.2f}x"
                  for r in references]
        return [self.label, f"{100 * self.ok.mean():.1f}", f"{np.median(self.ms):.3f}",
                f"{np.percentile(self.ms, 95):.3f}", f"{np.percentile(self.ms, 99):.3f}",
                "-" if self.evaluations is None else f"{np.median(self.evaluations):.0f}", *ratios]

    def figures(self) -> dict:
        return {"success_pct": 100 * float(self.ok.mean()), "median_ms": float(np.median(self.ms)),
                "p95_ms": float(np.percentile(self.ms, 95)),
                "p99_ms": float(np.percentile(self.ms, 99))}


RUN_HEADER = ["method", "success %", "median ms", "p95 ms", "p99 ms", "median evaluations"]


def table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def within(robot: Robot, q: np.ndarray, target: Target, tol: tuple[float, float]) -> bool:
    """The answer's true errors (our FK, geodesic) within tol, and the joints within limits."""
    pos, ori = target.errors(robot.fk(q))
    return bool(pos <= tol[0] and ori <= tol[1]) and bool(
        np.all(q >= robot.lower) and np.all(q <= robot.upper))


def random_targets(robot: Robot, n: int, seed: int = 2026) -> tuple[list[Target], np.ndarray]:
    """Reachable targets (FK of random joints inside the limits) and random start joints."""
    rng = np.random.default_rng(seed)
    T = robot.fk_batch(robot.random_joints(rng, n))
    return [Target.of_pose(t) for t in T], robot.random_joints(rng, n)


def options(tol: tuple[float, float], seed: int, **extra: object) -> SolveOptions:
    return SolveOptions(tolerance_position=tol[0], tolerance_orientation=tol[1], random_seed=seed,
                        **extra)


def run_method(robot: Robot, method: str, targets: list[Target], starts: np.ndarray,
               tol: tuple[float, float], label: str | None = None) -> Run:
    """Each target solved once, seeded by its index; `jacobian` starts from the random joints.

    The time is the whole ik.solve call (solve_time_ms), what any caller pays.
    """
    ok, ms, ev = [], [], []
    for i, target in enumerate(targets):
        seed_joints = starts[i] if method == "jacobian" else None
        res = ik.solve(robot, target, method, options(tol, i, seed_joints=seed_joints))
        ok.append(within(robot, res.joints, target, tol))
        ms.append(res.solve_time_ms)
        ev.append(res.evaluations)
    return Run(label or method, np.array(ok), np.array(ms), np.array(ev))


def run_baseline(robot: Robot, baseline, targets: list[Target], starts: np.ndarray,
                 tol: tuple[float, float]) -> Run:
    """A third-party solver from the same random starts; the time is its whole Python call."""
    ok, ms = [], []
    for target, start in zip(targets, starts, strict=True):
        t0 = time.perf_counter()
        q = baseline.solve(target.goal, start, target.position_only)
        ms.append(1000 * (time.perf_counter() - t0))
        ok.append(within(robot, np.asarray(q, dtype=float), target, tol))
    return Run(baseline.name, np.array(ok), np.array(ms))
