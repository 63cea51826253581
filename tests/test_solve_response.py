"""The solver's result fields on the wire: /solve declares branch, manipulability and
min_singular_value (FastAPI drops undeclared ones), checked against the oracle."""

import httpx
import numpy as np
import pytest
from oracle import oracle_errors, oracle_fk, oracle_singular_values


def test_warm_solve_reports_branch_and_singularity(server, robot, rng):
    seed = robot.random_joints(rng, 1)[0]
    T = oracle_fk(robot, seed)
    body = httpx.post(server.url + "/solve", json={
        "position": (T[:3, 3] + [0.003, 0.0, 0.0]).tolist(), "seed_joints": seed.tolist()},
        timeout=30).json()
    pos, _ = oracle_errors(robot, body["joints"], T[:3, 3] + [0.003, 0.0, 0.0])
    assert body["reached"] and pos <= 0.005 and body["branch"] == "local"
    sv = oracle_singular_values(robot, body["joints"])
    assert body["manipulability"] == pytest.approx(float(np.prod(sv)), rel=1e-5)
    assert body["min_singular_value"] == pytest.approx(float(sv[-1]), rel=1e-5)
    cold = httpx.post(server.url + "/solve", json={"position": T[:3, 3].tolist()},
                      timeout=30).json()
    assert cold["branch"] == "global"
