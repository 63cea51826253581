"""The IK figure of `python -m app bench cell`: how often dpso answers a target in the vessel cell
collision-free when the cell is in its search, against what is achievable.

Targets: the pose (FK) of random joints that keep every checked pair at least the stop distance
apart, so each has at least one collision-free answer. Each is solved once with the cell
(SolveOptions.clearance) and once without it (the plain solver, same random_seed). The reference
is rejection sampling: up to REFERENCE_STARTS plain solves from different random seeds, keeping
the first answer that reaches the pose and is clear: its fraction is what random restarts of the
plain solver achieve. Every answer is checked independently: the pose error by the Python FK
(`Robot.frames`, not the kernels'), the clearance by coal on every checked pair (the tests'
oracle, app/bench/cell.py). Times are the whole ik.solve call, failures included; the best of
BEST_OF solves of each of the first BEST_OF_TARGETS targets is the call's own cost (on a shared
machine the single solve's tail is mostly other processes preempting it).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from app import ik
from app.bench.common import table
from app.cell import CellClearance
from app.ik import Keepout, SolveOptions
from app.pose import Target
from app.robot import Robot

STOP_DISTANCE = 0.02  # m: the station's default stop distance
REFERENCE_STARTS = 20
COAL_SLACK = 1e-6  # m: coal's and the kernels' distances agree to ~1e-6 (the agreement figure)
TOLERANCE = (0.005, 0.008)  # the paper's E_p, E_o
BEST_OF = 3
BEST_OF_TARGETS = 300


def clear_targets(robot: Robot, clearance: CellClearance, rng: np.random.Generator,
                  n: int) -> list[Target]:
    """n poses of random joints that keep clear of the cell by the stop distance."""
    targets: list[Target] = []
    while len(targets) < n:
        q = robot.random_joints(rng, 1)[0]
        if clearance.distance(q) >= STOP_DISTANCE:
            targets.append(Target.of_pose(robot.fk(q)))
    return targets


def ik_figures(robot: Robot, clearance: CellClearance, coal_clearance: Callable[[np.ndarray], float],
               quick: bool) -> dict:
    """The figures; coal_clearance(q) is the independent distance of the closest pair."""
    n = 100 if quick else 1000
    targets = clear_targets(robot, clearance, np.random.default_rng(18), n)
    keepout = Keepout(clearance, STOP_DISTANCE)

    def solve(target: Target, options: SolveOptions) -> tuple[bool, ik.IKResult]:
        """Solved, and whether the answer reaches the target (Python FK) clear of the cell."""
        result = ik.solve(robot, target, "dpso", options)
        pos, ori = target.errors(robot.frames(result.joints)[-1])
        ok = pos <= TOLERANCE[0] and ori <= TOLERANCE[1] and \
            coal_clearance(result.joints) >= STOP_DISTANCE - COAL_SLACK
        return bool(ok), result

    cell_ok, cell_claims, cell_ms, plain_ok, plain_ms, reference_ok, starts = ([] for _ in range(7))
    for i, target in enumerate(targets):
        ok, result = solve(target, SolveOptions(random_seed=i, clearance=keepout))
        cell_ok.append(ok)
        cell_claims.append(result.reached)
        cell_ms.append(result.solve_time_ms)
        found, plain = solve(target, SolveOptions(random_seed=i))
        plain_ok.append(found)
        plain_ms.append(plain.solve_time_ms)
        tried = 1
        while not found and tried < REFERENCE_STARTS:
            found, _ = solve(target, SolveOptions(random_seed=n + i * REFERENCE_STARTS + tried))
            tried += 1
        reference_ok.append(found)
        starts.append(tried)
    cell_ok, cell_claims = np.array(cell_ok), np.array(cell_claims)
    best = {name: [min(ik.solve(robot, t, "dpso", SolveOptions(random_seed=i, clearance=c))
                       .solve_time_ms for _ in range(BEST_OF))
                   for i, t in enumerate(targets[:BEST_OF_TARGETS])]
            for name, c in (("with cell", keepout), ("plain", None))}

    def timing(ms: list[float]) -> dict:
        return {"median": float(np.median(ms)), "p99": float(np.percentile(ms, 99)),
                "mean": float(np.mean(ms))}

    return {"targets": n, "stop_distance_m": STOP_DISTANCE, "reference_starts": REFERENCE_STARTS,
            "tolerance": list(TOLERANCE),
            "with_cell_collision_free": float(cell_ok.mean()),
            "with_cell_reached_but_not_verified": int(np.sum(cell_claims & ~cell_ok)),
            "with_cell_unreached": int(np.sum(~cell_claims)),
            "plain_collision_free": float(np.mean(plain_ok)),
            "reference_collision_free": float(np.mean(reference_ok)),
            "reference_starts_where_the_first_collides": _spread(
                [s for s, ok in zip(starts, plain_ok, strict=True) if not ok]),
            "time_ms": {"with cell": timing(cell_ms), "plain": timing(plain_ms),
                        **{f"{name}, best of {BEST_OF}": timing(ms) for name, ms in best.items()}}}


def _spread(values: list[int]) -> dict:
    return {"count": len(values), "median": float(np.median(values)) if values else 0.0,
            "max": int(max(values, default=0))}


def ik_report(f: dict) -> str:
    rows = [[k, f"{v['median']:.3f}", f"{v['p99']:.3f}", f"{v['mean']:.3f}"]
            for k, v in f["time_ms"].items()]
    starts = f["reference_starts_where_the_first_collides"]
    return "\n".join([
        f"## IK in the cell: {f['targets']} targets reachable collision-free, stop distance "
        f"{f['stop_distance_m']:g} m, tolerance {f['tolerance'][0]:g} m / "
        f"{f['tolerance'][1]:g} rad", "",
        "Answered collision-free (pose by the Python FK, clearance by coal on every pair):", "",
        table(["solver", "collision-free %"], [
            ["dpso with the cell", f"{100 * f['with_cell_collision_free']:.1f}"],
            ["dpso without (one solve)", f"{100 * f['plain_collision_free']:.1f}"],
            [f"reference: up to {f['reference_starts']} plain solves, first clear one",
             f"{100 * f['reference_collision_free']:.1f}"]]), "",
        f"With the cell: {f['with_cell_unreached']} answered reached: false, "
        f"{f['with_cell_reached_but_not_verified']} said reached but failed the independent "
        f"check. Where the first plain answer collides ({starts['count']} targets) the "
        f"reference needed a median of {starts['median']:.0f} solves (at most "
        f"{starts['max']}).", "",
        table(["solve time", "median ms", "p99 ms", "mean ms"], rows)])
