"""Warm starts (teleop's case): does the answer stay on the seed's branch? Compared with an
exact local least-squares reference from the same seed (scipy), which no global search can
reach: the nearest answer is the bar."""

from __future__ import annotations

import numpy as np

from app import ik
from app.bench.common import LOOSE, STRICT, options, within
from app.pose import Target, rotation_exp, rotation_log
from app.robot import Robot

STEP_POSITION = 0.005  # m: the target is this far from the seed's pose
STEP_ROTATION = 0.005  # rad, about a random axis
BIG_CHANGE = 1.0  # rad or m: a joint change this large is a branch jump


def warm_targets(robot: Robot, n: int, seed: int = 7) -> list[tuple[np.ndarray, Target]]:
    """n (seed joints, target 5 mm / 0.005 rad from the seed's pose) pairs."""
    rng = np.random.default_rng(seed)
    out = []
    for q in robot.random_joints(rng, n):
        T = robot.fk(q)
        step, axis = rng.normal(size=3), rng.normal(size=3)
        out.append((q, Target(T[:3, 3] + STEP_POSITION * step / np.linalg.norm(step),
                              rotation_exp(STEP_ROTATION * axis / np.linalg.norm(axis))
                              @ T[:3, :3])))
    return out


def local_reference(robot: Robot, seed: np.ndarray, target: Target) -> np.ndarray | None:
    """scipy's bounded trust-region least squares from the seed, run to convergence (None when
    scipy is missing)."""
    try:
        from scipy.optimize import least_squares
    except ImportError:
        return None

    def residual(q: np.ndarray) -> np.ndarray:
        T = robot.fk(q)
        return np.r_[T[:3, 3] - target.position, rotation_log(target.rotation @ T[:3, :3].T)]

    return least_squares(residual, seed, bounds=(robot.lower, robot.upper), xtol=1e-15,
                         ftol=1e-15, gtol=1e-15, max_nfev=2000).x


def warm_start(robot: Robot, n: int) -> tuple[str, dict]:
    """Largest joint change of dpso's warm answer vs the scipy reference, at the paper's and at
    the teleop session's tolerance."""
    pairs = warm_targets(robot, n)
    references = [local_reference(robot, q, t) for q, t in pairs]
    lines, figures = [], {}
    for name, tol in (("paper 5 mm / 0.008 rad", LOOSE), ("teleop 1e-4 m / 1e-3 rad", STRICT)):
        ms, change, ok, local = [], [], [], []
        for q, target in pairs:
            # a fresh target per solve, as the session makes one per step: nothing a target
            # caches (its goal array) carries over from one tolerance's solve to the other's
            res = ik.solve(robot, Target(target.position, target.rotation), "dpso",
                           options(tol, 1, seed_joints=q))
            ms.append(res.solve_time_ms)
            change.append(float(np.max(np.abs(res.joints - q))))
            ok.append(within(robot, res.joints, target, tol))
            local.append(res.branch == "local")
        f = {"success_pct": 100 * float(np.mean(ok)), "local_pct": 100 * float(np.mean(local)),
             "median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)),
             "median_joint_change_rad": float(np.median(change)),
             "p99_joint_change_rad": float(np.percentile(change, 99)),
             "changes_over_1_rad": int(np.sum(np.array(change) > BIG_CHANGE))}
        text = (f"- {name}: {n} warm starts, reached {f['success_pct']:.1f} % ({f['local_pct']:.1f} "
                f"% by the local solve), median {f['median_ms']:.3f} ms, p99 {f['p99_ms']:.3f} ms; "
                f"largest joint change median {f['median_joint_change_rad']:.4f} rad, p99 "
                f"{f['p99_joint_change_rad']:.4f} rad, {f['changes_over_1_rad']} over "
                f"{BIG_CHANGE:g} rad")
        if all(r is not None for r in references):
            ref_change = [float(np.max(np.abs(r - q))) for r, (q, _) in zip(references, pairs,
                                                                             strict=True)]
            ref_ok = [within(robot, r, t, tol) for r, (_, t) in zip(references, pairs, strict=True)]
            f["reference_p99_joint_change_rad"] = float(np.percentile(ref_change, 99))
            f["reference_success_pct"] = 100 * float(np.mean(ref_ok))
            f["p99_change_ratio"] = f["p99_joint_change_rad"] / f["reference_p99_joint_change_rad"]
            text += (f". Exact local least squares (scipy, same seeds): p99 "
                     f"{f['reference_p99_joint_change_rad']:.4f} rad, ratio "
                     f"{f['p99_change_ratio']:.2f}x; it is itself within this tolerance for "
                     f"{f['reference_success_pct']:.1f} % (the rest have no local answer)")
        lines.append(text)
        figures[name] = f
    return "\n".join(lines), figures
