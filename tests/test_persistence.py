"""The safety state file: atomic, versioned, and anything but a valid file starts latched."""

import json
import os

import pytest

from app.robot import Joint, Robot
from app.teleop.persistence import FILE_NAME, Persister, SavedState, StateStore


def test_round_trip(tmp_path, robot):
    store = StateStore(tmp_path, robot)
    state = SavedState("pressed by client-3", (6.0, 0.1, 0.2, 0.3, 0.4, 0.5), "absolute", "slow")
    store.save(state, version=1)
    assert StateStore(tmp_path, robot).load() == (state, None)
    assert not list(tmp_path.glob("*.tmp"))  # the temporary file was renamed into place


def test_an_older_version_never_overwrites_a_newer(tmp_path, robot):
    store = StateStore(tmp_path, robot)
    store.save(SavedState("newer", robot.home), version=5)
    store.save(SavedState(None, robot.home), version=4)
    assert store.load()[0].estop_reason == "newer"


@pytest.mark.parametrize("mutate, problem", [
    (lambda d: d.pop("joints"), "invalid"),
    (lambda d: d.update(joints=[0, 0, 0, 0, 0, 0]), "outside"),  # d1 = 0 is below the mast's 2.5
    (lambda d: d.update(joints=[5, 0, 0]), "invalid"),
    (lambda d: d.update(mode="warp"), "unknown mode"),
    (lambda d: d.update(estop_reason=7), "estop_reason"),
    (lambda d: d.update(format=2), "format"),
    (lambda d: d.update(robot="another"), "another robot"),
])
def test_invalid_files_start_latched_at_home(tmp_path, robot, mutate, problem):
    store = StateStore(tmp_path, robot)
    store.save(SavedState(None, (6.0, 0.1, 0.2, 0.3, 0.4, 0.5)), version=1)
    data = json.loads((tmp_path / FILE_NAME).read_text())
    mutate(data)
    (tmp_path / FILE_NAME).write_text(json.dumps(data))
    state, why = store.load()
    assert why is not None and problem in why
    assert state.estop_reason is not None and why in state.estop_reason
    assert state.joints == robot.home


def test_missing_and_unreadable_files_start_latched(tmp_path, robot):
    state, why = StateStore(tmp_path, robot).load()
    assert "no saved safety state" in why and state.estop_reason and state.joints == robot.home
    (tmp_path / FILE_NAME).write_bytes(b"\xff\xfe not utf-8")
    state, why = StateStore(tmp_path, robot).load()
    assert "unreadable" in why and state.estop_reason


def test_a_state_for_another_robot_is_refused(tmp_path, robot):
    StateStore(tmp_path, robot).save(SavedState(None, robot.home), version=1)
    other = Robot("other", (Joint("j", "revolute", 0, 0, 1, 0, -1, 1),), home=(0.0,))
    state, why = StateStore(tmp_path, other).load()
    assert "another robot" in why and state.joints == (0.0,)


def test_persister_writes_safety_changes_at_once_and_joints_soon(tmp_path, robot):
    store = StateStore(tmp_path, robot)
    initial = SavedState(None, robot.home)
    persister = Persister(store, initial)
    latched = SavedState("e-stop", robot.home)
    persister.offer(latched)
    assert store.load()[0] == latched  # written before offer returned
    moved = [SavedState("e-stop", (5.0 + i / 100, 0, 0, 0.5, 0.5, 0)) for i in range(50)]
    for state in moved:
        persister.offer(state)
    persister.close()
    assert store.load()[0] == moved[-1]  # the newest joints reach the disk


def test_a_failing_disk_does_not_raise(tmp_path, robot):
    target = tmp_path / "state"
    target.write_text("a file where the directory should be")
    persister = Persister(StateStore(target, robot), SavedState(None, robot.home))
    persister.offer(SavedState("e-stop", robot.home))  # logged, not raised
    persister.close()
    assert os.path.isfile(target)
