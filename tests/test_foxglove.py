"""Recordings Foxglove draws in 3D (app/foxglove_topics.py, app/foxglove_layout.py), read back
with mcap's reader and each channel's own schema (protobuf, by mcap-protobuf-support): the tool
frame composed from /tf equals the oracle's FK of the recorded joints, every link's frame equals
yourdfpy's FK of the URDF; /target is each state's target; /cell is the cell file's obstacles;
/robot_description is the robot's URDF; the layout names what the recording holds."""

import io
import json
import xml.etree.ElementTree as ET

import httpx
import numpy as np
import pytest
import yourdfpy
from cli_runner import call_cli
from live_server import live_server
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from oracle import oracle_fk
from scipy.spatial.transform import Rotation
from teleop_client import operator_pad
from test_recording import _state_text, eventually
from test_urdf import OTHER

from app.cell.file import SHIPPED
from app.config import RecordingSettings
from app.foxglove_layout import layout
from app.recording import STATE, ControlEvent, Recorder
from app.robot import Robot
from app.urdf import BASE_LINK, TOOL_LINK, robot_urdf
from app.wire.teleop import PoseOut, StateMessage

TF, TARGET, CELL, ROBOT_DESCRIPTION = "/tf", "/target", "/cell", "/robot_description"
# Beside test_urdf's other arm (theta offsets, an upward prismatic joint): a flipped prismatic
# joint whose axis the row before has tilted (alpha), so it slides along no axis of the base.
TILTED = Robot.from_dict({"name": "tilted-arm", "home": [0.1, 0.2, 0.0], "joints": [
    {"name": "turn", "kind": "revolute", "theta": 0.4, "d": 0.3, "a": 0.1, "alpha": -1.2,
     "lower": -3.0, "upper": 3.0},
    {"name": "slide", "kind": "prismatic", "theta": 0.9, "d": 0.05, "a": 0.2, "alpha": 1.1,
     "lower": -0.5, "upper": 0.6, "flip": True},
    {"name": "end", "kind": "revolute", "theta": 1.3, "d": 0.1, "a": 0.05, "alpha": 0.0,
     "lower": -1.0, "upper": 1.0}]})


def read(data: bytes) -> dict[str, list[tuple[int, object]]]:
    """topic -> [(log time, message)], the protobuf channels decoded by their own schemas and
    the JSON ones parsed."""
    out: dict[str, list[tuple[int, object]]] = {}
    reader = make_reader(io.BytesIO(data), decoder_factories=[DecoderFactory()])
    for _, channel, message, decoded in reader.iter_decoded_messages(
            topics=[TF, TARGET, CELL], log_time_order=True):
        out.setdefault(channel.topic, []).append((message.log_time, decoded))
    for _, channel, message in make_reader(io.BytesIO(data)).iter_messages(log_time_order=True):
        if channel.message_encoding == "json":
            out.setdefault(channel.topic, []).append((message.log_time, json.loads(message.data)))
    return out


def schemas(data: bytes) -> dict[str, tuple[str, str]]:
    """topic -> (schema name, message encoding)."""
    summary = make_reader(io.BytesIO(data)).get_summary()
    return {c.topic: (summary.schemas[c.schema_id].name, c.message_encoding)
            for c in summary.channels.values()}


def matrix(translation, rotation) -> np.ndarray:
    """A protobuf Vector3 and Quaternion as a 4x4 pose (scipy's quaternion, x y z w)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat([rotation.x, rotation.y, rotation.z, rotation.w]).as_matrix()
    T[:3, 3] = [translation.x, translation.y, translation.z]
    return T


def frames_of(tf) -> dict[str, np.ndarray]:
    """Every frame's pose in `world`, composed from one FrameTransforms' parent -> child pairs."""
    parents = {t.child_frame_id: (t.parent_frame_id, matrix(t.translation, t.rotation))
               for t in tf.transforms}
    assert len(parents) == len(tf.transforms)  # each child once

    def pose(frame: str) -> np.ndarray:
        if frame == "world":
            return np.eye(4)
        parent, T = parents[frame]
        return pose(parent) @ T

    return {frame: pose(frame) for frame in parents}


def states(robot, rng, n: int) -> list[StateMessage]:
    """Recorded-state texts at random joints, targets with and without an orientation."""
    base = StateMessage.model_validate_json(_state_text(robot))
    out = []
    for k, q in enumerate(robot.random_joints(rng, n)):
        position = rng.uniform(-2, 2, 3).tolist()
        quaternion = None if k % 2 else Rotation.random(random_state=k).as_quat()[[3, 0, 1, 2]]
        target = PoseOut(position=position,
                         quaternion=None if quaternion is None else quaternion.tolist())
        out.append(base.model_copy(update={"joints": q.tolist(), "target": target}))
    return out


def record(robot, tmp_path, sent: list[StateMessage], cell=None) -> bytes:
    recorder = Recorder(tmp_path, robot, RecordingSettings(), cell=cell)
    recorder.begin(ControlEvent(event="claim", client="client-1", address="127.0.0.1"), None)
    for state in sent:
        recorder.record(STATE, state.model_dump_json())
    recorder.close()
    assert recorder.failure is None
    return next(tmp_path.glob("*.mcap")).read_bytes()


@pytest.fixture(scope="module")
def session(robot, tmp_path_factory):
    """A short session recorded with the vessel cell: 40 states at random joints."""
    from app.cell import load_cell

    sent = states(robot, np.random.default_rng(20), 40)
    data = record(robot, tmp_path_factory.mktemp("rec"), sent, load_cell("vessel"))
    return sent, data, read(data)


def test_the_tool_frame_from_tf_is_fk_of_the_recorded_joints(robot, session):
    sent, _, found = session
    recorded = found[STATE]
    assert len(found[TF]) == len(recorded) == len(sent)
    for (at, state), (tf_at, tf) in zip(recorded, found[TF], strict=True):
        assert tf_at == at and all(t.timestamp.ToNanoseconds() == at for t in tf.transforms)
        frames = frames_of(tf)
        assert np.allclose(frames[TOOL_LINK], oracle_fk(robot, state["joints"]), atol=1e-9)
        assert np.allclose(frames[BASE_LINK], np.eye(4))


def test_every_link_of_tf_is_the_urdfs_at_the_recorded_joints(robot, session):
    """Foxglove's URDF layer and /tf agree: the same parent -> child pairs as the URDF's joints,
    every link where yourdfpy's FK of the URDF puts it."""
    links_agree_with_the_urdf(robot, session[2])


@pytest.mark.parametrize("arm", [OTHER, TILTED], ids=lambda r: r.name)
def test_tf_of_arms_with_offsets_and_a_prismatic_joint_mid_chain(arm, tmp_path):
    found = read(record(arm, tmp_path, states(arm, np.random.default_rng(5), 12)))
    for (_, state), (_, tf) in zip(found[STATE], found[TF], strict=True):
        assert np.allclose(frames_of(tf)[TOOL_LINK], oracle_fk(arm, state["joints"]), atol=1e-9)
    links_agree_with_the_urdf(arm, found)


def links_agree_with_the_urdf(robot, found) -> None:
    root = ET.fromstring(robot_urdf(robot))
    pairs = {(j.find("parent").get("link"), j.find("child").get("link"))
             for j in root.iter("joint")}
    urdf = yourdfpy.URDF.load(io.StringIO(robot_urdf(robot)))
    for (_, state), (_, tf) in zip(found[STATE][::3], found[TF][::3], strict=True):
        first = tf.transforms[0]
        assert (first.parent_frame_id, first.child_frame_id) == ("world", BASE_LINK)
        assert {(t.parent_frame_id, t.child_frame_id) for t in tf.transforms[1:]} == pairs
        urdf.update_cfg(np.array(state["joints"]))
        for link, pose in frames_of(tf).items():
            assert np.allclose(pose, urdf.get_transform(link, BASE_LINK), atol=1e-9), link


def test_the_target_is_each_states_target(session):
    sent, _, found = session
    assert len(found[TARGET]) == len(sent)
    for state, (_, update) in zip(sent, found[TARGET], strict=True):
        (entity,) = update.entities
        assert entity.frame_id == "world" and entity.id == "target"
        (sphere,) = entity.spheres
        p = sphere.pose.position
        assert np.allclose([p.x, p.y, p.z], state.target.position)
        if state.target.quaternion is None:
            assert not entity.arrows
            continue
        w, x, y, z = state.target.quaternion
        R = Rotation.from_quat([x, y, z, w]).as_matrix()
        for axis, arrow in enumerate(entity.arrows):  # an arrow points along its own +x
            o = arrow.pose.orientation
            along = Rotation.from_quat([o.x, o.y, o.z, o.w]).apply([1.0, 0.0, 0.0])
            assert np.allclose(along, R[:, axis], atol=1e-9)
        assert len(entity.arrows) == 3


def test_the_cells_obstacles_are_the_cell_files_once_at_the_start(session):
    """Read against the cell file itself (JSON), not the parsed cell."""
    _, _, found = session
    (at, update), = found[CELL]
    assert at == min(t for messages in found.values() for t, _ in messages)
    obstacles = json.loads((SHIPPED / "vessel.json").read_text())["obstacles"]
    assert [e.id for e in update.entities] == [o["name"] for o in obstacles]
    for o, e in zip(obstacles, update.entities, strict=True):
        assert e.frame_id == "world" and e.frame_locked
        assert e.lifetime.ToNanoseconds() == 0  # shown whatever the time cursor
        shapes = {kind: list(getattr(e, kind)) for kind in ("cubes", "spheres", "cylinders")}
        kind = {"box": "cubes", "plane": "cubes", "sphere": "spheres",
                "cylinder": "cylinders"}[o["kind"]]
        assert [len(v) for k, v in shapes.items() if k != kind] == [0, 0] and len(shapes[kind]) == 1
        (shape,) = shapes[kind]
        pose = matrix(shape.pose.position, shape.pose.orientation)
        size = np.array([shape.size.x, shape.size.y, shape.size.z])
        if o["kind"] == "plane":  # a large thin cube, its top face on the plane, normal up
            normal = np.array(o["normal"]) / np.linalg.norm(o["normal"])
            assert np.allclose(pose[:3, 2], normal)
            top = pose[:3, 3] + pose[:3, 2] * size[2] / 2
            assert abs(normal @ (np.array(o["point"]) - top)) < 1e-12
            assert size[2] <= 0.02 and size[0] == size[1] >= 20
            continue
        assert np.allclose(pose[:3, 3], o["center"])
        rotation = Rotation.from_euler("XYZ", o.get("rpy", [0, 0, 0])).as_matrix()
        if o["kind"] == "box":
            assert np.allclose(size, o["size"]) and np.allclose(pose[:3, :3], rotation)
        elif o["kind"] == "sphere":
            assert np.allclose(size, 2 * o["radius"])
        else:  # a cylinder stands along its local z
            assert np.allclose(size, [2 * o["radius"], 2 * o["radius"], o["length"]])
            assert np.allclose(pose[:3, 2], rotation[:, 2])
            assert shape.bottom_scale == shape.top_scale == 1.0


def test_the_urdf_channel_is_the_robots_urdf(robot, session):
    _, data, found = session
    (at, message), = found[ROBOT_DESCRIPTION]
    assert at == min(t for messages in found.values() for t, _ in messages)  # once, at the start
    assert schemas(data)[ROBOT_DESCRIPTION] == ("std_msgs/String", "json")
    urdf = yourdfpy.URDF.load(io.StringIO(message["data"]))
    assert urdf.actuated_joint_names == [j.name for j in robot.joints]
    assert message["data"] == robot_urdf(robot)
    assert schemas(data)[TF] == ("foxglove.FrameTransforms", "protobuf")
    assert schemas(data)[TARGET] == schemas(data)[CELL] == ("foxglove.SceneUpdate", "protobuf")


def test_without_a_cell_there_is_no_cell_channel(robot, tmp_path):
    data = record(robot, tmp_path, states(robot, np.random.default_rng(3), 2))
    assert CELL not in schemas(data) and {TF, TARGET, ROBOT_DESCRIPTION} <= set(schemas(data))


def test_a_state_the_arm_cannot_have_stops_recording_and_says_why(robot, tmp_path):
    """A failing write behaves as any other: recording stops for good, with the reason."""
    bad = states(robot, np.random.default_rng(4), 1)[0].model_copy(update={"joints": [0.0]})
    recorder = Recorder(tmp_path, robot, RecordingSettings())
    recorder.begin(ControlEvent(event="claim", client="client-1"), None)
    recorder.record(STATE, bad.model_dump_json())
    recorder.close()
    assert recorder.failure is not None and "1 joints" in recorder.failure


def panel_topics(found_layout: dict) -> set[str]:
    """Every topic the layout's panels name (message paths cut at their first field)."""
    configs = found_layout["configById"]
    named = set(configs["3D!recording"]["topics"])
    for config in configs.values():
        for path in config.get("paths", []):
            named.add(path["value"].split(".")[0])
        if "topicPath" in config:
            named.add(config["topicPath"])
    return named


def mosaic_leaves(node) -> list[str]:
    return [node] if isinstance(node, str) else \
        mosaic_leaves(node["first"]) + mosaic_leaves(node["second"])


def test_the_layout_parses_and_names_topics_of_the_recording(robot, session, tmp_path):
    _, data, found = session
    out = call_cli("foxglove-layout", "--cell", "vessel", "--out", str(tmp_path / "layout.json"))
    assert out.returncode == 0, out.stderr
    generated = json.loads((tmp_path / "layout.json").read_text())
    assert sorted(mosaic_leaves(generated["layout"])) == sorted(generated["configById"])
    assert {leaf.split("!")[0] for leaf in mosaic_leaves(generated["layout"])} == \
        {"3D", "Plot", "StateTransitions", "RawMessages"}
    assert panel_topics(generated) <= set(schemas(data))
    assert {TARGET, CELL, ROBOT_DESCRIPTION} <= panel_topics(generated)
    three_d = generated["configById"]["3D!recording"]
    assert three_d["followTf"] == three_d["fixedFrame"] == found[TF][0][1].transforms[0].parent_frame_id
    velocities = [p["value"] for p in generated["configById"]["Plot!velocities"]["paths"]]
    assert velocities == [f"{STATE}.velocities[{i}]" for i in range(robot.dof)]
    without = json.loads(call_cli("foxglove-layout").stdout)
    assert CELL not in without["configById"]["3D!recording"]["topics"]
    assert call_cli("foxglove-layout", "--cell", "no-such-cell").returncode == 2


def test_a_station_records_what_foxglove_draws_and_serves_its_layout(robot, tmp_path):
    """End to end: a station with a cell records a driven session; the download holds /tf at
    every state (the tool frame at the recorded joints) and /cell; the station's layout is the
    generated one for its robot and cell, for who may read the recordings."""
    from app.cell import load_cell

    watch = {"Authorization": "Bearer watch"}
    with live_server(state_dir=tmp_path, cell="vessel", observer_token="watch") as server:
        pad = operator_pad(server)
        pad.drive(15, axes=(0.4, 0.3, 0, 0))
        pad.command("release")
        pad.recv_until(lambda m: m["type"] == "welcome")
        assert eventually(lambda: [r for r in httpx.get(server.url + "/recordings",
                                                        headers=watch).json() if r["complete"]])
        (row,) = httpx.get(server.url + "/recordings", headers=watch).json()
        data = httpx.get(server.url + f"/recordings/{row['id']}", headers=watch).content
        served = httpx.get(server.url + "/recordings/layout.json", headers=watch)
        anonymous = httpx.get(server.url + "/recordings/layout.json")
        pad.close()
    assert anonymous.status_code == 401
    found = read(data)
    assert len(found[TF]) == len(found[STATE]) > 15 and len(found[CELL]) == 1
    moved = {tuple(np.round(s["joints"], 6)) for _, s in found[STATE]}
    assert len(moved) > 2
    for (_, state), (_, tf) in zip(found[STATE], found[TF], strict=True):
        assert np.allclose(frames_of(tf)[TOOL_LINK], oracle_fk(robot, state["joints"]),
                           atol=1e-9)
    assert served.status_code == 200
    assert served.json() == json.loads(json.dumps(layout(robot, load_cell("vessel"))))
    assert panel_topics(served.json()) <= set(schemas(data))


def test_the_recording_bench_runs_and_reports(tmp_path):
    """`python -m app bench recording --quick` writes its report (its figures are not timed
    here: that is the bench's job on a quiet machine)."""
    out = call_cli("bench", "recording", "--quick", "--out", str(tmp_path))
    assert out.returncode == 0, out.stderr
    figures = json.loads((tmp_path / "recording.json").read_text())
    assert figures["states"] == 300 and figures["json_us"] > 0
    assert figures["with_foxglove_us"] > 0 and figures["foxglove_bytes"] > 0
    assert "with /tf and /target" in (tmp_path / "recording.md").read_text()
