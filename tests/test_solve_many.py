"""ik.solve_many: every answer checked by the independent FK, the same answers as one solve at a
time (whatever thread ran them), chained trajectories continuous."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from oracle import oracle_errors, oracle_fk, oracle_local_solve

from app import ik
from app.ik import SolveError, SolveOptions
from app.pose import Target


def _targets(robot, rng, n):
    return [Target.of_pose(oracle_fk(robot, q)) for q in robot.random_joints(rng, n)]


@pytest.mark.parametrize("workers", [1, 2, 4])
def test_same_answers_as_one_at_a_time(robot, rng, workers):
    targets = _targets(robot, rng, 40)
    opts = [SolveOptions(tolerance_position=1e-6, tolerance_orientation=1e-6, random_seed=i)
            for i in range(len(targets))]
    many = ik.solve_many(robot, targets, "dpso", opts, workers=workers)
    for target, o, result in zip(targets, opts, many, strict=True):
        pos, ori = oracle_errors(robot, result.joints, target.position, target.rotation)
        assert result.reached and pos <= 1e-6 and ori <= 1e-6
        assert np.array_equal(result.joints, ik.solve(robot, target, "dpso", o).joints)


def test_methods_and_options_per_target(robot, rng):
    targets = _targets(robot, rng, 3)
    methods = ["dpso", "jacobian", "dpso"]
    opts = [SolveOptions(random_seed=1), SolveOptions(seed_joints=robot.home),
            SolveOptions(tolerance_position=1e-9, tolerance_orientation=1e-9, random_seed=2)]
    results = ik.solve_many(robot, targets, methods, opts)
    assert [r.method for r in results] == methods
    pos, ori = oracle_errors(robot, results[2].joints, targets[2].position, targets[2].rotation)
    assert pos <= 1e-9 and ori <= 1e-9


def test_chain_warm_starts_each_target_from_the_previous_answer(robot):
    """A straight 20 cm line in 2 cm steps: each answer is the exact local least-squares answer
    from the previous one (the Jacobian is well conditioned along it, so that one is unique)."""
    start = np.array([5.0, 0.3, 0.4, 0.6, 0.5, 0.2])
    T = oracle_fk(robot, start)
    line = [Target(T[:3, 3] + [0.0, 0.02 * k, 0.0], T[:3, :3].copy()) for k in range(1, 11)]
    results = ik.solve_many(robot, line, "dpso", SolveOptions(seed_joints=start, random_seed=0),
                            chain=True)
    previous = start
    for target, result in zip(line, results, strict=True):
        pos, ori = oracle_errors(robot, result.joints, target.position, target.rotation)
        assert result.reached and pos <= 0.005 and ori <= 0.008
        assert result.branch == "local"
        exact = oracle_local_solve(robot, previous, target.position, target.rotation)
        assert np.allclose(result.joints, exact, atol=1e-5)
        previous = result.joints


def test_bad_arguments_are_named(robot, rng):
    targets = _targets(robot, rng, 2)
    with pytest.raises(SolveError, match="2 targets need as many"):
        ik.solve_many(robot, targets, ["dpso"])
    with pytest.raises(SolveError, match="seed_joints must have 6"):
        ik.solve_many(robot, targets, "dpso", SolveOptions(seed_joints=np.zeros(2)), workers=2)


@pytest.mark.parametrize("workers", [1, 2])
def test_the_first_bad_target_in_order_is_named_whichever_thread_meets_one(robot, rng, workers):
    """Each worker checks its own chunks: with bad targets in several chunks (the later one
    met first, by the calling thread's own chunk), the error still names the first in order."""
    targets = _targets(robot, rng, 40)
    opts = [SolveOptions(random_seed=i) for i in range(40)]
    opts[37] = SolveOptions(seed_joints=np.zeros(3))
    opts[21] = SolveOptions(seed_joints=np.zeros(4))
    for _ in range(5):
        with pytest.raises(SolveError, match=r"seed_joints must have 6 numbers, got shape \(4,\)"):
            ik.solve_many(robot, targets, "dpso", opts, workers=workers)
    targets[30] = Target(np.array([0.0, 0.0, 1e9]))
    with pytest.raises(SolveError, match=r"seed_joints must have 6 numbers, got shape \(4,\)"):
        ik.solve_many(robot, targets, "dpso", opts, workers=workers)
    opts[21] = SolveOptions()
    with pytest.raises(SolveError, match="position must be within"):
        ik.solve_many(robot, targets, "dpso", opts, workers=workers)


@given(st.integers(1, 3000), st.integers(1, 8))
def test_the_chunks_cover_the_batch_in_order_and_shrink_as_it_ends(n, threads):
    """Each target in exactly one chunk, in order; no chunk over CHUNK nor over an equal share
    per thread of what was left; the last `threads` chunks at most MIN_CHUNK each once the
    batch is long enough to have had full ones."""
    chunks = ik._Chunks(n, threads)
    taken = list(iter(chunks.take, None))
    assert [i for c in taken for i in c] == list(range(n))
    start = 0
    for c in taken:
        assert 1 <= len(c) <= min(ik.CHUNK, -(-(n - start) // threads))
        start = c.stop
    if n >= 4 * threads * ik.CHUNK:
        assert len(taken[0]) == ik.CHUNK
        assert all(len(c) <= ik.MIN_CHUNK for c in taken[-threads:])
