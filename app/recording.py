"""The audit trail: every operator session recorded as one MCAP file, and its replay.

A session runs from a claim (hello as operator, or take) to its release, disconnect,
displacement or the station's shutdown; its file `<state_dir>/recordings/<id>.mcap` holds, as
JSON channels whose schemas are the protocol's own models (`app.wire.teleop`):

  /teleop/sample   every gamepad sample the operator sent      {client, sample: Gamepad}
  /teleop/command  every command, from anyone (tokens removed)  {client, address, command}
  /teleop/state    every state the station published           StateMessage
  /teleop/error    every error a client was sent               {client, error: ErrorMessage}
  /teleop/control  claim, take, refused, displace, release, disconnect, shutdown, with the
                   client ids and addresses                    ControlEvent
  /teleop/estop    each e-stop latch (with its reason) and reset  EstopEvent
plus the metadata `session` (operator, address, start, robot) at the start, `session_end`
(end, why, e-stops, records dropped) at the end, and the robot's URDF and JSON as attachments.
Beside them, what Foxglove draws in 3D (app/foxglove_topics.py): /tf and /target from every
state, the URDF on /robot_description and the cell on /cell at the start.

Never in the control loop's way: producers (the control thread, the event loop) only append to a
bounded in-memory queue; a writer thread serialises and writes. If the queue is full a record is
dropped and counted (`session_end.dropped`). The writer is mcap's chunked one, flushed at least
every FLUSH_PERIOD s, so a crash leaves a readable file up to its last chunk (`scan` reads it).
Disk use is bounded: before each session and after it, files older than `max_age_days` are
deleted, then the oldest until all take at most `max_bytes` (never the open one).
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import re
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from functools import lru_cache
from pathlib import Path
from typing import Literal

import numpy as np
from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Message, Metadata
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer
from pydantic import BaseModel
from pydantic_core import from_json

from app import foxglove_topics as fox
from app.cell import Cell, Plane
from app.config import RecordingSettings
from app.errors import DpsoError
from app.robot import Robot
from app.teleop.faults import describe
from app.teleop.safety import Change, ControlChanged
from app.urdf import robot_urdf
from app.wire.teleop import Command, ErrorMessage, Gamepad, StateMessage

FLUSH_PERIOD = 1.0  # s: the most a crash loses
CHUNK_SIZE = 256 << 10
RECORDING_ID = re.compile(r"^[A-Za-z0-9_.-]{1,120}$")
log = logging.getLogger(__name__)


class RecordingError(DpsoError):
    """A recording that cannot be replayed."""


class SampleRecord(BaseModel):
    client: str
    sample: Gamepad


class CommandRecord(BaseModel):
    client: str
    address: str
    command: Command


class ErrorRecord(BaseModel):
    client: str
    error: ErrorMessage


class ControlEvent(BaseModel):
    """Who held control, and how it changed hands."""

    event: Literal["claim", "take", "refused", "displace", "release", "disconnect", "shutdown"]
    client: str
    address: str | None = None
    other: str | None = None  # claim refused: the holder; displace: the stale holder displaced
    other_address: str | None = None
    name: str | None = None  # claim, take: the display name the client gave, if any


class EstopEvent(BaseModel):
    event: Literal["latch", "reset"]
    reason: str | None  # why it latched (for a reset: the reason it had)
    operator: str | None
    by: str | None = None  # the client that latched or reset it (None: the station itself)
    by_name: str | None = None  # its display name, if it gave one


TOPICS: dict[str, type[BaseModel]] = {
    "/teleop/sample": SampleRecord, "/teleop/command": CommandRecord,
    "/teleop/state": StateMessage, "/teleop/error": ErrorRecord,
    "/teleop/control": ControlEvent, "/teleop/estop": EstopEvent}
SAMPLE, COMMAND, STATE, ERROR, CONTROL, ESTOP = TOPICS


@dataclass(frozen=True)
class _Begin:
    event: ControlEvent  # claim or take (with whom it displaced)
    estop: str | None  # the e-stop's reason if it is latched as the session begins
    at: int  # ns since the epoch


@dataclass(frozen=True)
class _End:
    reason: str
    at: int


@dataclass(frozen=True)
class _Record:
    topic: str
    payload: BaseModel | str
    at: int


def _now() -> int:
    return time.time_ns()


def _iso(ns: int) -> str:
    return datetime.fromtimestamp(ns / 1e9, UTC).isoformat(timespec="milliseconds")


class Recorder:
    """One MCAP file per operator session in `directory`, written by its own thread."""

    def __init__(self, directory: Path, robot: Robot, settings: RecordingSettings,
                 start: bool = True, cell: Cell | None = None) -> None:
        self.directory, self.robot, self.settings = directory, robot, settings
        self._scene = _FoxgloveScene(robot, cell)
        self._items: deque[_Begin | _End | _Record] = deque()
        self._cond = threading.Condition()
        self._active = False  # a session is open (as the producers see it)
        self._closed = False
        self.dropped = 0  # records dropped since the session began
        self.failure: str | None = None  # why recording stopped for good (a write failed)
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._file: _File | None = None
        directory.mkdir(parents=True, exist_ok=True)
        if start:
            self._thread.start()

    def start(self) -> None:
        self._thread.start()

    # ----- producers (any thread; none of these waits for the disk) -----------------------------
    def begin(self, event: ControlEvent, estop: str | None) -> None:
        """A new operator session, from its claim or take (ends the open one, if any)."""
        self._put(_Begin(event, estop, _now()))

    def end(self, event: ControlEvent) -> None:
        """The session ends with this control event (release, disconnect, displace, ...)."""
        self.record(CONTROL, event)
        self._put(_End(event.event, _now()))

    def control_changed(self, event: ControlChanged, address: Callable[[str], str | None],
                        estop: str | None,
                        name: Callable[[str], str | None] = lambda _: None) -> None:
        """Safety's change of hands (R6): a grant begins a session (a displaced holder's ends
        first), a release or a disconnect ends it, a refused claim is noted. `address`: where a
        client connected from; `estop`: the latch's reason now; `name`: a client's display name."""
        change, client, other = event.change, event.client, event.other
        if change is Change.REFUSED:
            self.record(CONTROL, ControlEvent(event="refused", client=client,
                                              address=address(client), other=other))
        elif change in (Change.RELEASED, Change.DISCONNECTED):
            self.end(ControlEvent(event="release" if change is Change.RELEASED else "disconnect",
                                  client=client, address=address(client)))
        else:
            if other is not None:
                self.end(ControlEvent(event="displace", client=other, address=address(other),
                                      other=client, other_address=address(client)))
            self.begin(ControlEvent(event="take" if event.take else "claim", client=client,
                                    address=address(client), other=other,
                                    other_address=None if other is None else address(other),
                                    name=name(client)),
                       estop)

    def record(self, topic: str, payload: BaseModel | str) -> None:
        """A record for the open session (a model, or its JSON text); none open: ignored."""
        if self._active:
            self._put(_Record(topic, payload, _now()))

    def _put(self, item: _Begin | _End | _Record) -> None:
        with self._cond:
            if self._closed or self.failure is not None:
                return
            if isinstance(item, _Record):
                if not self._active:
                    return
                if len(self._items) >= self.settings.queue:
                    self.dropped += 1
                    return
            else:
                self._active = isinstance(item, _Begin)
            self._items.append(item)
            self._cond.notify()

    def close(self) -> None:
        """End the open session ("shutdown") and stop the writer once it has written all."""
        if self._active:
            self._put(_End("shutdown", _now()))
        with self._cond:
            self._closed = True
            self._cond.notify()
        if self._thread.is_alive():
            self._thread.join(timeout=10)

    # ----- the writer thread ---------------------------------------------------------------------
    def _run(self) -> None:
        while True:
            with self._cond:
                if not self._items and not self._closed:
                    self._cond.wait(FLUSH_PERIOD)
                items = list(self._items)
                self._items.clear()
                closed = self._closed
            try:
                for item in items:
                    self._write(item)
                if self._file is not None:
                    self._file.flush_if_due()
            except Exception as exc:  # not safety (R12): recording stops, the arm goes on
                self._stop(exc)
            if closed and not items:
                return

    def _write(self, item: _Begin | _End | _Record) -> None:
        if isinstance(item, _Record):
            if self._file is not None:
                self._file.add(item)
            return
        if self._file is not None:
            with self._cond:
                dropped, self.dropped = self.dropped, 0
            self._file.finish(item.reason if isinstance(item, _End) else "ended by a new "
                              f"session of {item.event.client}", item.at, dropped)
            self._file = None
        rotate(self.directory, self.settings)
        if isinstance(item, _Begin):
            self._file = _File.open(self.directory, self.robot, item, self._scene)

    def _stop(self, exc: Exception) -> None:
        """Stop recording for good after a failed write, and say so once (log and `failure`)."""
        log.error("recording failed: recording stopped", exc_info=exc)
        with self._cond:
            self.failure = f"recording stopped: {describe(exc)}"
            self._items.clear()
            self._active = False
        file, self._file = self._file, None
        if file is not None:
            with contextlib.suppress(Exception):  # what is on disk stays readable (chunked)
                file.abandon()

    @property
    def current(self) -> str | None:
        """The id of the file being written, if any."""
        file = self._file
        return None if file is None else file.path.stem


class _FoxgloveScene:
    """What the writer thread derives for Foxglove's 3D panel (app/foxglove_topics.py), made
    once per recorder: the arm's /tf, the URDF, the cell."""

    def __init__(self, robot: Robot, cell: Cell | None) -> None:
        self.frames = fox.ArmFrames(robot)
        self.urdf = robot_urdf(robot)
        self.cell = cell
        # a plane's square spans the arm's reach (a bound: every link's length and offset, a
        # slide's longest stroke) and every obstacle, 1 m beyond
        arm = sum(abs(j.a) + max(abs(j.d), abs(j.lower), abs(j.upper)) if j.kind == "prismatic"
                  else abs(j.a) + abs(j.d) for j in robot.joints)
        reach = max([arm] + [
            float(np.linalg.norm(o.point if isinstance(o, Plane) else o.center))
            for o in (cell.obstacles if cell is not None else ())])
        self.plane_size = 2 * reach + 2
        self.schemas = fox.schemas()


class _File:
    """One open recording."""

    def __init__(self, path: Path, stream, writer: Writer, channels: dict[str, int],
                 scene: _FoxgloveScene) -> None:
        self.path, self._stream, self.writer, self.channels = path, stream, writer, channels
        self.scene = scene
        self.sequence = 0
        self.estops = 0
        self.flushed_at = time.monotonic()

    @classmethod
    def open(cls, directory: Path, robot: Robot, begin: _Begin, scene: _FoxgloveScene) -> _File:
        stamp = datetime.fromtimestamp(begin.at / 1e9, UTC).strftime("%Y%m%dT%H%M%S.%fZ")
        event = begin.event
        path = directory / f"{stamp}-{event.client}.mcap"
        stream = path.open("wb")
        writer = Writer(stream, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
        writer.start(profile="", library="dpso-teleop")
        channels = {}
        for topic, model in TOPICS.items():
            schema = writer.register_schema(name=model.__name__, encoding="jsonschema",
                                            data=json.dumps(model.model_json_schema()).encode())
            channels[topic] = writer.register_channel(topic=topic, message_encoding="json",
                                                      schema_id=schema)
        registered: dict[str, int] = {}
        for topic, (name, encoding, data) in scene.schemas.items():
            if topic == fox.CELL and scene.cell is None:
                continue
            if name not in registered:
                registered[name] = writer.register_schema(name=name, encoding=encoding, data=data)
            channels[topic] = writer.register_channel(
                topic=topic, message_encoding=fox.message_encoding(topic),
                schema_id=registered[name])
        writer.add_metadata("session", {"operator": event.client, "operator_name": event.name or "",
                                        "address": event.address or "",
                                        "how": event.event, "start": _iso(begin.at),
                                        "start_ns": str(begin.at), "robot": robot.name,
                                        "estop_at_start": begin.estop or ""})
        writer.add_attachment(begin.at, begin.at, "robot.urdf", "application/xml",
                              scene.urdf.encode())
        writer.add_attachment(begin.at, begin.at, "robot.json", "application/json",
                              json.dumps(robot.as_dict()).encode())
        file = cls(path, stream, writer, channels, scene)
        file.add(_Record(CONTROL, event, begin.at))
        file._write(fox.ROBOT_DESCRIPTION, fox.robot_description(scene.urdf), begin.at)
        if scene.cell is not None:
            file._write(fox.CELL, fox.cell_update(scene.cell, begin.at, scene.plane_size),
                        begin.at)
        return file

    def add(self, record: _Record) -> None:
        payload = record.payload
        data = payload if isinstance(payload, str) else payload.model_dump_json()
        if record.topic == ESTOP and isinstance(payload, EstopEvent) and payload.event == "latch":
            self.estops += 1
        self._write(record.topic, data.encode(), record.at)
        if record.topic == STATE:  # what Foxglove's 3D panel draws of it
            state = from_json(data)  # pydantic's parser: ~4x json's on a state's floats
            self._write(fox.TF, self.scene.frames.transforms(state["joints"], record.at),
                        record.at)
            self._write(fox.TARGET, fox.target_update(state["target"], record.at), record.at)

    def _write(self, topic: str, data: bytes, at: int) -> None:
        self.sequence += 1
        self.writer.add_message(self.channels[topic], log_time=at, data=data, publish_time=at,
                                sequence=self.sequence)

    def flush_if_due(self) -> None:
        if time.monotonic() - self.flushed_at >= FLUSH_PERIOD:
            self.writer.flush()
            self.flushed_at = time.monotonic()

    def finish(self, reason: str, at: int, dropped: int) -> None:
        self.writer.add_metadata("session_end", {"end": _iso(at), "end_ns": str(at),
                                                 "reason": reason, "estops": str(self.estops),
                                                 "dropped": str(dropped)})
        self.writer.finish()
        self._stream.close()

    def abandon(self) -> None:
        """Close the file without its summary after a failed write (a reader recovers the
        chunks before the failure)."""
        self._stream.close()


# ----- reading ----------------------------------------------------------------------------------
@dataclass
class Scan:
    """What a recording holds, read in one pass (a crashed file: up to its last whole chunk)."""

    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    states: list[tuple[int, StateMessage]] = field(default_factory=list)  # (log time ns, state)
    counts: dict[str, int] = field(default_factory=dict)
    first: int | None = None
    last: int | None = None
    estops: int = 0
    complete: bool = True  # False: the file ends before mcap's footer (a crash, or still open)


def scan(path: Path, states: bool = False) -> Scan:
    """Read a recording's metadata, message counts and times (and its states, if asked)."""
    out = Scan()
    topics: dict[int, str] = {}
    with path.open("rb") as stream:
        try:
            for record in StreamReader(stream).records:
                if isinstance(record, Metadata):
                    out.metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Message):
                    topic = topics.get(record.channel_id, "")
                    out.counts[topic] = out.counts.get(topic, 0) + 1
                    out.first = record.log_time if out.first is None else min(out.first, record.log_time)
                    out.last = record.log_time if out.last is None else max(out.last, record.log_time)
                    if topic == ESTOP and json.loads(record.data).get("event") == "latch":
                        out.estops += 1
                    elif states and topic == STATE:
                        out.states.append((record.log_time,
                                           StateMessage.model_validate_json(record.data)))
                elif isinstance(record, Channel):
                    topics[record.id] = record.topic
        except (McapError, EOFError, ValueError, OSError):
            out.complete = False
    if "session_end" not in out.metadata:
        out.complete = False
    return out


@lru_cache(maxsize=256)
def _summary(path: Path, size: int, mtime_ns: int) -> dict:
    """GET /recordings' row for one file (cached while the file does not change)."""
    found = scan(path)
    session, end = found.metadata.get("session", {}), found.metadata.get("session_end", {})
    return {"id": path.stem, "start": session.get("start"),
            "end": end.get("end") or (None if found.last is None else _iso(found.last)),
            "operator": session.get("operator"), "address": session.get("address"),
            "estops": found.estops, "size": size, "complete": found.complete,
            "end_reason": end.get("reason"), "dropped": int(end.get("dropped", 0))}


def recordings(directory: Path | None) -> list[dict]:
    """Every recording in `directory`, newest first."""
    if directory is None or not directory.is_dir():
        return []
    rows = []
    for path in directory.glob("*.mcap"):
        with contextlib.suppress(FileNotFoundError):  # rotated away meanwhile
            stat = path.stat()
            rows.append(_summary(path, stat.st_size, stat.st_mtime_ns))
    return sorted(rows, key=lambda row: row["id"], reverse=True)


def recording_path(directory: Path | None, recording_id: str) -> Path | None:
    """The file of a recording id, or None (never a path outside `directory`)."""
    if directory is None or not RECORDING_ID.match(recording_id):
        return None
    path = directory / f"{recording_id}.mcap"
    return path if path.is_file() else None


def rotate(directory: Path, settings: RecordingSettings) -> list[Path]:
    """Delete recordings older than max_age_days, then the oldest until the rest fit in
    max_bytes; the newest is always kept (the session just ended, however large). Returns what
    was deleted. Runs on the writer thread between sessions, so no file is open."""
    files = []
    for path in directory.glob("*.mcap"):
        with contextlib.suppress(FileNotFoundError):
            stat = path.stat()
            files.append((stat.st_mtime, stat.st_size, path))
    files.sort()
    too_old = time.time() - settings.max_age_days * 86400
    total = sum(size for _, size, _ in files)
    deleted = []
    for mtime, size, path in files[:-1]:
        if mtime >= too_old and total <= settings.max_bytes:
            continue
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
        total -= size
        deleted.append(path)
    return deleted


# ----- replay -------------------------------------------------------------------------------------
SPEEDS = ("0.25", "0.5", "1", "2", "4")
PLAY_PERIOD = 1 / 30  # s between replayed frames


class Replay:
    """A recording's states, played to viser's viewers: each viewer gets a `Player` of its own
    (its arm, plots and timeline on its own stage), so one viewer's play, pause or seek never
    moves another's."""

    def __init__(self, robot: Robot, states: list[tuple[int, StateMessage]]) -> None:
        from app.scene import trail_of

        if not states:
            raise RecordingError("the recording has no states to replay")
        self.robot = robot
        self.times = (np.array([t for t, _ in states], dtype=np.int64) - states[0][0]) / 1e9
        self.states = [s for _, s in states]
        self.errors = np.array([(t, 1000 * s.position_error, 1000 * s.orientation_error)
                                for t, s in zip(self.times, self.states, strict=True)])
        self.trail, self.trail_index = trail_of(self.states)
        self.players: dict[int, Player] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._play, name="replay", daemon=True)

    def player(self, stage) -> Player:
        """A player drawing into `stage`: a viser server (everyone's scene) or one viewer's."""
        return Player(self, stage)

    def serve(self, server) -> None:
        """Give every viewer of `server` a player of its own while it stays."""
        from app.scene_stage import ViewerStage

        server.on_client_connect(lambda client: self.players.__setitem__(
            client.client_id, self.player(ViewerStage(client))))
        server.on_client_disconnect(lambda client: self.players.pop(client.client_id, None))

    def start(self) -> None:
        self._thread.start()

    def _play(self) -> None:
        while not self._stop.wait(PLAY_PERIOD):
            for player in list(self.players.values()):
                if player.playing.value:
                    player.advance(PLAY_PERIOD)

    def stop(self) -> None:
        self._stop.set()


class Player:
    """One replay's timeline in viser's GUI panel (slider, play / pause, speed) and the arm
    scene it drives."""

    def __init__(self, replay: Replay, stage) -> None:
        from app.scene import ArmScene
        from app.teleop.workspace import Workspace

        ws = Workspace.of(replay.robot)
        self.replay, self.times = replay, replay.times
        self.scene = ArmScene(stage, replay.robot, ws.radius, (ws.z_min, ws.z_max))
        gui = stage.gui
        gui.main_panel.expand()
        # The slider's end, its label too, on its 0.01 s steps (never "77.380751").
        duration = max(math.ceil(float(self.times[-1]) * 100) / 100, 0.01)
        # Above the scene's own panel (its status, views and plots): negative orders come first.
        self.slider = gui.add_slider("time (s)", min=0.0, max=duration, step=0.01,
                                     initial_value=0.0, order=-3)
        self.playing = gui.add_checkbox("play", initial_value=False, order=-2)
        self.speed = gui.add_dropdown("speed", SPEEDS, initial_value="1", order=-1)
        self._showing = threading.Lock()  # a typed time and the player draw one instant at a time
        self.slider.on_update(lambda _: self.seek(float(self.slider.value)))
        self.seek(0.0)

    def seek(self, t: float) -> None:
        """Show the arm, the target, the status, the error plots and the trails as they were
        `t` s into the recording."""
        r = self.replay
        index = max(int(np.searchsorted(self.times, t, side="right")) - 1, 0)
        shown = int(np.searchsorted(r.trail_index, index, side="right"))
        with self._showing:
            self.scene.show_history(r.errors[:index + 1], r.trail[:shown, 0], r.trail[:shown, 1],
                                    r.states[index])

    def advance(self, dt: float) -> None:
        """Play `dt` s of wall time at the chosen speed (stops at the end)."""
        t = float(self.slider.value) + dt * float(self.speed.value)
        if t >= self.times[-1]:
            t, self.playing.value = float(self.times[-1]), False
        self.slider.value = t  # a value set here does not call on_update (only a viewer's does)
        self.seek(t)


def replay(path: str | Path, host: str, port: int, robot: Robot | None = None) -> int:
    """`python -m app replay FILE`: serve the recording's scene until Ctrl-C."""
    import viser

    found = scan(Path(path), states=True)
    robot = robot or _recorded_robot(Path(path))
    server = viser.ViserServer(host=host, port=port, label="DPSO replay", verbose=False)
    player = Replay(robot, found.states)
    player.serve(server)
    player.start()
    session = found.metadata.get("session", {})
    name = session.get("operator_name")
    operator = f"{name} ({session.get('operator')})" if name else session.get("operator")
    print(f"replaying {path}: operator {operator}, {len(found.states)} states, "
          f"{player.times[-1]:.1f} s{'' if found.complete else ' (file incomplete)'} on "
          f"http://{host}:{server.get_port()}/", flush=True)
    try:
        while True:
            time.sleep(1)
    finally:
        player.stop()
        server.stop()


def _recorded_robot(path: Path) -> Robot:
    """The robot attached to the recording (robot.json)."""
    with path.open("rb") as stream, contextlib.suppress(McapError, EOFError, ValueError):
        for record in StreamReader(stream).records:
            if isinstance(record, Attachment) and record.name == "robot.json":
                return Robot.from_dict(json.loads(record.data))
    raise RecordingError(f"{path} has no robot.json attachment: give --robot")
