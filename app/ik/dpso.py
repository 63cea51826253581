"""`dpso`: the paper's dual swarm made dependable; the default method.

Kept from the paper: a position swarm (PSO-1, eq. 15, Table 4's parameters) whose best seeds an
orientation swarm (PSO-2, eq. 17 velocity, eq. 18 objective with geodesic orientation error).

Added, and why (`python -m app bench`, section "dpso ablation", 300 random reachable targets;
full figures on 1000 targets in the same report):
1. Damped least-squares polish (`lm.damped_least_squares`, Levenberg-Marquardt on the geometric
   Jacobian) of the swarms' best particles. The paper's steps alone (100 PSO-1 + 50 PSO-2
   iterations, no polish) reached 0.0 % of random targets even at 5 mm / 0.008 rad: a swarm stalls
   centimetres away. The polish converges quadratically inside a solution's basin, which also
   makes tolerances down to 1e-9 reachable, and it aims at POLISH_MARGIN * tolerance.
2. Several candidates per round and restarts with a fresh, re-seeded swarm until the time budget
   is spent: one polish of PSO-1's best reaches under half of the random targets, several
   candidates per round with restarts 100.0 % (1000 targets, at 5 mm and at 1e-6). Up to 8
   candidates, and a candidate whose polish is still above `polish_give_up` after
   `polish_check_at` steps is dropped for the next one (95 % of the candidates that never
   converge are still above 0.1 after 6 steps, against 21 % of those that would): against the
   previous 3 candidates without give-up, on 1000 targets at 1e-6 that cut the median work by
   a quarter and the p99 work by three quarters (the ablation section shows the times).
3. Swarm iterations on a schedule (DpsoSettings.pso1_schedule / pso2_schedule): the first two
   rounds only rank their particles by eq. 15 and polish the best; PSO-1 then PSO-2 iterate
   from the third round on, for the few targets the restarts missed. Measured honestly: on this
   arm the iterations do not raise the success rate (polish without any swarm iterations also
   reaches 100 %) and iterating from the second round made the tail longer; they are kept, from
   the third round, because they are the paper's idea and cost nothing at the median. A cold
   solve's round that only ranks draws `rank_particles` (16), not eq. 13's 48, outside a cell:
   the ranking's FKs were a third of a median solve, and the polish reaches as many targets
   from the best of 16 (1000 random targets at 1e-6: median 32.1 -> 23.8 us, p99 184 -> 168
   us, 1000/1000 reached either way; 12 or 8 particles need more polish steps and rounds).
4. The whole solve is one compiled call that releases the GIL (app/ik/dpso_solve_kernel.py:
   the local solve, every round, the deadline and the settled answer): Python builds the
   arguments once and reads the answer, and threads solve in parallel. A plain solve (no cell,
   the pose priority: teleop's every solve, and most REST ones) takes its own call,
   `solve_dpso_plain`, whose kernel checks the target and the seed and builds the goal, the
   tolerances and the generator state itself, and which makes the judged result (no Problem
   or Attempt is made); arrays not in the kernel's form are converted only once it refuses
   them (it is sealed: numba compiles no other version). A warm start 24 -> 18-19 -> 14 us,
   median over 300 in the bench's warm section. A batch's plain solves take one such call per
   chunk (`solve_dpso_plain_many`), Python stacking only their rows.
5. Warm start (seed_joints): the answer is the local one, from a downhill-only, step-limited LM
   from the seed (`lm.local_least_squares`, up to `local_iterations` steps). It aims at the
   polish margin, but once well inside the tolerance it does not chase the last millimetres
   further than `near_factor` / `near_slack` allow: near a singular Jacobian those cost
   radians, and the answer inside the tolerance nearest the seed is what teleoperation needs. Only when the
   local solve ends outside the tolerance (a local minimum: no answer on the seed's branch)
   does the search widen: swarms around the seed with a spread that grows each round
   (`warm_spreads`), then the whole joint space; the result's branch says "global" then.
   Before, a 20-iteration Chan polish that was not yet within tolerance near a singular
   Jacobian sent the solve to the widening rounds, which returned the first exact answer
   anywhere (up to a 2 pi turn of a joint away). Measured (500 warm starts 5 mm / 0.005 rad
   from the seed's pose, paper tolerance): all answered locally, p99 largest joint change
   0.11 rad against 0.27 rad for an exact local least-squares reference (scipy) from the same
   seeds; on 200 seeds next to the singular surface, none over 1 rad (2 before the near
   bound, 3 of 60 on main). A continuation (the pose walked from the seed's to the target's
   in 4 steps, each tracked by the same local solve) was tried and dropped: on 3200 warm
   starts 5 mm to 0.5 m away it reached 1 target the direct local solve missed and never a
   nearer answer; the failures are local minima (the solve stalls after ~30 steps).
   From a seed next to a singularity (`near_singular`) a local answer more than `near_slack`
   away is then walked back toward it inside the tolerance (app/ik/nearest.py) and the walked
   one kept when `near_factor` times nearer: on 80 seeds next to the singular surface at 1 mm
   / 2 mrad the median largest joint change fell from 0.159 to 0.107 rad, and the answers
   more than twice as far as the nearest one inside the tolerance (scipy SLSQP) from 37 to
   22. Elsewhere the answer stays the local solve's exact one.
6. Once an answer is within tolerance but not within the margin (a joint pinned at a limit a few
   mm off, Table 3's pose 1), up to `extra_rounds` more rounds look for an exact one.
7. In a cell (SolveOptions.clearance, a Keepout): both swarms' fitness carries a compiled penalty
   on the closest pair inside the stop distance (base.PENALTY_OFFSET plus PENALTY_WEIGHT per
   metre inside it), so the ranked candidates are clear ones, on whichever IK branch is clear;
   a polished or local answer inside the stop distance is refused (not reached: the search goes
   on). The polish alone cannot leave a colliding branch; the swarm redrawn each round can. A
   round that only ranks its swarm penalises the particles lazily, best plain fitness first,
   until its candidates are exact (`dpso_kernels._ranked_in_cell`). Without a cell the
   penalty is never computed and the answers are the same as before it existed.
   Measured (`python -m app bench cell`): see docs/solver.md, "In the cell".
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import cache, cached_property

import numpy as np

from app.ik import dpso_kernels as dk
from app.ik import dpso_solve_kernel as sk
from app.ik import lm
from app.ik.base import Attempt, IKResult, Problem, SolveOptions, judged, orientation_tolerance
from app.ik.dpso_paper import PSO1, PSO2, VMAX_FRACTION, particle_count
from app.pose import Target
from app.robot import Robot
from app.solve_bounds import PAPER_TIME_ALLOWANCE, PAPER_TOLERANCE_POSITION


@dataclass(frozen=True)
class DpsoSettings:
    """Tuning of the dependable DPSO; the defaults are the measured choice."""

    # Swarm iterations per round (the last entry repeats): the first two rounds only rank their
    # particles, since polishing those reaches most targets; later rounds search longer.
    pso1_schedule: tuple[int, ...] = (0, 0, 2, 4)
    pso2_schedule: tuple[int, ...] = (0, 0, 1, 2)
    # Particles a cold solve's round that only ranks draws without a cell (the swarms that
    # iterate, a warm start's rounds around its seed and the cell's ranking, which looks for
    # clear candidates among them, keep eq. 13's 48): the polish reaches as many targets from
    # the best of 16 as from the best of 48, at a third of the ranking's FKs (1000 random
    # targets, 1e-6 and 5 mm: 1000/1000 either way). Around a seed, 16 found answers farther
    # from it (teleop's warm starts that widened: p99 joint change 2.9 rad against 1.8).
    rank_particles: int = 16
    extra_rounds: int = 3  # rounds spent looking for an exact answer once one is within tolerance
    position_switch: float = 0.05  # m: PSO-1 hands over once its best is this close
    candidates: int = 8  # particles polished per round (at most)
    polish_iterations: int = 15
    polish_damping: float = 0.1  # Chan-Lawrence k; measured 0.01-1 converge alike, rtb's choice
    polish_max_step: float = 1.0  # rad or m per joint per step: keeps a far start from flying off
    polish_check_at: int = 6  # a candidate still above polish_give_up (pos + ori) after these
    polish_give_up: float = 0.1  # steps is dropped for the next one (-1: never)
    local_iterations: int = 100  # warm start: the local solve's steps
    local_max_step: float = 0.2  # rad or m per joint per step of the local solve
    # Once inside near_inside * tolerance at a joint change c, the local solve stops rather than
    # go past max(near_factor * c, c + near_slack) (rad or m) on its way to the polish margin.
    near_factor: float = 1.2
    near_slack: float = 0.05
    near_inside: float = 0.9
    # A far local answer from a seed whose Jacobian's smallest singular value is below this is
    # walked back toward the seed (app/ik/nearest.py); random joints: 10 % are below 0.02.
    near_singular: float = 0.02
    warm_spreads: tuple[float, ...] = (0.02, 0.1, 0.3)  # fraction of each joint range per round
    pso2_spread: float = 0.05

    @cached_property
    def params(self) -> np.ndarray:
        """The round kernel's settings array (dpso_kernels' params layout), built once."""
        values = {dk.CANDIDATES: self.candidates, dk.POLISH_ITERATIONS: self.polish_iterations,
                  dk.POSITION_SWITCH: self.position_switch, dk.PSO2_SPREAD: self.pso2_spread,
                  dk.VMAX_FRACTION: VMAX_FRACTION, dk.DAMPING: self.polish_damping,
                  dk.MAX_STEP: self.polish_max_step, dk.CHECK_AT: self.polish_check_at,
                  dk.GIVE_UP_ABOVE: self.polish_give_up}
        return _array(values)

    @cached_property
    def local_params(self) -> np.ndarray:
        """The local solve's settings array (lm.local_least_squares' layout), built once."""
        return _array({lm.MAX_ITERATIONS: self.local_iterations, lm.MAX_STEP: self.local_max_step,
                       lm.NEAR_FACTOR: self.near_factor, lm.NEAR_SLACK: self.near_slack,
                       lm.INSIDE: self.near_inside})

    @cached_property
    def packed(self) -> np.ndarray:
        """Everything the solve kernel reads, as its one settings array (dpso_solve_kernel's
        layout, built once): one argument instead of seven."""
        rounds = max(len(self.pso1_schedule), len(self.pso2_schedule))
        schedule = [steps for i in range(rounds) for steps in (
            _scheduled(self.pso1_schedule, i), _scheduled(self.pso2_schedule, i))]
        head = np.array([self.extra_rounds, rounds, len(self.warm_spreads), self.near_singular,
                         self.rank_particles])
        return np.concatenate([head, COEFFICIENTS["pso1"], COEFFICIENTS["pso2"], self.params,
                               self.local_params, np.array(schedule, dtype=float),
                               np.array(self.warm_spreads, dtype=float)])


def _array(values: dict[int, float]) -> np.ndarray:
    out = np.empty(len(values))
    for index, value in values.items():
        out[index] = value
    return out


DEFAULT_SETTINGS = DpsoSettings()
# The polish aims at a thousandth of the tolerance: convergence is quadratic, so the extra step or
# two costs ~1 us and the operator gets sub-micron answers instead of ones just inside 5 mm.
POLISH_MARGIN = 1e-3
COEFFICIENTS = {name: np.array([c["w"], c["w_damp"], c["c1"], c["c2"], c["rho"], c["sigma"]])
                for name, c in (("pso1", PSO1), ("pso2", PSO2))}
NO_CENTERS = np.zeros((1, 1))  # a cold solve draws uniformly: the centers are not read
NO_SEED = np.empty(0)
NOT_CANCELLED = np.zeros(1, dtype=np.uint8)  # never set: the flag of a solve without a Cancel
_IDENTITY = np.eye(3)  # a position-only target's rotation argument (not read)
_PLAIN_ARRAYS = (1, 2, 8)  # dpso_plain_solve's arguments a caller gives: position, rotation, seed


@cache
def _particles(dof: int) -> int:
    """Eq. 13 at the paper's E_p and t_allow (48 here), whatever the caller's tolerance: the
    polish, not the swarm size, is what reaches a tight tolerance."""
    return particle_count(dof, PAPER_TIME_ALLOWANCE, PAPER_TOLERANCE_POSITION)


def solve_dpso(problem: Problem, rng: np.ndarray, deadline: float,
               settings: DpsoSettings = DEFAULT_SETTINGS) -> Attempt:
    """The whole solve in one compiled call (app/ik/dpso_solve_kernel.py), its answer settled."""
    robot, dof = problem.robot, problem.robot.dof
    out = np.zeros(dof + sk.INFO_SIZE)
    q, info = out[:dof], out[dof:]
    cancel = problem.options.cancel
    caps, obstacles, limits = problem.cell
    sk.dpso_solve(robot.model, problem.goal, problem.orient, problem.tolerances(POLISH_MARGIN), rng,
                  NO_SEED if problem.seed is None else problem.seed, _particles(dof),
                  settings.packed, caps, obstacles, limits, deadline,
                  NOT_CANCELLED if cancel is None else cancel.flag, q, info)
    return _attempt(q, info.tolist())


def solve_dpso_plain(robot: Robot, target: Target, options: SolveOptions, start: float,
                     settings: DpsoSettings = DEFAULT_SETTINGS) -> IKResult | None:
    """solve_dpso without a cell (teleop's every solve), judged as `ik.solve` judges, from
    `start` (a perf_counter time: its clock and its budget's) to its answer, with no Problem
    or Attempt made: the kernel builds the goal, the tolerances and the generator state, and
    checks the target and the seed (`python -m app bench`'s warm section). Arrays in another
    form than the kernel's (a list, a strided view, float32) are made its form once it
    refuses them: numba compiles no other version (`seal_plain_solve`). None where the
    checked path must answer: it names what is wrong."""
    dof, orient, seed, cancel = robot.dof, target.rotation is not None, options.seed_joints, \
        options.cancel
    out = np.zeros(dof + sk.INFO_SIZE)
    tolerance_orientation = orientation_tolerance(options, orient)
    args = [robot.model, target.position, target.rotation if orient else _IDENTITY, orient,
            options.tolerance_position, tolerance_orientation, POLISH_MARGIN,
            options.random_int64(), NO_SEED if seed is None else seed, _particles(dof),
            settings.packed, start + options.time_budget,
            NOT_CANCELLED if cancel is None else cancel.flag, out]
    try:
        solved = sk.dpso_plain_solve(*args)
    except TypeError:  # an array not in the kernel's form (numba's dispatcher matched no version)
        try:
            for i in _PLAIN_ARRAYS:
                args[i] = np.require(args[i], np.float64, ("C", "W"))
            solved = sk.dpso_plain_solve(*args)
        except (TypeError, ValueError):  # a form no array of numbers has
            return None
    if not solved:
        return None
    result = _plain_result(robot, options, tolerance_orientation, out[:dof], out[dof:].tolist(),
                           0.0)
    result.solve_time_ms = (time.perf_counter() - start) * 1000.0  # the result's making too
    return result


def solve_dpso_plain_many(robot: Robot, targets: list[Target], options: list[SolveOptions],
                          start: float, settings: DpsoSettings = DEFAULT_SETTINGS
                          ) -> list[IKResult | None] | None:
    """solve_dpso_plain of each target with its options (one Cancel for all), each from its
    own generator state and with its own time budget, in one compiled call: None for a target
    the kernel refuses (the checked path names what is wrong), and for them all when their
    arrays have no common form (`plain_arguments`). Each one's solve_time_ms is its own solve
    plus its share of the Python since `start` (a perf_counter time)."""
    args = plain_arguments(robot, targets, options, settings)
    if args is None:
        return None
    sk.dpso_plain_solve_many(*args)
    dof, out, solved = robot.dof, args[-2], args[-1].tolist()
    infos = out[:, dof:].tolist()
    share = (time.perf_counter() - start
             - sum(info[sk.SECONDS] for info, ok in zip(infos, solved, strict=True) if ok)) \
        / len(targets)
    return [_plain_result(robot, o, orientation_tolerance(o, t.rotation is not None), q, info,
                          1000.0 * (info[sk.SECONDS] + share)) if ok else None
            for t, o, q, info, ok in zip(targets, options, out[:, :dof], infos, solved,
                                         strict=True)]


def plain_arguments(robot: Robot, targets: list[Target], options: list[SolveOptions],
                    settings: DpsoSettings = DEFAULT_SETTINGS) -> tuple | None:
    """`dpso_solve_kernel.dpso_plain_solve_many`'s arguments for these solves (one Cancel for
    all), its outputs last; None when their arrays have no common form (a position not three
    numbers, a seed of another length). Python only stacks the targets' rows: building each
    one's arrays, as solve_dpso_many does, was ~6 us of Python per target, GIL held. Every
    array is made here in the kernel's types, so numba never compiles another version."""
    n, dof = len(targets), robot.dof
    seeds = [o.seed_joints for o in options]
    given = [k for k, q in enumerate(seeds) if q is not None]
    try:
        positions = np.array([t.position for t in targets], dtype=float)
        rotations = np.array([_IDENTITY if t.rotation is None else t.rotation for t in targets],
                             dtype=float)
        given_rows = np.array([seeds[k] for k in given], dtype=float) if given else None
    except (TypeError, ValueError):  # rows of different lengths, or not numbers
        return None
    if positions.shape != (n, 3) or rotations.shape != (n, 3, 3) or (
            given_rows is not None and given_rows.shape != (len(given), dof)):
        return None
    seed_rows = np.zeros((n, dof))  # a cold solve's row is not read
    if given_rows is not None:
        seed_rows[given] = given_rows
    rows = np.array([(o.tolerance_position, orientation_tolerance(o, t.rotation is not None),
                      o.time_budget, t.rotation is not None, o.seed_joints is not None)
                     for t, o in zip(targets, options, strict=True)], dtype=float)
    cancel = options[0].cancel
    return (robot.model, positions, rotations, rows, POLISH_MARGIN,
            np.array([o.random_int64() for o in options], dtype=np.int64), seed_rows,
            _particles(dof), settings.packed, NOT_CANCELLED if cancel is None else cancel.flag,
            np.zeros((n, dof + sk.INFO_SIZE)), np.zeros(n, dtype=bool))


def _plain_result(robot: Robot, options: SolveOptions, tolerance_orientation: float,
                  q: np.ndarray, info: list[float], solve_time_ms: float) -> IKResult:
    """The plain kernel's answer (q, and its info row as floats) judged."""
    return judged(robot, options, tolerance_orientation, q, info[sk.POSITION_ERROR],
                  info[sk.ORIENTATION_ERROR], _iterations(info), int(info[dk.EVALUATIONS]),
                  solve_time_ms, "dpso", _branch(info))


def seal_plain_solve() -> None:
    """From now on numba compiles no other version of the plain kernel: a call with arrays of
    another type raises TypeError (solve_dpso_plain then converts them) instead of compiling
    for seconds mid-solve. ik.warm_up calls it once the kernel is loaded."""
    sk.dpso_plain_solve.disable_compile()


def solve_dpso_many(problems: list[Problem], settings: DpsoSettings = DEFAULT_SETTINGS
                    ) -> list[tuple[Attempt, float]]:
    """solve_dpso of each problem (one robot, one cell and one Cancel for all), each from its
    own generator state and with its own time budget, in one compiled call; with each its
    seconds. The same answers as one solve_dpso at a time."""
    first = problems[0]
    robot, cancel = first.robot, first.options.cancel
    seeds = [p.seed for p in problems]
    out = np.zeros((len(problems), robot.dof + sk.INFO_SIZE))
    Q, infos = out[:, :robot.dof], out[:, robot.dof:]
    sk.dpso_solve_many(
        robot.model, np.array([p.goal for p in problems]),
        np.array([p.orient for p in problems]),
        np.array([p.tolerances(POLISH_MARGIN) for p in problems]),
        np.array([p.options.random_state()[0] for p in problems], dtype=np.uint64),
        np.array([robot.home if q is None else q for q in seeds], dtype=float),
        np.array([q is not None for q in seeds]),
        np.array([p.options.time_budget for p in problems]), _particles(robot.dof),
        settings.packed, *first.cell, NOT_CANCELLED if cancel is None else cancel.flag, Q, infos)
    return [(_attempt(q, info), info[sk.SECONDS]) for q, info in zip(Q, infos.tolist(), strict=True)]


def _attempt(q: np.ndarray, info: list[float]) -> Attempt:
    """The kernel's answer (q, and its info row as floats) as the dispatcher's Attempt."""
    return Attempt(q, _iterations(info), int(info[dk.EVALUATIONS]), branch=_branch(info),
                   settled=(info[sk.POSITION_ERROR], info[sk.ORIENTATION_ERROR]))


def _iterations(info: list[float]) -> dict[str, int]:
    return {"pso1": int(info[dk.PSO1_IT]), "pso2": int(info[dk.PSO2_IT]),
            "polish": int(info[dk.POLISH_IT]), "local": int(info[sk.LOCAL_IT]),
            "rounds": int(info[sk.ROUNDS])}


def _branch(info: list[float]) -> str:
    return "local" if info[sk.LOCAL] else "global"


def _scheduled(schedule: tuple[int, ...], index: int) -> int:
    return schedule[min(index, len(schedule) - 1)]
