"""The safety state on disk, so that a restart never unlatches an e-stop and never moves the joints.

One JSON file, `safety-state.json` in the state directory, replaced atomically (write a temporary
file, fsync, rename, fsync the directory), so a crash mid-write leaves the old file or the new one,
never half of one. Anything but a valid file written for this robot (missing, unreadable, not
JSON, wrong fields, joints outside the limits, another robot) starts the station latched at home
with a message that says which.

Durable before acknowledged (safety R13): a latch or a reset is written by the thread that makes
it, before it becomes visible (`Persister.save_reason`, the latch's `durable` hook), to its own
record, `estop-latch.json`: one block rewritten in place with one fdatasync, a few milliseconds
where the state file's write-rename costs three syncs (p99 ~17 ms on this machine's disk), on a
thread of its own (`NewestWrite`): a disk that has not answered within LATCH_WRITE_WITHIN fails
the write (the latch shows, saying so; a reset is refused), and the record ends at the newest
e-stop state once the disk answers. The record is the authority on the e-stop: the state file's
copy is only what it was at the last full write; a clean shutdown writes the record as the
latch ends before its mark. A mode or speed change is written before the control step that
made it returns (waiting at most LATCH_WRITE_WITHIN: a silent disk fails the step, safety
R12); joints at most every JOINT_SAVE_PERIOD s from a background writer. The file says
`clean: false` while the station runs and `clean: true` only after a clean shutdown: a station
killed (SIGKILL, power loss) comes back latched, "stopped uncleanly", at the joints it last
saved.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Generic, TypeVar

import numpy as np

from app.robot import Robot, RobotError
from app.teleop.mapping import MODES, SPEEDS
from app.teleop.safety import latched_start

FILE_NAME = "safety-state.json"
LATCH_FILE = "estop-latch.json"  # the e-stop's own record (see StateStore.save_latch)
LATCH_RECORD = 4096  # bytes: the record is one block, rewritten in place
FORMAT = 2  # 2: the clean-shutdown mark
JOINT_SAVE_PERIOD = 0.1  # s: joints are written at most this often while the arm moves
# s a latch or a reset waits for its record's write (one fdatasync: milliseconds), and a mode or
# speed change for the state file's (three syncs, p99 ~17 ms): a disk that has not answered by
# then is taken as lost (safety R12, R13).
LATCH_WRITE_WITHIN = 0.5
log = logging.getLogger(__name__)
T = TypeVar("T")


@dataclass(frozen=True)
class SavedState:
    estop_reason: str | None
    joints: tuple[float, ...]
    mode: str = "rate"
    speed: str = "normal"

    def settings_part(self) -> tuple:
        """What must reach the disk before the step that changed it returns (the e-stop reaches
        it before that, from the latch; the joints may lag JOINT_SAVE_PERIOD)."""
        return self.mode, self.speed


def robot_fingerprint(robot: Robot) -> str:
    """Saved joints only mean something for the robot they were saved for."""
    return hashlib.sha256(json.dumps(robot.as_dict(), sort_keys=True).encode()).hexdigest()[:16]


class StateStore:
    """Reads and atomically writes the safety state of one robot in one directory."""

    def __init__(self, directory: str | Path, robot: Robot) -> None:
        self.directory = Path(directory)
        self.path = self.directory / FILE_NAME
        self.robot = robot
        self.latch_path = self.directory / LATCH_FILE
        self._fingerprint = robot_fingerprint(robot)
        self._lock = threading.Lock()  # the state file's writes
        self._latch_lock = threading.Lock()  # the record's: a latch never waits for the other
        self._latch_fd: int | None = None

    def load(self) -> tuple[SavedState, str | None]:
        """The state to start from, and what was wrong with the file (None: it was valid)."""
        try:
            data = json.loads(self.path.read_text())
        except FileNotFoundError:
            # Shown on every page: no path (the start-up log names the directory).
            return self._latched("no saved safety state (first start, or the file was "
                                 "removed): the arm's position is not known")
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            return self._latched(f"the saved safety state {self.path} is unreadable ({exc})")
        try:
            state = self._parse(data)
        except (RobotError, ValueError, TypeError, KeyError) as exc:
            return self._latched(f"the saved safety state {self.path} is invalid ({exc})")
        try:
            state = replace(state, estop_reason=self._read_latch())
        except FileNotFoundError:
            return self._latched(f"no e-stop record in {self.latch_path}: whether the e-stop was "
                                 "latched is not known")
        except (OSError, UnicodeDecodeError, ValueError, TypeError, KeyError) as exc:
            return self._latched(f"the e-stop record {self.latch_path} is unreadable ({exc})")
        if not data["clean"]:
            stopped = datetime.fromtimestamp(data["saved_at"], UTC)
            problem = f"the station stopped uncleanly at {stopped:%Y-%m-%d %H:%M:%S} UTC"
            before = f" (latched before: {state.estop_reason})" if state.estop_reason else ""
            return replace(state, estop_reason=problem + before), problem
        return state, None

    def _latched(self, problem: str) -> tuple[SavedState, str]:
        return SavedState(latched_start(problem), self.robot.home), problem

    def _ours(self, data: object, what: str) -> str | None:
        """The e-stop reason of a file of ours (this format, this robot); raises ValueError."""
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise ValueError(f"not a format-{FORMAT} {what}")
        if data.get("robot") != self._fingerprint:
            raise ValueError("it was saved for another robot model")
        reason = data["estop_reason"]
        if reason is not None and not isinstance(reason, str):
            raise ValueError("estop_reason must be a string or null")
        return reason

    def _parse(self, data: object) -> SavedState:
        reason = self._ours(data, "state file")
        if data["mode"] not in MODES or data["speed"] not in SPEEDS:
            raise ValueError("unknown mode or speed")
        if not isinstance(data.get("clean"), bool) or not isinstance(data.get("saved_at"), float):
            raise ValueError("clean must be true or false, saved_at a time")
        joints = self.robot.check_joints(data["joints"], "joints")
        return SavedState(reason, tuple(joints.tolist()), data["mode"], data["speed"])

    def _read_latch(self) -> str | None:
        return self._ours(json.loads(self.latch_path.read_bytes()), "record")

    def save_latch(self, reason: str | None) -> None:
        """The e-stop's record: one block written in place, then fdatasync (its size and place
        never change, so no metadata waits). A torn block reads as unreadable: latched. Raises
        OSError."""
        record = {"format": FORMAT, "robot": self._fingerprint, "estop_reason": reason}
        body = json.dumps(record).encode()
        if len(body) > LATCH_RECORD:  # a reason of pages: keep its start
            record["estop_reason"] = reason[:LATCH_RECORD // 2] + " ..."
            body = json.dumps(record).encode()
        with self._latch_lock:
            fd = self._latch_fd if self._latch_fd is not None else self._open_latch()
            os.pwrite(fd, body.ljust(LATCH_RECORD), 0)
            os.fdatasync(fd)

    def _open_latch(self) -> int:
        """Open the record, making it one block and its directory entry durable first."""
        self.directory.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.latch_path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            if os.fstat(fd).st_size != LATCH_RECORD:
                os.ftruncate(fd, LATCH_RECORD)
                os.fsync(fd)
                self._sync_directory()
        except OSError:
            os.close(fd)
            raise
        self._latch_fd = fd
        return fd

    def close(self) -> None:
        """Close the record, unless a write to it has not returned within LATCH_WRITE_WITHIN s
        (a disk that does not answer): the process is ending, and must not wait for it."""
        if not self._latch_lock.acquire(timeout=LATCH_WRITE_WITHIN):
            return
        try:
            if self._latch_fd is not None:
                os.close(self._latch_fd)
                self._latch_fd = None
        finally:
            self._latch_lock.release()

    def _sync_directory(self) -> None:
        with contextlib.suppress(OSError):  # not every file system can fsync a directory
            fd = os.open(self.directory, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)

    def save(self, state: SavedState, clean: bool = False) -> None:
        """Write `state` atomically; `clean` marks a clean shutdown. Raises OSError."""
        with self._lock:
            self.directory.mkdir(parents=True, exist_ok=True)
            body = json.dumps({"format": FORMAT, "robot": self._fingerprint, **asdict(state),
                               "clean": clean, "saved_at": time.time()})
            tmp = self.path.with_suffix(".tmp")
            with tmp.open("w") as f:
                f.write(body)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.path)
            self._sync_directory()


class NewestWrite(Generic[T]):
    """`write(value)` on a thread of its own, so that its caller waits at most `within` s for a
    disk that does not answer (TimeoutError); the write goes on, and the disk ends at the
    newest value asked: a value asked while another is being written replaces any asked before
    it and not yet begun."""

    def __init__(self, write: Callable[[T], None], within: float, name: str) -> None:
        self._write, self.within = write, within
        self._cond = threading.Condition()
        self._asked = 0  # values asked so far; the newest is `_value`
        self._value: T | None = None
        self._finished = 0  # the number of the newest value written, or whose write failed
        self._error: Exception | None = None  # that write's failure
        threading.Thread(target=self._loop, name=name, daemon=True).start()

    def __call__(self, value: T) -> None:
        """On disk when this returns; raises the write's error, or TimeoutError."""
        with self._cond:
            self._asked += 1
            number, self._value = self._asked, value
            self._cond.notify_all()
            if not self._cond.wait_for(lambda: self._finished >= number, self.within):
                raise TimeoutError(f"the disk did not answer within {self.within:g} s")
            if self._error is not None:
                raise self._error

    def _loop(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._asked > self._finished)
                number, value = self._asked, self._value
            error = None
            try:
                self._write(value)
            except Exception as exc:  # the caller's to judge (the latch: R13)
                error = exc
            with self._cond:
                self._finished, self._error = number, error
                self._cond.notify_all()


class Persister:
    """Keeps the file up to date with the running station (see the module's docstring).

    `save_reason` is the e-stop latch's durable hook (any thread); `offer` takes the control
    thread's snapshot after every step; `failed` is told when a write that nobody waits for (the
    joints') fails, so the station latches (safety R12, R13). A latch or reset writes only the
    e-stop's record, so it never waits behind a state-file write (three syncs); every state-file
    write holds `_lock` and writes the newest of everything."""

    def __init__(self, store: StateStore, initial: SavedState,
                 failed: Callable[[Exception], None] | None = None) -> None:
        """Writes the running mark at once: raises OSError when the state cannot be kept."""
        self.store = store
        self.failed = failed
        self._last = initial
        self._memory = threading.Lock()  # `_last`'s updates (no I/O under it)
        self._lock = threading.Lock()  # the state file's writes
        self._pending_joints = initial.joints
        self._joints_due = False
        self._cond = threading.Condition()
        self._stopped = False
        store.save_latch(initial.estop_reason)
        self._save_latch: NewestWrite[str | None] = NewestWrite(
            lambda reason: self.store.save_latch(reason), LATCH_WRITE_WITHIN, "latch-writer")
        # a mode or speed change, and the shutdown's clean mark (state, clean): their callers
        # wait for the write, never for a silent disk
        self._save_state: NewestWrite[tuple[SavedState, bool]] = NewestWrite(
            lambda job: self._write_state(*job), LATCH_WRITE_WITHIN, "settings-writer")
        self._write_state(initial)
        self._thread = threading.Thread(target=self._write_loop, name="state-writer", daemon=True)
        self._thread.start()

    def save_reason(self, reason: str | None) -> None:
        """The latch's durable hook: the new e-stop state is on disk when this returns; raises
        OSError, or TimeoutError after LATCH_WRITE_WITHIN s of a disk that does not answer."""
        self._save_latch(reason)  # the latch's own lock orders latches and resets
        self._update(estop_reason=reason)

    def offer(self, state: SavedState) -> None:
        """Called after every control step with its snapshot (whose e-stop part is ignored: the
        latch writes that itself). Raises OSError when a mode or speed change cannot be kept,
        TimeoutError when the disk has not answered within LATCH_WRITE_WITHIN s (the write goes
        on; the control step that made the change fails safe, safety R12)."""
        last = self._last
        if state.settings_part() != last.settings_part():
            self._save_state((self._update(joints=state.joints, mode=state.mode,
                                           speed=state.speed), False))
        elif not np.array_equal(state.joints, self._pending_joints):
            with self._cond:
                self._pending_joints = state.joints
                self._joints_due = True
                self._cond.notify()

    def _update(self, **changes: object) -> SavedState:
        """The newest state with `changes`, kept for the next write."""
        with self._memory:
            self._last = replace(self._last, **changes)
            return self._last

    def _write_state(self, state: SavedState, clean: bool = False) -> None:
        with self._lock:
            self.store.save(state, clean)

    def _write_loop(self) -> None:
        while True:
            with self._cond:
                while not self._joints_due and not self._stopped:
                    self._cond.wait()
                if self._stopped:
                    return
                joints, self._joints_due = self._pending_joints, False
            try:
                self._write_state(self._update(joints=joints))
            except Exception as exc:  # the disk's, or a bug in the store: said, and it goes on
                log.error("cannot save the safety state to %s: %s", self.store.path, exc)
                if self.failed is not None:
                    self.failed(exc)
            time.sleep(JOINT_SAVE_PERIOD)

    def close(self, joints: tuple[float, ...] | None = None, clean: bool = True, *,
              estop_reason: str | None) -> None:
        """A shutdown: stop the writer, then write the e-stop as the latch ends (`estop_reason`:
        a latch whose write failed or timed out is written now, or no clean mark is) and the
        newest state (`joints`: where the arm stopped), with the clean mark unless `clean` is
        False (a control step still ran: the next start comes back latched, as after a kill).
        On a silent disk it gives up on each write after LATCH_WRITE_WITHIN s (the writer's
        after 2 s), without the clean mark: the process ends, and its next start is latched."""
        with self._cond:
            self._stopped = True
            self._cond.notify()
        self._thread.join(timeout=2)
        pending = self._pending_joints if self._joints_due else self._last.joints
        self._update(joints=joints or pending)
        try:
            self.save_reason(estop_reason)
            self._save_state((self._last, clean))
        except Exception as exc:  # the next start says the station stopped uncleanly: it did
            log.error("cannot mark the clean shutdown in %s: %s", self.store.path, exc)
        self.store.close()
