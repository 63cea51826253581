"""The IK solvers behind one interface: solve(robot, target, method, options) -> IKResult, and
solve_many for batches spread over every core."""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from functools import cache

import numpy as np

from app import dh_kernels
from app.cell import Cell, CellClearance, Sphere
from app.ik.base import (
    Attempt,
    Cancel,
    IKResult,
    Keepout,
    Problem,
    SolveError,
    SolveOptions,
    judged,
)
from app.ik.dpso import (
    seal_plain_solve,
    solve_dpso,
    solve_dpso_many,
    solve_dpso_plain,
    solve_dpso_plain_many,
)
from app.ik.dpso_paper import solve_dpso_paper
from app.ik.jacobian import solve_jacobian
from app.ik.priority import solve_position_priority
from app.ik.pso import solve_pso
from app.pose import Target
from app.robot import Joint, Robot, RobotError
from app.solve_bounds import DEFAULT_METHOD, MAX_POSITION, PRIORITIES

# A method takes the problem, the solve's generator state (SolveOptions.random_state: drawn from
# inside the kernels) and the deadline (a perf_counter time), and returns its attempt.
Method = Callable[[Problem, np.ndarray, float], Attempt]

METHODS: dict[str, Method] = {
    "dpso": solve_dpso,
    "dpso-paper": solve_dpso_paper,
    "pso": solve_pso,
    "jacobian": solve_jacobian,
}
# priority="position" (app/ik/priority.py) is the dual swarm's own structure made exact: the
# methods that solve it. The others are the paper's baselines and weigh the pose as one error.
POSITION_PRIORITY: dict[str, Method] = {"dpso": solve_position_priority}
DEFAULT_OPTIONS = SolveOptions()
NO_SEED = np.empty(0)
# solve_many's chunks (the targets of one compiled call, a worker takes one at a time): at most
# CHUNK, shrinking to MIN_CHUNK as the batch ends. Each chunk costs ~16 us of Python with the
# GIL held (measured: 7.8 us of Python a target in chunks of 8, 6.1 in 16, 5.2 in 32).
CHUNK = 32
MIN_CHUNK = 8

__all__ = ["DEFAULT_METHOD", "METHODS", "POSITION_PRIORITY", "PRIORITIES", "Cancel", "IKResult",
           "Keepout", "SolveError", "SolveOptions", "solve", "solve_many", "warm_up"]


def solve(robot: Robot, target: Target, method: str = DEFAULT_METHOD,
          options: SolveOptions | None = None) -> IKResult:
    """Solve IK with `method`; the result's errors are recomputed from FK of its joints.

    solve_time_ms covers the whole call (what a caller pays), not only the method. With
    options.priority "position" a target with an orientation goes to the method's position
    priority solve (POSITION_PRIORITY); a position-only target is the position solve either way.
    """
    warm_up()
    start = time.perf_counter()
    options = options or DEFAULT_OPTIONS
    if method == "dpso" and _plain(target, options):
        result = solve_dpso_plain(robot, target, options, start)
        if result is not None:
            return result
    problem, run = _prepare(robot, target, method, options)
    return _run(problem, method, run, start)


def _plain(target: Target, options: SolveOptions) -> bool:
    """A solve `solve_dpso_plain` takes whole: no cell, the pose priority (a position-only
    target is solved so at either priority); teleop's every solve, and most REST ones."""
    return options.clearance is None and (options.priority != "position"
                                          or target.rotation is None)


def _prepare(robot: Robot, target: Target, method: str, options: SolveOptions
             ) -> tuple[Problem, Method]:
    """The validated problem and the method that solves it, or a SolveError naming the
    argument."""
    run = METHODS.get(method)
    if run is None:
        raise SolveError(f"unknown method {method!r}; choose one of {sorted(METHODS)}")
    if options.priority == "position":
        run = _position_priority(method, target, run)
    if not _within_bounds(target.position):
        raise SolveError(f"position must be within +-{MAX_POSITION:g} m per coordinate")
    if options.clearance is not None and not _same_arm(options.clearance.clearance.robot, robot):
        raise SolveError(f"clearance is the cell of robot {options.clearance.clearance.robot.name!r}"
                         f", not of the robot solved ({robot.name!r})")
    seed = None
    if options.seed_joints is not None:
        try:
            seed = robot.check_joints(options.seed_joints, "seed_joints")  # a private copy
        except RobotError as exc:
            raise SolveError(str(exc)) from exc
    return Problem(robot, target, options, seed), run


def _within_bounds(position: np.ndarray) -> bool:
    """Every coordinate within +-MAX_POSITION (False for NaN), in plain floats: numpy's
    reductions on three numbers cost more than the rest of a warm start's Python."""
    x, y, z = position.tolist()
    return -MAX_POSITION <= x <= MAX_POSITION and -MAX_POSITION <= y <= MAX_POSITION \
        and -MAX_POSITION <= z <= MAX_POSITION


def _same_arm(cell_robot: Robot, robot: Robot) -> bool:
    """The cell's capsules were built from this arm's chain (its kernels index its joints)."""
    return cell_robot is robot or (cell_robot.model.shape == robot.model.shape
                                   and bool(np.array_equal(cell_robot.model, robot.model)))


def _position_priority(method: str, target: Target, run: Method) -> Method:
    if method not in POSITION_PRIORITY:
        raise SolveError(f"priority 'position' is solved by method {sorted(POSITION_PRIORITY)} "
                         f"only (the dual swarm's position-then-orientation), got method "
                         f"{method!r}")
    return run if target.rotation is None else POSITION_PRIORITY[method]


def _run(problem: Problem, method: str, run: Method, start: float) -> IKResult:
    """The method's attempt, settled and judged: with a cell (options.clearance) an answer
    inside its stop distance is not reached (nor its position), whichever method found it, and
    `detail` names the closest pair (method dpso, either priority, keeps the cell in its
    search)."""
    options = problem.options
    attempt = run(problem, options.random_state(), start + options.time_budget)
    return _result(problem, method, attempt, (time.perf_counter() - start) * 1000.0)


def _result(problem: Problem, method: str, attempt: Attempt, solve_time_ms: float) -> IKResult:
    options = problem.options
    joints = attempt.joints
    if attempt.settled is None:
        joints = _finite_joints(joints, problem)
        pos, ori = dh_kernels.finish(joints, NO_SEED if problem.seed is None else problem.seed,
                                     problem.robot.model, problem.goal, problem.orient)
    else:
        pos, ori = attempt.settled
    blocked = None if options.clearance is None else options.clearance.blocked(joints)
    return judged(problem.robot, options, problem.tolerance_orientation, joints, pos, ori,
                  attempt.iterations, attempt.evaluations, solve_time_ms, method, attempt.branch,
                  attempt.history, blocked)


def _finite_joints(joints: np.ndarray | None, problem: Problem) -> np.ndarray:
    """The method's joints, or if it gave none or non-finite ones (eq. 8 diverging at a
    singularity) the seed, else the middle of every joint range: the caller always gets joints
    it can command (`finish` clips them to the limits), and `reached` is judged on them."""
    for q in (joints, problem.seed):
        if q is not None and np.all(np.isfinite(q)):
            return q
    robot = problem.robot
    return 0.5 * (robot.lower + robot.upper)


def solve_many(robot: Robot, targets: Sequence[Target], method: str | Sequence[str] = DEFAULT_METHOD,
               options: SolveOptions | Sequence[SolveOptions] | None = None, *,
               workers: int | None = None, chain: bool = False) -> list[IKResult]:
    """Solve every target (method and options: one for all, or one per target), in order.

    Independent targets are spread over `workers` threads (default: every core), a chunk at a
    time (`_Chunks`): a chunk's plain dpso solves (no cell: `_plain`) are one compiled call
    that releases the GIL and checks their arguments itself (dpso.solve_dpso_plain_many), its
    other dpso solves another (dpso.solve_dpso_many), so the threads really solve in
    parallel; each worker also checks its own chunks' arguments (a bad one: the first in order
    raises SolveError). Each result's solve_time_ms is its own solve plus its share of its
    chunk's Python. With chain=True the targets are one trajectory, each warm-started from the
    previous answer (continuous joints), which is sequential by nature and runs on the calling
    thread.
    """
    n = len(targets)
    methods = [method] * n if isinstance(method, str) else list(method)
    opts = [options or DEFAULT_OPTIONS] * n if options is None or isinstance(options, SolveOptions) \
        else list(options)
    if not len(methods) == len(opts) == n:
        raise SolveError(f"{n} targets need as many methods and options, got {len(methods)} "
                         f"and {len(opts)}")
    results: list[IKResult | None] = [None] * n
    if chain:
        for i in range(n):
            o = opts[i] if i == 0 else replace(opts[i], seed_joints=results[i - 1].joints)
            results[i] = solve(robot, targets[i], methods[i], o)
        return results  # type: ignore[return-value]
    warm_up()
    threads = max(1, min(workers or os.cpu_count() or 1, n))
    chunks = _Chunks(n, threads)  # shared: each worker takes the next chunk (balances the load)

    def work() -> None:
        for indices in iter(chunks.take, None):
            lo, hi = indices.start, indices.stop
            try:  # checked here, not before the threads start: that was serial Python
                chunk = _solve_chunk(robot, [targets[i] for i in indices], methods[lo:hi],
                                     opts[lo:hi])
            except SolveError:
                chunks.refuse(indices)
                return
            for i, result in zip(indices, chunk, strict=True):
                results[i] = result

    futures = [_pool(threads - 1).submit(work) for _ in range(threads - 1)]
    work()
    for future in futures:
        future.result()  # re-raises a worker's exception here
    if chunks.refused:  # raise the first bad argument in order (an earlier chunk may be unsolved)
        for i in range(min(chunks.refused)):
            _prepare(robot, targets[i], methods[i], opts[i])
    return results  # type: ignore[return-value]


class _Chunks:
    """solve_many's targets in order, in chunks that shrink as the batch ends (guided
    scheduling): CHUNK while much is left, fewer calls and less Python; down to MIN_CHUNK (and
    never more than an equal share per thread) at the end, so the threads finish together."""

    def __init__(self, n: int, threads: int) -> None:
        self.n, self.threads = n, threads
        self.refused: list[int] = []  # the ends of chunks with a bad argument: none starts after
        self._next = 0
        self._lock = threading.Lock()

    def take(self) -> range | None:
        with self._lock:
            start, left = self._next, self.n - self._next
            if left <= 0 or self.refused:
                return None
            size = max(1, min(CHUNK, -(-left // self.threads),
                              max(MIN_CHUNK, left // (2 * self.threads))))
            self._next = start + size
            return range(start, start + size)

    def refuse(self, chunk: range) -> None:
        with self._lock:
            self.refused.append(chunk.stop)


def _solve_chunk(robot: Robot, targets: list[Target], methods: list[str],
                 opts: list[SolveOptions]) -> list[IKResult]:
    """The chunk's results in order: its plain dpso solves (`_plain`) that share the first
    one's Cancel in one compiled call, the checked path for the others (SolveError: the first
    bad argument among them)."""
    start = time.perf_counter()
    out: list[IKResult | None] = [None] * len(targets)
    plain = [i for i, (m, t, o) in enumerate(zip(methods, targets, opts, strict=True))
             if m == "dpso" and _plain(t, o)]
    plain = [i for i in plain if opts[i].cancel is opts[plain[0]].cancel]
    answers = solve_dpso_plain_many(robot, [targets[i] for i in plain],
                                    [opts[i] for i in plain], start) if plain else None
    if answers is not None:
        for i, result in zip(plain, answers, strict=True):
            out[i] = result
    rest = [i for i in range(len(targets)) if out[i] is None]
    prepared = [_prepare(robot, targets[i], methods[i], opts[i]) for i in rest]
    for i, result in zip(rest, _solve_checked(prepared, [methods[i] for i in rest]), strict=True):
        out[i] = result
    return out  # type: ignore[return-value]


def _solve_checked(prepared: list[tuple[Problem, Method]], methods: list[str]) -> list[IKResult]:
    """The results in order: the dpso solves that share the first one's cell and Cancel in one
    compiled call, the others one at a time."""
    start = time.perf_counter()
    out: list[IKResult | None] = [None] * len(prepared)
    together = [i for i, (problem, run) in enumerate(prepared) if run is solve_dpso
                and _same_call(problem.options, prepared[0][0].options)]
    if together:
        attempts = solve_dpso_many([prepared[i][0] for i in together])
        share = (time.perf_counter() - start - sum(s for _, s in attempts)) / len(together)
        for i, (attempt, seconds) in zip(together, attempts, strict=True):
            out[i] = _result(prepared[i][0], methods[i], attempt, 1000.0 * (seconds + share))
    for i, (problem, run) in enumerate(prepared):
        if out[i] is None:
            out[i] = _run(problem, methods[i], run, time.perf_counter())
    return out  # type: ignore[return-value]


def _same_call(a: SolveOptions, b: SolveOptions) -> bool:
    """Solves one compiled call can share: the same cell and the same Cancel."""
    return a.clearance is b.clearance and a.cancel is b.cancel


@cache
def _pool(size: int) -> ThreadPoolExecutor:
    """Threads kept for solve_many (starting threads per batch cost more than small batches)."""
    return ThreadPoolExecutor(max_workers=max(size, 1), thread_name_prefix="solve-many")


@cache
def warm_up() -> None:
    """Load (or, on a fresh checkout, compile) every kernel now, so that no solve's clock pays
    for it: one solve of each method on a two-joint arm, cold, warm and position only (each
    also through `solve_dpso_plain`, teleop's path), with exactly the argument types real solves
    use (numba compiles one version per type), a solve_many chunk, and the same in a cell (one
    sphere the arm touches at home) for the cell's own kernels. Then the plain kernel is sealed:
    it compiles no other version, ever (`seal_plain_solve`)."""
    arm = Robot("warm-up", (Joint("p", "prismatic", 0.0, 0.0, 0.0, 0.5, 0.0, 1.0, flip=True),
                            Joint("r", "revolute", 0.0, 0.0, 1.0, 0.0, -3.0, 3.0)))
    q = np.array(arm.home)
    T = arm.fk(q)
    options = SolveOptions(time_budget=0.01, random_seed=0)
    sphere = Cell("warm-up", (Sphere("ball", tuple(T[:3, 3]), 0.1),))
    in_cell = replace(options, clearance=Keepout(CellClearance(arm, sphere), 0.02))
    for target in (Target.of_pose(T), Target(T[:3, 3].copy())):
        for method, run in [*METHODS.items(), *POSITION_PRIORITY.items()]:
            for seed in (None, q.copy()):
                for opts in (options, in_cell):
                    _run(Problem(arm, target, opts, seed), method, run, time.perf_counter())
        for seed in (None, q.copy()):
            solve_dpso_plain(arm, target, replace(options, seed_joints=seed), time.perf_counter())
    seal_plain_solve()
    solve_dpso_plain_many(arm, [Target.of_pose(T), Target(T[:3, 3].copy())],
                          [options, replace(options, seed_joints=q.copy())], time.perf_counter())
    for opts in (options, in_cell):
        solve_dpso_many([Problem(arm, Target.of_pose(T), opts),
                         Problem(arm, Target(T[:3, 3].copy()), opts, q.copy())])
    arm.singularity(q)
    arm.jacobian(q)
