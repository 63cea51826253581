"""`python -m app bench cell`: the cost of the clearance per control step and its agreement with
coal, on random joints of the paper's arm in the vessel cell (30 obstacles); then the teleop
figure (`cell_teleop`: random stick paths through the session, checked by coal).

Timing: every configuration is one compiled call (`CellClearance.distance`, what a control step
pays) and one named answer (`closest`); the swept check is timed on steps of one 50 ms control
period at the joints' top speeds. The best of three passes per configuration is the call's own
cost: on a shared machine the single pass's tail is mostly other processes preempting it.

Agreement: every checked pair is measured again by coal (the successor of hpp-fcl, its own
GJK/EPA) on capsules built from the Python FK's frames, and the closest distances are compared
where both say apart; where either sees penetration, both must.
The coal adapter here is the tests' oracle too (tests/test_cell_*.py).

IK: the collision-free rate and time of dpso with the cell in its search (app/bench/cell_ik.py).
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import time
from pathlib import Path

import coal
import numpy as np

from app.bench.cell_ik import ik_figures, ik_report
from app.bench.common import table
from app.cell import Box, Cell, CellClearance, Cylinder, Plane, Sphere, load_cell
from app.robot import Robot

APART = 1e-6  # m: below this either way, a pair is touching and only the sign is compared
STEP_SECONDS = 0.05
SWEEP_MARGIN = 0.01  # m: half the default stop distance, as a control step would check


def _transform(R: np.ndarray, p: np.ndarray) -> coal.Transform3s:
    T = coal.Transform3s()
    T.setRotation(np.asarray(R, dtype=float))
    T.setTranslation(np.asarray(p, dtype=float))
    return T


def _z_onto(v: np.ndarray) -> np.ndarray:
    """A rotation taking +z onto the direction of v."""
    z = v / np.linalg.norm(v)
    helper = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def capsule(a: object, b: object, radius: float) -> tuple:
    """coal's capsule (shape, pose) on the segment a-b."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    length = float(np.linalg.norm(b - a))
    R = _z_onto(b - a) if length > 1e-12 else np.eye(3)
    return coal.Capsule(radius, length), _transform(R, (a + b) / 2)


@functools.cache
def shape(obstacle: Box | Sphere | Cylinder | Plane) -> tuple:
    """coal's (shape, pose) of an obstacle; a plane is its half-space n.x <= n.point."""
    if isinstance(obstacle, Plane):
        n = np.array(obstacle.normal)
        return coal.Halfspace(n, float(n @ np.array(obstacle.point))), _transform(np.eye(3), np.zeros(3))
    T = _transform(obstacle.rotation, np.array(obstacle.center))
    if isinstance(obstacle, Box):
        return coal.Box(*obstacle.size), T
    if isinstance(obstacle, Sphere):
        return coal.Sphere(obstacle.radius), T
    return coal.Cylinder(obstacle.radius, obstacle.length), T


def distance(first: tuple, second: tuple) -> float:
    """coal's signed distance (< 0 in penetration) between two (shape, pose)."""
    request = coal.DistanceRequest()
    request.gjk_tolerance = 1e-10
    request.epa_tolerance = 1e-10
    return float(coal.distance(first[0], first[1], second[0], second[1], request,
                               coal.DistanceResult()))


@functools.cache
def _box_of(obstacle: Box | Sphere | Cylinder) -> tuple[np.ndarray, np.ndarray]:
    """The low and high corners of the axis-aligned box that holds a solid."""
    centre = np.array(obstacle.center)
    if isinstance(obstacle, Sphere):
        half = np.full(3, obstacle.radius)
    elif isinstance(obstacle, Box):
        half = np.abs(obstacle.rotation) @ (np.array(obstacle.size) / 2)
    else:
        axis = obstacle.rotation[:, 2]
        half = obstacle.length / 2 * np.abs(axis) + obstacle.radius * np.sqrt(
            np.clip(1 - axis**2, 0.0, 1.0))
    return centre - half, centre + half


@functools.cache
def _boxes(cell: Cell) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) low and high corners of each obstacle's axis-aligned box (a plane's: all space)."""
    rows = [(np.full(3, -np.inf), np.full(3, np.inf)) if isinstance(o, Plane) else _box_of(o)
            for o in cell.obstacles]
    return np.array([r[0] for r in rows]).reshape(-1, 3), np.array([r[1] for r in rows]).reshape(-1, 3)


def reference_pairs(clearance: CellClearance, q: np.ndarray, near: float = np.inf
                    ) -> list[tuple[float, str, str]]:
    """Every checked pair measured by coal, closest first; the capsules are built from the
    Python FK's frames (`Robot.frames`), not the kernels' own. With `near`, an obstacle pair
    whose axis-aligned boxes are `near` m apart or more is left out (it is surely that far)."""
    frames = clearance.robot.frames(q)
    caps = []
    for c in clearance.capsules:
        j = c.joint
        start, z = frames[j][:3, 3], frames[j][:3, 2]
        middle = start + (np.linalg.inv(frames[j]) @ frames[j + 1])[2, 3] * z
        a, b = (start, middle) if c.part == "d" else (middle, frames[j + 1][:3, 3])
        caps.append((c.link, capsule(a, b, c.radius), (a, b, c.radius)))
    low, high = _boxes(clearance.cell)
    pairs = []
    for link, cap, (a, b, radius) in caps:
        # A lower bound of each obstacle's distance: the gap between their axis-aligned boxes.
        gaps = np.maximum(low - np.maximum(a, b) - radius, np.minimum(a, b) - radius - high)
        pairs += [(distance(cap, shape(o)), link, o.name)
                  for o, gap in zip(clearance.cell.obstacles, gaps.max(axis=1), strict=True)
                  if gap < near]
    pairs += [(distance(caps[k][1], caps[m][1]), caps[k][0], caps[m][0])
              for k in range(len(caps)) for m in range(k + 2, len(caps))]
    return sorted(pairs)


def _microseconds(call, arguments: list) -> np.ndarray:
    for a in arguments[:50]:
        call(*a)
    clock = time.perf_counter_ns
    out = np.empty(len(arguments))
    for i, a in enumerate(arguments):
        start = clock()
        call(*a)
        out[i] = clock() - start
    return out / 1e3


def _agreement(clearance: CellClearance, Q: np.ndarray) -> dict:
    errors, sign_mismatches, pair_mismatches, compared = [], 0, 0, 0
    for q in Q:
        ours = clearance.closest(q)
        reference = reference_pairs(clearance, q)
        best = reference[0][0]
        if ours.distance > APART and best > APART:
            errors.append(abs(ours.distance - best))
            if reference[1][0] - best > APART:
                compared += 1
                pair_mismatches += (ours.link, ours.other) != reference[0][1:]
        elif (best < -APART and ours.distance > 0) or (ours.distance < -APART and best > APART):
            sign_mismatches += 1
    return {"configurations": len(Q), "apart": len(errors),
            "max_abs_error_m": float(max(errors, default=0.0)),
            "penetration_disagreements": sign_mismatches,
            "closest_pair_compared": compared, "closest_pair_mismatches": pair_mismatches}



def run_cell_bench(args: argparse.Namespace, robot: Robot) -> int:
    from app.bench.cell_teleop import replay, teleop_figures, teleop_report  # it imports this

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cell = load_cell("vessel")
    clearance = CellClearance(robot, cell)
    if args.replay:
        trace = replay(robot, clearance, args.replay)
        for s in trace:
            print(f"{s['step']:3d} {s['status']:22s} {s['distance']:8.4f} m  "
                  f"{' - '.join(s['pair'])}")
        (out / "cell-replay.json").write_text(json.dumps(trace, indent=2))
        return 0
    rng = np.random.default_rng(2026)
    n = 5_000 if args.quick else 50_000
    Q = robot.random_joints(rng, n)
    steps = [(q, np.clip(q + rng.uniform(-1, 1, robot.dof) * robot.max_velocity * STEP_SECONDS,
                         robot.lower, robot.upper), SWEEP_MARGIN) for q in Q[: n // 5]]
    joints = [(q,) for q in Q]
    once = _microseconds(clearance.distance, joints)
    best = np.minimum.reduce([once, *(_microseconds(clearance.distance, joints) for _ in range(2))])
    timings = {"distance (one compiled call)": once,
               "distance, best of 3 passes per configuration": best,
               "closest (named pair, points)": _microseconds(clearance.closest, joints),
               "sweep (50 ms step at top speed)": _microseconds(clearance.sweep, steps)}
    distances = np.array([clearance.distance(q) for q in Q])
    agreement = _agreement(clearance, Q[: 300 if args.quick else 3000])
    figures = {"cell": cell.name, "obstacles": len(cell.obstacles),
               "pairs_checked": len(clearance.pairs()), "configurations": n,
               "in_contact_fraction": float(np.mean(distances <= 0.0)),
               "load_1min": os.getloadavg()[0],
               "timing_us": {k: {"median": float(np.median(v)), "p99": float(np.percentile(v, 99)),
                                 "max": float(v.max())} for k, v in timings.items()},
               "coal_agreement": agreement,
               "ik": ik_figures(robot, clearance, lambda q: reference_pairs(clearance, q)[0][0],
                                args.quick),
               "teleop": teleop_figures(robot, clearance, args.paths or (16 if args.quick else 10_000),
                                        jobs=args.jobs)}
    report = _report(figures, args.quick) + "\n\n" + teleop_report(figures["teleop"])
    print(report)
    (out / "cell.md").write_text(report + "\n")
    (out / "cell.json").write_text(json.dumps(figures, indent=2))
    return 0


def _report(f: dict, quick: bool) -> str:
    a = f["coal_agreement"]
    rows = [[k, f"{v['median']:.2f}", f"{v['p99']:.2f}", f"{v['max']:.1f}"]
            for k, v in f["timing_us"].items()]
    return "\n".join([
        f"# Clearance{' (quick)' if quick else ''}: the paper's arm in the {f['cell']} cell "
        f"({f['obstacles']} obstacles, {f['pairs_checked']} pairs checked)", "",
        f"{f['configurations']} random joint vectors inside the limits "
        f"({100 * f['in_contact_fraction']:.1f} % of them touch something); load (1 min) "
        f"{f['load_1min']:.2f}.", "",
        table(["call", "median us", "p99 us", "max us"], rows), "",
        f"Against coal on {a['configurations']} of them: {a['apart']} apart, largest distance "
        f"error {a['max_abs_error_m']:.2e} m; penetration disagreements "
        f"{a['penetration_disagreements']}; closest pair differs in "
        f"{a['closest_pair_mismatches']} of {a['closest_pair_compared']} (where the closest "
        f"two pairs are more than 1e-6 m apart).", "", ik_report(f["ik"])])
