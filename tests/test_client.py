"""app.client against a live station: REST answers as the server's models (checked by the
independent FK), refusals as StationError, the teleop websocket's messages typed, and the async
variants."""

import asyncio

import numpy as np
import pytest
from conftest import TABLE3
from live_server import TOKEN
from oracle import oracle_errors, oracle_fk

from app.client import (
    AsyncStationClient,
    AsyncTeleopClient,
    StationClient,
    StationError,
    TeleopClient,
    TeleopError,
)
from app.pose import rpy_to_matrix
from app.urdf import robot_urdf
from app.wire.rest import BatchResponse, SolveResponse
from app.wire.teleop import ErrorMessage, Pong, StateMessage, Welcome


def test_rest_calls(server, robot):
    position, rpy = TABLE3[0]
    with StationClient(server.url) as station:
        answer = station.solve(position, rpy=rpy, random_seed=3)
        assert isinstance(answer, SolveResponse) and answer.reached
        pos, ori = oracle_errors(robot, answer.joints, position, rpy_to_matrix(rpy))
        assert pos <= 0.005 and ori <= 0.008
        fk = station.fk(answer.joints)
        assert np.allclose(fk["pose"]["position"], oracle_fk(robot, answer.joints)[:3, 3])
        batch = station.solve_batch([{"position": p, "rpy": r} for p, r in TABLE3[:2]])
        assert isinstance(batch, BatchResponse) and batch.reached == 2
        assert station.robot()["joints"][0]["name"] == robot.joints[0].name
        assert station.get("/robot.urdf") == robot_urdf(robot)
        with pytest.raises(StationError) as refused:
            station.solve([1, 2])
        assert refused.value.status == 422 and "position" in refused.value.detail


def test_teleop_messages_are_typed(server):
    with TeleopClient(server.url, "operator", TOKEN) as operator, \
            TeleopClient(server.url, "observer") as observer:
        assert isinstance(operator.first, Welcome) and operator.welcome.role == "operator"
        assert observer.welcome.role == "observer"
        seq = operator.send_sample()
        state = operator.wait_for(lambda m: isinstance(m, StateMessage) and m.seq == seq)
        assert state.operator == operator.welcome.client_id
        observer.send_sample()  # observers cannot drive: the states iterator raises the error
        with pytest.raises(TeleopError) as refused:
            for _ in observer.states():  # the states before the error, then the error
                pass
        assert refused.value.code == "read_only"
        operator.command("release")
        assert operator.wait_for(lambda m: isinstance(m, Welcome)).role == "observer"
    with TeleopClient(server.url, "operator", "wrong") as intruder:
        assert isinstance(intruder.first, ErrorMessage) and intruder.first.code == "bad_token"
        with pytest.raises(TeleopError):
            _ = intruder.welcome


def test_async_variants(server):
    async def run():
        async with AsyncStationClient(server.url) as station:
            answers = await asyncio.gather(*(station.solve(p, rpy=r) for p, r in TABLE3))
        async with await AsyncTeleopClient.connect(server.url, "observer") as watch:
            await watch.ping(5.0)
            pong = await watch.recv()
            while not isinstance(pong, Pong):  # states another test's driving broadcasts
                pong = await watch.recv()
            return answers, watch.first, pong

    answers, welcome, pong = asyncio.run(run())
    assert all(a.reached for a in answers)
    assert isinstance(welcome, Welcome) and pong.t == 5.0
