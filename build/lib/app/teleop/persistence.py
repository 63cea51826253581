"""The safety state on disk, so that a restart never unlatches an e-stop and never moves the joints.

One JSON file, `safety-state.json` in the state directory, replaced atomically (write a temporary
file, fsync, rename, fsync the directory), so a crash mid-write leaves the old file or the new one,
never half of one. Anything but a valid file written for this robot (missing, unreadable, not
JSON, wrong fields, joints outside the limits, another robot) starts the station latched at home
with a message that says which.

Saves are versioned: `save` from the control thread (an e-stop, a mode change) and the background
writer (joints, at most every JOINT_SAVE_PERIOD s) never let an older snapshot overwrite a newer.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from app.robot import Robot, RobotError
from app.teleop.mapping import MODES, SPEEDS

FILE_NAME = "safety-state.json"
FORMAT = 1
JOINT_SAVE_PERIOD = 0.1  # s: joints are written at most this often while the arm moves
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SavedState:
    estop_reason: str | None
    joints: tuple[float, ...]
    mode: str = "rate"
    speed: str = "normal"

    def safety_part(self) -> tuple:
        """What must reach the disk at once when it changes (the joints may lag 100 ms)."""
        return self.estop_reason, self.mode, self.speed


def robot_fingerprint(robot: Robot) -> str:
    """Saved joints only mean something for the robot they were saved for."""
    return hashlib.sha256(json.dumps(robot.as_dict(), sort_keys=True).encode()).hexdigest()[:16]


class StateStore:
    """Reads and atomically writes the safety state of one robot in one directory."""

    def __init__(self, directory: str | Path, robot: Robot) -> None:
        self.directory = Path(directory)
        self.path = self.directory / FILE_NAME
        self.robot = robot
        self._fingerprint = robot_fingerprint(robot)
        self._lock = threading.Lock()
        self._written_version = -1

    def load(self) -> tuple[SavedState, str | None]:
        """The state to start from, and what was wrong with the file (None: it was valid)."""
        try:
            data = json.loads(self.path.read_text())
        except FileNotFoundError:
            return self._latched(f"no saved safety state in {self.path} (first start, or the "
                                 "file was removed): the arm's position is not known")
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            return self._latched(f"the saved safety state {self.path} is unreadable ({exc})")
        try:
            state = self._parse(data)
        except (RobotError, ValueError, TypeError, KeyError) as exc:
            return self._latched(f"the saved safety state {self.path} is invalid ({exc})")
        return state, None

    def _latched(self, problem: str) -> tuple[SavedState, str]:
        return SavedState(f"{problem}; started latched at home", self.robot.home), problem

    def _parse(self, data: object) -> SavedState:
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise ValueError(f"not a format-{FORMAT} state file")
        if data.get("robot") != self._fingerprint:
            raise ValueError("it was saved for another robot model")
        reason = data["estop_reason"]
        if reason is not None and not isinstance(reason, str):
            raise ValueError("estop_reason must be a string or null")
        if data["mode"] not in MODES or data["speed"] not in SPEEDS:
            raise ValueError("unknown mode or speed")
        joints = self.robot.check_joints(data["joints"], "joints")
        return SavedState(reason, tuple(joints.tolist()), data["mode"], data["speed"])

    def save(self, state: SavedState, version: int) -> None:
        """Write `state` atomically unless a newer version is already on disk."""
        with self._lock:
            if version <= self._written_version:
                return
            self.directory.mkdir(parents=True, exist_ok=True)
            body = json.dumps({"format": FORMAT, "robot": self._fingerprint, **asdict(state),
                               "saved_at": time.time()})
            tmp = self.path.with_suffix(".tmp")
            with tmp.open("w") as f:
                f.write(body)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.path)
            with contextlib.suppress(OSError):  # not every file system can fsync a directory
                fd = os.open(self.directory, os.O_RDONLY)
                try:
                    os.fsync(fd)
                finally:
                    os.close(fd)
            self._written_version = version


class Persister:
    """Decides when the control thread's snapshots reach the disk.

    A change of the safety part (e-stop, mode, speed) is written before `offer` returns; joints
    alone go to a background writer at most every JOINT_SAVE_PERIOD s, the newest one winning.
    """

    def __init__(self, store: StateStore, initial: SavedState) -> None:
        self.store = store
        self._last = initial
        self._version = 0
        self._pending: tuple[SavedState, int] | None = None
        self._cond = threading.Condition()
        self._stopped = False
        self._thread = threading.Thread(target=self._write_loop, name="state-writer", daemon=True)
        self._thread.start()

    def offer(self, state: SavedState) -> None:
        """Called after every control step with the session's snapshot."""
        if state == self._last:
            return
        safety_changed = state.safety_part() != self._last.safety_part()
        joints_changed = not np.array_equal(state.joints, self._last.joints)
        self._last = state
        self._version += 1
        if safety_changed:
            self._write(state, self._version)
        elif joints_changed:
            with self._cond:
                self._pending = (state, self._version)
                self._cond.notify()

    def _write(self, state: SavedState, version: int) -> None:
        try:
            self.store.save(state, version)
        except OSError as exc:  # a full or read-only disk must not stop the control loop
            log.error("cannot save the safety state to %s: %s", self.store.path, exc)

    def _write_loop(self) -> None:
        while True:
            with self._cond:
                while self._pending is None and not self._stopped:
                    self._cond.wait()
                if self._pending is None:
                    return
                state, version = self._pending
                self._pending = None
            self._write(state, version)
            if not self._stopped:
                time.sleep(JOINT_SAVE_PERIOD)

    def close(self) -> None:
        """Write what is pending and stop the writer."""
        with self._cond:
            self._stopped = True
            pending, self._pending = self._pending, None
            self._cond.notify()
        if pending is not None:
            self._write(*pending)
        self._thread.join(timeout=2)
