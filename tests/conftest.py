import os
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings

sys.path.insert(0, str(Path(__file__).parent))

from app.robot import paper_robot

# Hypothesis: `ci` (the default, what `make test` runs) is derandomised, so a run is repeatable
# and a failure reproduces by rerunning; `dev` (HYPOTHESIS_PROFILE=dev) draws fresh examples,
# EXAMPLES_SCALE times as many, and remembers failing ones in .hypothesis/.
settings.register_profile("ci", derandomize=True, database=None, deadline=None, print_blob=True)
settings.register_profile("dev", deadline=None)
PROFILE = os.environ.get("HYPOTHESIS_PROFILE", "ci")
settings.load_profile(PROFILE)
EXAMPLES_SCALE = 10 if PROFILE == "dev" else 1


def examples(n: int) -> int:
    """A test's example count under the loaded profile (n in `ci`)."""
    return n * EXAMPLES_SCALE


# Table 3 of the paper: (position, roll-pitch-yaw).
TABLE3 = [
    ((-1.99, 0.642, -3.14), (-2.35, -0.82, -1.74)),
    ((-0.6, 0.425, -2.84), (-1.43, 0.87, -3.03)),
    ((-0.002, 0.82, -10.0), (1.57, 1.57, 0.0)),
    ((1.62, 1.62, -5.0), (-1.57, 0.78, 0.78)),
]


@pytest.fixture(scope="session", autouse=True)
def compiled_kernels():
    """Compile (on a fresh checkout) or load numba's kernels once, before any test: a fresh CI
    box takes over a minute for it, which no server's start-up deadline should have to absorb."""
    from app.ik import warm_up

    warm_up()


@pytest.fixture(scope="session")
def robot():
    return paper_robot()


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


@pytest.fixture(scope="session")
def shared_station():
    """The session's one station process (`python -m app serve`), shared by the end-to-end
    tests that talk to it over its sockets only and do not care where its arm is."""
    from live_server import station_process

    with station_process() as station:
        yield station


@pytest.fixture(scope="module")
def server(request):
    """A station process the test talks to over its sockets only. It starts latched; a test
    leaves it with no operator, its mode and speed as it found them. A module marked
    `drives_arm` gets one of its own: where an earlier module's driving left the arm (near full
    stretch, a singular wrist, still braking) changes what the next module's driving sees. The
    marker's keywords are that station's settings (`drives_arm(DPSO_TELEOP__STALE_AFTER="0.5")`)."""
    drives = request.node.get_closest_marker("drives_arm")
    if drives is None:
        yield request.getfixturevalue("shared_station")
        return
    from live_server import station_process

    with station_process(env=drives.kwargs) as station:
        yield station


@pytest.fixture(scope="module")
def local_server():
    """A station in this process (uvicorn + viser in a thread), one per module, for the tests
    that read or patch its objects (`local_server.station`: session, scene, pool)."""
    from live_server import live_server

    with live_server() as live:
        yield live


# The longest modules (real-time drives, station restarts; `--durations` in `make test`), run
# first: `--dist loadfile` hands modules out in collection order, and the alphabet put the two
# longest last, so one worker was still driving the arm while the other had nothing left.
LONGEST_FIRST = ("test_ws.py", "test_ws_safety.py", "test_durable.py", "test_rest_fuzz.py",
                 "test_rest_hostile.py", "test_safety.py", "test_cell_teleop.py",
                 "test_teleop_priority.py")


def pytest_collection_modifyitems(items):
    """A test that uses a live station is end to end too (`-m "not e2e"`: the in-process tests
    alone); the LONGEST_FIRST modules are collected first, in that order (stable otherwise)."""
    for item in items:
        if {"server", "local_server"} & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.e2e)
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))
