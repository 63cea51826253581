"""Recording (app/recording.py): a real operator session on a live station is one MCAP file
holding every sample, command, state, error, control change and e-stop, each message valid
against its channel's JSON schema; GET /recordings lists it; replaying it puts the scene's arm
where the recorded states say; a crash leaves a readable file; drops are counted; rotation."""

import io
import os
import shutil
import time

import httpx
import jsonschema
import numpy as np
import pytest
import viser
from live_server import TOKEN, live_server
from mcap.reader import make_reader
from oracle import oracle_fk
from teleop_client import Pad, operator_pad

from app.config import RecordingSettings
from app.foxglove_topics import ROBOT_DESCRIPTION
from app.recording import (
    CONTROL,
    ESTOP,
    SAMPLE,
    STATE,
    TOPICS,
    ControlEvent,
    Recorder,
    Replay,
    recordings,
    rotate,
    scan,
)
from app.teleop.session import SETTLED

pytestmark = pytest.mark.e2e


def eventually(predicate, timeout=15.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return predicate()


def messages(data: bytes):
    """(topic, schema, log time, decoded JSON) of every JSON message, read by mcap's own reader
    (the protobuf channels Foxglove draws in 3D: tests/test_foxglove.py)."""
    import json

    reader = make_reader(io.BytesIO(data))
    return [(channel.topic, json.loads(schema.data), message.log_time, json.loads(message.data))
            for schema, channel, message in reader.iter_messages(log_time_order=True)
            if channel.message_encoding == "json"]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """One operator session: drive, an e-stop, a reset, a refused second operator, a release."""
    state_dir = tmp_path_factory.mktemp("state")
    with live_server(state_dir=state_dir) as server:
        pad = operator_pad(server)
        pad.drive(20, axes=(0.5, 0.2, 0, 0))
        pad.sample(buttons=(1,))  # the pad's e-stop
        pad.sample()
        pad.command("reset")
        pad.recv_until(lambda m: m["type"] == "state" and not m["estop"])
        second = Pad(server)  # refused: control is held
        second.command("take", token=TOKEN)
        second.recv_until(lambda m: m["type"] == "error")
        second.close()
        pad.command("release")
        pad.recv_until(lambda m: m["type"] == "welcome")
        # the release is a controlled stop: the arm brakes on after the recording has ended
        assert eventually(lambda: np.allclose(server.state()["velocities"], 0.0, atol=SETTLED))
        final_joints = np.array(server.state()["joints"])
        client_id, sent = pad.first["client_id"], pad.seq
        assert eventually(lambda: [r for r in httpx.get(server.url + "/recordings").json()
                                   if r["complete"]])
        rows = httpx.get(server.url + "/recordings").json()
        data = httpx.get(server.url + f"/recordings/{rows[0]['id']}").content
        missing = httpx.get(server.url + "/recordings/..%2Fsafety-state").status_code
        pad.close()
    return {"rows": rows, "data": data, "client": client_id, "sent": sent,
            "joints": final_joints, "dir": state_dir / "recordings", "missing": missing}


def test_the_session_is_listed_and_downloadable(recorded):
    (row,) = recorded["rows"]
    assert row["operator"] == recorded["client"] and row["address"] == "127.0.0.1"
    assert row["estops"] == 1 and row["complete"] and row["end_reason"] == "release"
    assert row["size"] == len(recorded["data"]) and row["dropped"] == 0
    assert row["start"] < row["end"]
    assert (recorded["dir"] / f"{row['id']}.mcap").read_bytes() == recorded["data"]
    assert recorded["missing"] == 404


def test_every_message_matches_its_channel_schema_and_nothing_is_missing(recorded, robot):
    found = messages(recorded["data"])
    assert {topic for topic, *_ in found} <= set(TOPICS) | {ROBOT_DESCRIPTION}
    for _, schema, _, body in found:
        jsonschema.validate(body, schema)
    samples = [body for topic, _, _, body in found if topic == SAMPLE]
    assert [s["sample"]["seq"] for s in samples] == list(range(1, recorded["sent"] + 1))
    states = [body for topic, _, _, body in found if topic == STATE]
    # the last state recorded names where the arm comes to rest (it brakes on after a release)
    assert np.allclose(states[-1]["stop_joints"], recorded["joints"], atol=1e-5)
    control = [body for topic, _, _, body in found if topic == CONTROL]
    assert control[0] == ControlEvent(event="claim", client=recorded["client"],
                                      address="127.0.0.1").model_dump()
    assert [c["event"] for c in control] == ["claim", "refused", "refused", "release"]  # hello, take
    assert control[1]["other"] == recorded["client"]
    estops = [body for topic, _, _, body in found if topic == ESTOP]
    # A station starts latched: the operator's reset, the pad's e-stop, the reset.
    assert [e["event"] for e in estops] == ["reset", "latch", "reset"]
    assert estops[0]["reason"] == states[0]["estop_reason"]  # the reason it had
    pressed = [s for s in states if s["estop"]][-1]
    assert estops[1] == {"event": "latch", "reason": pressed["estop_reason"],
                         "operator": recorded["client"], "by": recorded["client"], "by_name": None}
    assert [e["by"] for e in estops] == [recorded["client"]] * 3  # the operator reset it twice
    assert TOKEN.encode() not in recorded["data"]  # the take's token is not recorded


def test_replay_puts_the_arm_where_the_recording_says(recorded, robot, tmp_path):
    path = tmp_path / "session.mcap"
    path.write_bytes(recorded["data"])
    recorded_states = [(t, body) for topic, _, t, body in messages(recorded["data"])
                       if topic == STATE]
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        player = Replay(robot, scan(path, states=True).states).player(server)
        t0 = recorded_states[0][0]
        for k in (0, len(recorded_states) // 2, len(recorded_states) - 1):
            at, state = recorded_states[k]
            player.seek((at - t0) / 1e9 + 1e-6)
            expected = oracle_fk(robot, state["joints"])
            assert np.allclose(player.scene.ee_frame.position, expected[:3, 3], atol=1e-9)
            # The error plots as they stood then: every state up to it, on the recording's clock.
            times, values = player.scene.plots["position"].data
            upto = recorded_states[:k + 1]
            assert np.allclose(values, [1000 * s["position_error"] for _, s in upto])
            assert np.allclose(times, [(t - t0) / 1e9 for t, _ in upto])
            # The trail ends at a target the arm was moving to by then.
            trail = list(player.scene._desired)
            moved = [s["target"]["position"] for _, s in upto if s["status"] in ("moving",
                     "joint_speed_limit", "workspace_limit", "singularity", "homing")]
            assert (not trail and not moved) or np.allclose(trail[-1], moved[-1], atol=3e-3)
        player.seek(0.0)
        player.speed.value = "0.5"
        player.advance(0.4)  # 0.2 s into the recording
        assert player.slider.value == pytest.approx(0.2)
        _, state = [(t, s) for t, s in recorded_states if t - t0 <= 0.2e9][-1]
        expected = oracle_fk(robot, state["joints"])
        assert np.allclose(player.scene.ee_frame.position, expected[:3, 3], atol=1e-9)
        player.playing.value = True
        player.advance(1e6)  # past the end: stops on the last state
        assert not player.playing.value
        assert player.slider.value == pytest.approx((recorded_states[-1][0] - t0) / 1e9)
    finally:
        server.stop()


def test_replay_slider_and_time_axis_read_on_the_recordings_clock(recorded, robot, tmp_path):
    """The slider ends on a 0.01 s step at or after the last state; at every position the error
    plots' time axis spans the states shown, in recording seconds (never a range round nothing)."""
    path = tmp_path / "session.mcap"
    path.write_bytes(recorded["data"])
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        player = Replay(robot, scan(path, states=True).states).player(server)
        end = float(player.times[-1])
        assert end <= player.slider.max < end + 0.01 + 1e-9
        assert round(player.slider.max, 2) == player.slider.max
        for t in np.linspace(0.0, player.slider.max, 7):
            player.seek(float(t))
            for plot in player.scene.plots.values():
                times, _ = plot.data
                low, high = plot.scales["x"]["range"]
                assert low == pytest.approx(times[0]) and high >= times[-1]
                assert high - low >= 1.0 and low >= 0.0 and times[-1] <= t + 1e-9
    finally:
        server.stop()


def _state_text(robot) -> str:
    from app.server.states import state_message
    from app.teleop.session import TeleopSession

    return state_message(TeleopSession(robot).state()).model_dump_json()


def test_a_crash_leaves_a_readable_file_up_to_the_last_chunk(robot, tmp_path):
    recorder = Recorder(tmp_path, robot, RecordingSettings())
    recorder.begin(ControlEvent(event="claim", client="client-1", address="127.0.0.1"), None)
    text = _state_text(robot)
    for _ in range(50):
        recorder.record(STATE, text)
    crashed = tmp_path / "crashed.bin"

    def copied_holds_all() -> bool:
        shutil.copyfile(next(tmp_path.glob("*.mcap")), crashed)  # the file as a crash leaves it
        return scan(crashed).counts.get(STATE) == 50

    try:
        assert eventually(copied_holds_all)
        found = scan(crashed)
        assert not found.complete and found.metadata["session"]["operator"] == "client-1"
    finally:
        recorder.close()
    (row,) = recordings(tmp_path)  # closed on shutdown: complete now
    assert row["complete"] and row["end_reason"] == "shutdown"


def test_an_overflowing_queue_drops_and_counts(robot, tmp_path):
    recorder = Recorder(tmp_path, robot, RecordingSettings(queue=100), start=False)
    recorder.begin(ControlEvent(event="claim", client="client-1"), None)
    text = _state_text(robot)
    for _ in range(150):
        recorder.record(STATE, text)
    recorder.start()
    recorder.close()
    (row,) = recordings(tmp_path)
    assert row["dropped"] == 51  # the queue's 100 places: the begin and 99 states
    assert scan(next(tmp_path.glob("*.mcap"))).counts[STATE] == 99


def test_rotation_deletes_the_oldest_first_and_keeps_the_newest(tmp_path):
    now = time.time()
    for i, (age_days, size) in enumerate([(100, 1), (5, 400_000), (4, 400_000), (3, 400_000),
                                          (2, 400_000), (200, 10)]):
        path = tmp_path / f"r{i}.mcap"
        path.write_bytes(b"x" * size)
        os.utime(path, (now - age_days * 86400, now - age_days * 86400))
    os.utime(tmp_path / "r5.mcap", None)  # the newest, however small
    deleted = rotate(tmp_path, RecordingSettings(max_bytes=1_300_000, max_age_days=90))
    assert sorted(p.name for p in deleted) == ["r0.mcap", "r1.mcap"]
    assert sorted(p.name for p in tmp_path.glob("*.mcap")) == ["r2.mcap", "r3.mcap", "r4.mcap",
                                                               "r5.mcap"]
    os.utime(tmp_path / "r5.mcap", (now - 400 * 86400,) * 2)  # now r4 is the newest
    deleted = rotate(tmp_path, RecordingSettings(max_age_days=1))
    assert sorted(p.name for p in deleted) == ["r2.mcap", "r3.mcap", "r5.mcap"]
    assert [p.name for p in tmp_path.glob("*.mcap")] == ["r4.mcap"]  # too old, but the newest


def test_a_session_names_its_operator_beside_the_id(robot, tmp_path):
    from app.teleop.safety import Change, ControlChanged

    recorder = Recorder(tmp_path, robot, RecordingSettings())
    names = {"client-4": "Ada"}
    recorder.control_changed(ControlChanged(Change.GRANTED, "client-4"), lambda _: "127.0.0.1",
                             None, names.get)
    recorder.close()
    path = next(tmp_path.glob("*.mcap"))
    session = scan(path).metadata["session"]
    assert (session["operator"], session["operator_name"]) == ("client-4", "Ada")
    claim = next(body for topic, _, _, body in messages(path.read_bytes()) if topic == CONTROL)
    assert (claim["event"], claim["client"], claim["name"]) == ("claim", "client-4", "Ada")
