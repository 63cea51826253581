"""The one-call dpso solve (app/ik/dpso_solve_kernel.py): its clock is the caller's, a Cancel
stops it mid-solve, solve_many's compiled chunks answer as one solve at a time, warm starts,
position-only targets and other methods mixed in, and a plain solve's own call (no cell:
teleop's path) answers as the checked path does, whatever form its arrays come in."""

import threading
import time

import numpy as np
import pytest
from numba import njit
from oracle import oracle_errors, oracle_fk

from app import ik
from app.cell import CellClearance, load_cell
from app.ik import Cancel, Keepout, SolveOptions
from app.ik import dpso_solve_kernel as sk
from app.ik.clock import monotonic
from app.ik.dpso import solve_dpso_plain
from app.pose import Target

UNREACHABLE = Target(np.array([2.5, 2.5, 2.5]), np.eye(3))


@njit
def _now():
    return monotonic()


def test_the_compiled_clock_is_perf_counter():
    _now()
    for _ in range(100):
        before = time.perf_counter()
        now = _now()
        after = time.perf_counter()
        assert before <= now <= after


def test_a_cancel_set_mid_solve_stops_it_with_its_best_joints(robot):
    cancel = Cancel()
    results = []
    solver = threading.Thread(target=lambda: results.append(ik.solve(
        robot, UNREACHABLE, "dpso", SolveOptions(time_budget=10.0, cancel=cancel))))
    solver.start()
    time.sleep(0.05)
    cancel.set("test")
    solver.join(timeout=5.0)  # the budget is 10 s: only the flag can end it this soon
    assert not solver.is_alive()
    (result,) = results
    assert not result.reached and np.all(np.isfinite(result.joints))
    assert result.iterations["rounds"] >= 1


def test_chunks_answer_as_one_solve_at_a_time(robot, rng):
    qs = robot.random_joints(rng, 20)
    targets, methods, opts = [], [], []
    for i, q in enumerate(qs):
        T = oracle_fk(robot, q)
        seed = None if i % 3 else q + rng.uniform(-0.05, 0.05, robot.dof)
        targets.append(Target(T[:3, 3].copy()) if i % 4 == 1 else Target.of_pose(T))
        methods.append("jacobian" if i == 7 else "dpso")
        opts.append(SolveOptions(random_seed=i, seed_joints=seed, tolerance_position=1e-5,
                                 tolerance_orientation=1e-5))
    targets.append(UNREACHABLE)
    methods.append("dpso")
    opts.append(SolveOptions(random_seed=99, time_budget=0.01))
    many = ik.solve_many(robot, targets, methods, opts, workers=2)
    for target, method, o, result in zip(targets, methods, opts, many, strict=True):
        one = ik.solve(robot, target, method, o)
        assert result.method == method and result.branch == one.branch
        if target is not UNREACHABLE:  # the unreachable one's rounds depend on the clock
            assert np.array_equal(result.joints, one.joints)
            assert result.iterations == one.iterations and result.evaluations == one.evaluations
            pos, ori = oracle_errors(robot, result.joints, target.position, target.rotation)
            assert result.reached == (pos <= 1e-5 and ori <= 1e-5)
            assert result.position_error == one.position_error
        assert result.solve_time_ms > 0.0
    assert many[-1].reached is False


def test_a_chunks_plain_solves_share_one_call_and_the_others_take_the_checked_path(
        robot, rng, monkeypatch):
    """In one chunk: plain solves (cold, warm, position only, integer tolerances and budget, a
    list seed), and solves the plain call does not take (a cell, position priority with an
    orientation, another Cancel, another method). Each answers as one solve at a time, only
    the plain ones with the first one's Cancel went into the plain call, and no form of their
    arguments made numba compile another version of it."""
    ik.warm_up()
    versions = len(sk.dpso_plain_solve_many.signatures)
    taken: list[int] = []
    real = ik.solve_dpso_plain_many
    monkeypatch.setattr(ik, "solve_dpso_plain_many",
                        lambda robot, targets, options, start: taken.append(len(targets))
                        or real(robot, targets, options, start))
    keepout = Keepout(CellClearance(robot, load_cell("vessel")), 0.02)
    qs = robot.random_joints(rng, 8)
    poses = [Target.of_pose(oracle_fk(robot, q)) for q in qs]
    near = np.clip(qs[1] + 0.03, robot.lower, robot.upper)
    plain = [SolveOptions(random_seed=0), SolveOptions(random_seed=1, seed_joints=near),
             SolveOptions(random_seed=2, tolerance_position=1, tolerance_orientation=1,
                          time_budget=1),
             SolveOptions(random_seed=3, seed_joints=near.tolist(), priority="position")]
    others = [SolveOptions(random_seed=4, clearance=keepout),
              SolveOptions(random_seed=5, priority="position"),
              SolveOptions(random_seed=6, cancel=Cancel()), SolveOptions(random_seed=7)]
    targets = [*poses[:3], Target(poses[3].position), *poses[4:]]
    methods = ["dpso"] * 7 + ["jacobian"]
    many = ik.solve_many(robot, targets, methods, plain + others, workers=1)
    assert taken == [4]  # the chunk's plain solves, in one call
    for target, method, o, result in zip(targets, methods, plain + others, many, strict=True):
        one = ik.solve(robot, target, method, o)
        assert np.array_equal(result.joints, one.joints)
        assert (result.method, result.branch, result.iterations, result.evaluations,
                result.priority, result.detail) == (one.method, one.branch, one.iterations,
                                                    one.evaluations, one.priority, one.detail)
        pos, ori = oracle_errors(robot, result.joints, target.position, target.rotation)
        assert abs(result.position_error - pos) < 1e-9
        assert (result.reached, result.position_reached) == (one.reached, one.position_reached)
        assert result.position_reached == (pos <= o.tolerance_position and result.detail is None)
        if target.rotation is not None and o.priority == "pose":
            assert result.reached == (result.position_reached and ori <= o.tolerance_orientation)
    whole = SolveOptions(random_seed=8, tolerance_position=1, tolerance_orientation=1,
                         time_budget=1)  # a chunk of integers only
    (alone,) = ik.solve_many(robot, poses[:1], "dpso", whole)
    assert np.array_equal(alone.joints, ik.solve(robot, poses[0], "dpso", whole).joints)
    assert len(sk.dpso_plain_solve_many.signatures) == versions


def test_a_bad_argument_in_a_plain_chunk_is_named_by_the_checked_path(robot, rng):
    """Rows the plain call refuses (a NaN position, a seed outside its limits) or whose arrays
    have no common form (a seed of another length) are named as one solve would name them."""
    targets = [Target.of_pose(oracle_fk(robot, q)) for q in robot.random_joints(rng, 8)]
    inside = np.array(robot.home)
    for row, target, seed, message in [
            (5, Target(np.array([0.0, np.nan, 1.0])), None, "position must be within"),
            (2, None, np.r_[inside[:5], 1e3], r"seed_joints\[5\] = 1000 is outside"),
            (7, None, np.r_[inside[:5], np.nan], "seed_joints must be finite"),
            (0, None, inside[:4], "seed_joints must have 6")]:
        chunk = list(targets)
        chunk[row] = target or chunk[row]
        opts = [SolveOptions(random_seed=i) for i in range(8)]
        opts[row] = SolveOptions(seed_joints=seed)
        with pytest.raises(ik.SolveError, match=message):
            ik.solve_many(robot, chunk, "dpso", opts, workers=1)


def test_a_round_that_only_ranks_orders_its_particles_by_their_fitness(robot, rng):
    """The first rounds run no swarm iteration (DpsoSettings' schedules): their candidates are
    the drawn particles best first, by eq. 15's fitness (PSO-1: position) and PSO-2's, each
    computed here by the oracle FK."""
    from app.ik import dpso, dpso_kernels, dpso_solve_kernel
    from app.ik.swarm_kernels import NO_CELL

    packed = dpso.DEFAULT_SETTINGS.packed
    params = packed[dpso_solve_kernel.PARAMS_AT:dpso_solve_kernel.LOCAL_AT]
    goal_q = robot.random_joints(rng, 1)[0]
    target = Target.of_pose(oracle_fk(robot, goal_q))
    X = robot.random_joints(rng, 48)
    for name, at in (("pso1", dpso_solve_kernel.PSO1_AT), ("pso2", dpso_solve_kernel.PSO2_AT)):
        coefficients = packed[at:at + dpso_kernels.SIGMA + 1]
        rho, sigma = coefficients[dpso_kernels.RHO], coefficients[dpso_kernels.SIGMA]
        ranked, iterations, evaluations = dpso_kernels._swarm(
            X.copy(), 0, coefficients, params[dpso_kernels.POSITION_SWITCH],
            params[dpso_kernels.VMAX_FRACTION], robot.model, target.goal, True,
            np.array([1], dtype=np.uint64), 8, NO_CELL)
        fitness = [rho * p + sigma * o for p, o in (
            oracle_errors(robot, q, target.position, target.rotation) for q in ranked)]
        assert (iterations, evaluations) == (0, 48), name
        assert sorted(map(tuple, ranked)) == sorted(map(tuple, X)), name  # the same particles
        assert np.all(np.diff(fitness) >= -1e-12), name  # best first


def _checked(robot, target, options):
    """The same solve through the dispatcher's checked path (`_prepare`, then solve_dpso): what
    every solve took before plain ones got their own call."""
    problem, run = ik._prepare(robot, target, "dpso", options)
    return ik._run(problem, "dpso", run, time.perf_counter())


def _layouts(q):
    """q in each form a caller may pass: an array, a list, a strided view, float32, or no
    seed at all (a cold solve)."""
    return [q.copy(), q.tolist(), np.stack([q, q], axis=1)[:, 0], q.astype(np.float32), None]


def test_a_plain_solve_answers_as_the_checked_path_in_any_layout(robot, rng):
    ik.warm_up()
    versions = len(sk.dpso_plain_solve.signatures)
    for i, q in enumerate(robot.random_joints(rng, 24)):
        T = oracle_fk(robot, q)
        near = np.clip(q + rng.uniform(-0.05, 0.05, robot.dof), robot.lower, robot.upper)
        # views of T: its position column and rotation block are not contiguous
        target = [Target(T[:3, 3].copy()), Target(T[:3, 3], T[:3, :3]),
                  Target.of_pose(T)][i % 3]
        seed = _layouts(near)[i % 5]
        given = None if seed is None else np.array(seed, dtype=float)
        options = SolveOptions(random_seed=i, seed_joints=seed, tolerance_position=1e-5,
                               tolerance_orientation=1e-5)
        fast = solve_dpso_plain(robot, target, options, time.perf_counter())  # what solve takes
        checked = _checked(robot, target, options)
        assert fast is not None
        assert np.array_equal(fast.joints, checked.joints)
        assert np.array_equal(ik.solve(robot, target, "dpso", options).joints, fast.joints)
        assert (fast.branch, fast.iterations, fast.evaluations, fast.reached,
                fast.position_reached, fast.position_error, fast.orientation_error) == (
            checked.branch, checked.iterations, checked.evaluations, checked.reached,
            checked.position_reached, checked.position_error, checked.orientation_error)
        pos, ori = oracle_errors(robot, fast.joints, target.position, target.rotation)
        assert fast.reached == (pos <= 1e-5 and ori <= 1e-5)
        assert abs(fast.position_error - pos) < 1e-9
        if seed is not None:  # the caller's seed is never written
            assert np.array_equal(np.array(seed, dtype=float), given)
    # no layout made numba compile another version of the kernel (seconds, mid-solve)
    assert len(sk.dpso_plain_solve.signatures) == versions


def test_a_warm_start_the_kernel_refuses_is_named_by_the_checked_path(robot):
    target = Target(np.array([0.0, 0.8, -5.0]), np.eye(3))
    inside = np.array(robot.home)
    for seed, message in [(np.r_[inside[:5], np.inf], "seed_joints must be finite"),
                          (np.r_[inside[:5], 1e3], r"seed_joints\[5\] = 1000 is outside"),
                          (np.zeros((2, 6)), "seed_joints must have 6"),
                          (["a"] * 6, "seed_joints must be 6 numbers")]:
        with pytest.raises(ik.SolveError, match=message):
            ik.solve(robot, target, "dpso", SolveOptions(seed_joints=seed))
    with pytest.raises(ik.SolveError, match="position must be within"):
        ik.solve(robot, Target(np.array([0.0, 0.8, 1e9])), "dpso",
                 SolveOptions(seed_joints=inside))


def test_a_plain_solve_draws_from_every_bit_of_its_random_seed(robot, rng):
    """random_seed reaches the plain kernel as the int64 with the same 64 bits: seeds at and
    past 2**63 (and past 2**64, which are masked) answer as the checked path's uint64 state."""
    q = robot.random_joints(rng, 1)[0]
    target = Target.of_pose(oracle_fk(robot, q))
    def tight(random_seed):
        return SolveOptions(random_seed=random_seed, tolerance_position=1e-6,
                            tolerance_orientation=1e-6)

    answers = set()
    for random_seed in (0, 2**63 - 1, 2**63, 2**63 + 12345, 2**64 - 1, 2**64 + 7, 2**70 + 3):
        options = tight(random_seed)
        fast = solve_dpso_plain(robot, target, options, time.perf_counter())
        checked = _checked(robot, target, options)
        assert fast is not None and np.array_equal(fast.joints, checked.joints), random_seed
        assert (fast.iterations, fast.evaluations) == (checked.iterations, checked.evaluations)
        answers.add((tuple(fast.joints), fast.evaluations))
    same = solve_dpso_plain(robot, target, tight(7), time.perf_counter())
    masked = solve_dpso_plain(robot, target, tight(2**64 + 7), time.perf_counter())
    assert np.array_equal(same.joints, masked.joints)  # 2**64 + 7 is seed 7's bits
    assert len(answers) > 1  # the seeds do draw differently


def test_the_plain_kernel_takes_read_only_and_integer_arguments_without_compiling(robot):
    """A read-only position (a frozen array a caller shares) and integer tolerances are not the
    kernel's types: the solve still answers, exactly as the checked path, and numba compiled no
    version for them (the kernel is sealed once warm)."""
    ik.warm_up()
    versions = len(sk.dpso_plain_solve.signatures)
    q = np.array(robot.home)
    T = oracle_fk(robot, q)
    position = T[:3, 3].copy()
    position.flags.writeable = False
    target = Target(position, T[:3, :3].copy())
    options = SolveOptions(random_seed=3, tolerance_position=1, tolerance_orientation=1,
                           seed_joints=q)
    fast = solve_dpso_plain(robot, target, options, time.perf_counter())
    checked = _checked(robot, target, options)
    assert fast is not None and np.array_equal(fast.joints, checked.joints)
    assert fast.reached and fast.branch == checked.branch == "local"
    assert len(sk.dpso_plain_solve.signatures) == versions


def test_a_target_the_plain_kernel_refuses_is_named_by_the_checked_path(robot):
    """The kernel checks the target's position itself (cold and warm): out of bounds or NaN,
    the checked path answers, naming it."""
    for position in ([0.0, 0.8, 1e9], [0.0, np.nan, 0.5], [-1e9, 0.0, 0.0]):
        for seed in (None, np.array(robot.home)):
            options = SolveOptions(seed_joints=seed)
            target = Target(np.array(position))
            assert solve_dpso_plain(robot, target, options, time.perf_counter()) is None
            with pytest.raises(ik.SolveError, match="position must be within"):
                ik.solve(robot, target, "dpso", options)
