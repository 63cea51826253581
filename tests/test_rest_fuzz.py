"""Property-based tests of the REST API on a real uvicorn server.

schemathesis derives valid and invalid requests for every operation from the OpenAPI schema and
checks the answers against it; hypothesis throws arbitrary JSON (huge numbers, NaN and
Infinity tokens, numbers as strings, nesting, wrong types) at /solve, /solve/batch and /fk.
Never a 5xx; a 4xx always carries a `detail`; a 200 is finite, and its pose and errors match an
independent FK (tests/oracle.py, scipy for the rotations).
"""

import dataclasses
import json
import types

import httpx
import numpy as np
import pytest
import schemathesis
from conftest import examples
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from live_server import live_server, station_settings
from oracle import oracle_errors, oracle_fk
from schemathesis.specs.openapi.checks import positive_data_acceptance
from scipy.spatial.transform import Rotation

from app import ik
from app.robot import paper_robot
from app.server import rest, solve_lane
from app.server.app import create_app
from app.wire.rest import SolveRequest

pytestmark = pytest.mark.e2e  # a real server (tests/live_server.py) or process

FUZZ_BUDGET = 0.01  # s: most generated targets are unreachable and would spend their whole budget
FUZZ_SETTINGS = settings(max_examples=examples(80),
                         suppress_health_check=[HealthCheck.too_slow])


@pytest.fixture(scope="module")
def fuzz_server():
    """A live server whose solves spend at most FUZZ_BUDGET and whose batches stop after 2 s,
    so a few hundred generated requests finish in seconds; validation and answers are real."""
    real_solve, real_many = ik.solve, ik.solve_many

    def quick(options):
        return dataclasses.replace(options, time_budget=min(options.time_budget, FUZZ_BUDGET))

    def quick_solve(robot, target, method, options):
        return real_solve(robot, target, method, quick(options))

    def quick_many(robot, targets, methods, options, **kwargs):  # its chunks skip ik.solve
        return real_many(robot, targets, methods, [quick(o) for o in options], **kwargs)

    with pytest.MonkeyPatch.context() as mp, live_server() as srv:
        mp.setattr(ik, "solve", quick_solve)
        mp.setattr(ik, "solve_many", quick_many)
        mp.setattr(rest, "BATCH_TIME_CAP", 2.0)
        yield srv


@pytest.fixture(scope="module")
def client(fuzz_server):
    with httpx.Client(base_url=fuzz_server.url, timeout=30) as c:
        yield c


# ----- schemathesis: the OpenAPI schema as the test oracle -------------------------------------
# The schema comes from the app object (nothing runs): schemathesis' lazy from_fixture loader
# does not work with pytest 9 (it sets the private `Function._nodeid`).
schema = schemathesis.openapi.from_dict(create_app(paper_robot(), station_settings()).openapi())
# One test per operation, by name (schemathesis' own parametrize gives its items one node id,
# which pytest-xdist runs once for all).
OPERATIONS = {op.label: op for op in (result.ok() for result in schema.get_all_operations())}


def cases(operation):
    """The operation's schema examples, valid requests and invalid ones (those an operation
    without parameters cannot have are left out)."""
    strategies = list(operation.get_strategies_from_examples())
    strategies.append(operation.as_strategy(schemathesis.GenerationMode.POSITIVE))
    if operation.body or any(True for _ in operation.iter_parameters()):
        strategies.append(operation.as_strategy(schemathesis.GenerationMode.NEGATIVE))
    return st.one_of(*strategies)


@pytest.mark.parametrize("label", sorted(OPERATIONS))
def test_every_operation_conforms_to_its_schema(label, fuzz_server):
    """No 5xx, documented status codes and content types, bodies that match the schema, and
    invalid requests rejected. Not required: that every schema-valid request is accepted, since
    some rules cannot be written in the schema (seed_joints inside this robot's limits and of its
    length, rpy and quaternion not both)."""

    @settings(max_examples=examples(60))
    @given(case=cases(OPERATIONS[label]))
    def conforms(case):
        case.call_and_validate(base_url=fuzz_server.url, excluded_checks=[positive_data_acceptance])

    conforms()


# ----- hypothesis: arbitrary JSON at the solver routes -----------------------------------------
HOSTILE_NUMBERS = st.one_of(
    st.floats(),  # NaN and +-inf go out as the NaN / Infinity tokens Python's json accepts
    st.integers(min_value=-(10**30), max_value=10**30),
    st.sampled_from([1e308, -1e308, 5e-324, 1e155, 1e-300, 0.0, -0.0, 2**63, 2**64]))
SCALARS = st.one_of(st.none(), st.booleans(), HOSTILE_NUMBERS, st.text(max_size=8),
                    st.sampled_from(["NaN", "Infinity", "-inf", "1", "1e400", "dpso"]))
ANY_JSON = st.recursive(SCALARS, lambda inner: st.lists(inner, max_size=4)
                        | st.dictionaries(st.text(max_size=6), inner, max_size=4), max_leaves=12)


def field(plausible):
    """A plausible value 4 times in 5 (so many requests are valid and get solved), else anything."""
    hostile = ANY_JSON | st.lists(HOSTILE_NUMBERS, min_size=1, max_size=7)
    return st.integers(0, 4).flatmap(lambda i: hostile if i == 0 else plausible)


def floats(lo: float, hi: float, n: int):
    return st.lists(st.floats(lo, hi), min_size=n, max_size=n)


_ROBOT = paper_robot()
SEED_JOINTS = st.tuples(*(st.floats(lo, hi) for lo, hi in zip(_ROBOT.lower, _ROBOT.upper,
                                                                strict=True))).map(list)
SOLVE_BODY = st.fixed_dictionaries({"position": field(floats(-12, 12, 3))}, optional={
    "rpy": field(floats(-4, 4, 3)),
    "quaternion": field(floats(-1, 1, 4)),
    "method": field(st.sampled_from(sorted(ik.METHODS))),
    "seed_joints": field(SEED_JOINTS),
    "tolerance": field(st.fixed_dictionaries({}, optional={"position": st.floats(1e-9, 1),
                                                           "orientation": st.floats(1e-9, 3)})),
    "time_budget": field(st.floats(1e-4, 10)),
    "random_seed": field(st.integers(min_value=0, max_value=2**63 - 1)),
})
BATCH_BODY = st.fixed_dictionaries({"targets": field(st.lists(SOLVE_BODY, min_size=1, max_size=3))},
                                   optional={"chain": field(st.booleans())})
FK_BODY = st.fixed_dictionaries({"joints": field(SEED_JOINTS | floats(-1000, 1000, 6))})


def post(client, path, body):
    """POST body as JSON text; Python's json writes NaN and Infinity as bare tokens."""
    return client.post(path, content=json.dumps(body), headers={"content-type": "application/json"})


def checked(response) -> dict | None:
    """The 200 body, or None after checking a 4xx carries a `detail`; a 5xx fails."""
    assert response.status_code in (200, 422), response.text
    body = response.json()
    if response.status_code == 200:
        return body
    assert isinstance(body["detail"], str) and body["detail"]
    return None


def target_rotation(request: dict):
    """The request's orientation via scipy (intrinsic XYZ; quaternion [w, x, y, z])."""
    if request.get("rpy") is not None:
        return Rotation.from_euler("XYZ", request["rpy"]).as_matrix()
    if request.get("quaternion") is not None:
        w, x, y, z = request["quaternion"]
        return Rotation.from_quat([x, y, z, w]).as_matrix()
    return None


def check_answer(robot, answer: dict, request: dict) -> None:
    q = np.array(answer["joints"], dtype=float)
    assert q.shape == (robot.dof,) and np.all(np.isfinite(q))
    assert np.all(q >= robot.lower) and np.all(q <= robot.upper)
    T = oracle_fk(robot, q)
    assert np.allclose(answer["pose"]["position"], T[:3, 3], atol=1e-9)
    assert np.allclose(Rotation.from_euler("XYZ", answer["pose"]["rpy"]).as_matrix(), T[:3, :3],
                       atol=1e-9)
    rotation = target_rotation(request)
    pos, ori = oracle_errors(robot, q, request["position"], rotation)
    assert answer["position_error"] == pytest.approx(pos, abs=1e-9)
    assert answer["orientation_error"] == pytest.approx(ori, abs=1e-6)
    if answer["reached"]:
        tolerance = request.get("tolerance", {})
        assert pos <= tolerance.get("position", 0.005) + 1e-12
        if rotation is not None:
            assert ori <= tolerance.get("orientation", 0.008) + 1e-9


@FUZZ_SETTINGS
@given(body=SOLVE_BODY | ANY_JSON)
def test_solve_survives_any_json(client, robot, body):
    answer = checked(post(client, "/solve", body))
    if answer is not None:
        check_answer(robot, answer, body)


# JSON that FastAPI's route parses (any application/*+json) and the solve lane leaves to it.
ROUTE_JSON = "application/vnd.dpso+json"
ANSWER_HEADERS = ("content-type", "content-security-policy", "retry-after")


@pytest.fixture(scope="module")
def lane_answers(fuzz_server):
    """How many requests the solve lane answered itself (it calls the route's function)."""
    answered = [0]

    async def counted(req, request):
        answered[0] += 1
        return await rest.solve(req, request)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(solve_lane, "rest", types.SimpleNamespace(solve=counted))
        yield answered


@FUZZ_SETTINGS
@given(body=SOLVE_BODY | ANY_JSON)
@example(body={"position": [1.0, 0.0, -1.0], "seed_joints": [0.0, 0.0]})  # the solver refuses:
@example(body={"position": [1.0, 0.0, -1.0], "seed_joints": [100.0] * 6})  # 422 from its error
@example(body={"position": [1.0, 0.0, -1.0], "rpy": [0, 0, 0], "quaternion": [1, 0, 0, 0]})
def test_the_solve_lane_answers_as_fastapis_route(client, robot, lane_answers, body):
    """The same body as application/json (the lane) and as +json (FastAPI's route): the same
    status, headers and error; two 200s that did the same work give the same joints. The lane
    answers every body the model validates, and only those."""
    if isinstance(body, dict) and "random_seed" not in body:
        body = {**body, "random_seed": 7}  # the same draws in both solves
    text = json.dumps(body)
    valid = True
    try:
        SolveRequest.model_validate_json(text)
    except ValueError:
        valid = False
    before = lane_answers[0]
    lane = client.post("/solve", content=text, headers={"content-type": "application/json"})
    assert lane_answers[0] == before + valid
    route = client.post("/solve", content=text, headers={"content-type": ROUTE_JSON})
    assert lane_answers[0] == before + valid
    assert lane.status_code == route.status_code, (lane.text, route.text)
    assert [lane.headers.get(h) for h in ANSWER_HEADERS] == \
        [route.headers.get(h) for h in ANSWER_HEADERS]
    answer, reference = checked(lane), checked(route)
    if answer is None:
        assert lane.json() == route.json()
        return
    check_answer(robot, answer, body)
    check_answer(robot, reference, body)
    assert answer.keys() == reference.keys()
    if answer["iterations"] == reference["iterations"]:
        assert answer["joints"] == reference["joints"]


@FUZZ_SETTINGS
@given(body=BATCH_BODY | ANY_JSON)
def test_batch_survives_any_json(client, robot, body):
    answer = checked(post(client, "/solve/batch", body))
    if answer is not None:
        assert len(answer["results"]) <= len(body["targets"])
        if answer["complete"]:
            assert len(answer["results"]) == len(body["targets"])
        for result, request in zip(answer["results"], body["targets"], strict=False):
            check_answer(robot, result, request)


@FUZZ_SETTINGS
@given(body=FK_BODY | ANY_JSON)
def test_fk_survives_any_json(client, robot, body):
    answer = checked(post(client, "/fk", body))
    if answer is not None:
        q = np.array(answer["joints"], dtype=float)
        assert np.all(np.isfinite(q)) and np.allclose(q, body["joints"])
        assert np.allclose(answer["pose"]["position"], oracle_fk(robot, q)[:3, 3], atol=1e-9)
        inside = bool(np.all(q >= robot.lower) and np.all(q <= robot.upper))
        assert answer["within_limits"] == inside


def test_an_answer_json_cannot_carry_is_refused_naming_it():
    """JSON has no NaN or inf: an answer whose joints, pose or errors are not finite is a
    SolveError (422 naming it), never a 500 or a body no client can parse; a finite one is
    the result's own wire form, its pose the oracle FK's."""
    from app.server.metrics import Metrics

    robot = paper_robot()
    st_ = types.SimpleNamespace(robot=robot, metrics=Metrics())
    q = np.array(robot.home)

    def result(joints, position_error=0.0, pose=None):
        r = ik.IKResult(robot, joints, True, position_error, 0.0, {}, 1, 0.1, "dpso", "global")
        r._pose = pose
        return r

    bad_pose = oracle_fk(robot, q)
    bad_pose[1, 3] = np.inf
    for bad in (result(np.r_[q[:5], np.nan]), result(q, position_error=np.inf),
                result(q, pose=bad_pose)):
        with pytest.raises(ik.SolveError, match="no finite answer"):
            rest._answer(st_, bad)
    answer = rest._answer(st_, result(q))
    assert answer["joints"] == q.tolist()
    assert np.allclose(answer["pose"]["position"], oracle_fk(robot, q)[:3, 3], atol=1e-12)
