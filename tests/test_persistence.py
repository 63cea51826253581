"""The safety state file: atomic, versioned, and anything but a valid file starts latched."""

import errno
import json
import threading
import time

import pytest
from silent_disk import SilentDisk

from app.robot import Joint, Robot
from app.teleop.persistence import FILE_NAME, LATCH_FILE, Persister, SavedState, StateStore


def on_disk(path):
    return json.loads((path / FILE_NAME).read_text())


def latch_on_disk(path):
    return json.loads((path / LATCH_FILE).read_bytes())["estop_reason"]


def wait_for(failures, timeout=5.0):
    """Until the persister's background writer has reported a failure, or `timeout` s pass."""
    deadline = time.monotonic() + timeout
    while not failures and time.monotonic() < deadline:
        time.sleep(0.01)


def saved(store, state, clean=False):
    """Both files, as a running station writes them."""
    store.save_latch(state.estop_reason)
    store.save(state, clean)


def test_round_trip(tmp_path, robot):
    store = StateStore(tmp_path, robot)
    state = SavedState("pressed by client-3", (6.0, 0.1, 0.2, 0.3, 0.4, 0.5), "absolute", "slow")
    saved(store, state, clean=True)
    assert StateStore(tmp_path, robot).load() == (state, None)
    assert not list(tmp_path.glob("*.tmp"))  # the temporary file was renamed into place


def test_a_station_that_did_not_stop_cleanly_starts_latched_where_it_was(tmp_path, robot):
    joints = (6.0, 0.1, 0.2, 0.3, 0.4, 0.5)
    saved(StateStore(tmp_path, robot), SavedState(None, joints, "absolute"))  # no clean mark
    state, why = StateStore(tmp_path, robot).load()
    assert why.startswith("the station stopped uncleanly at ") and state.estop_reason == why
    assert state.joints == joints and state.mode == "absolute"
    saved(StateStore(tmp_path, robot), SavedState("pressed by client-3", joints))
    state, _ = StateStore(tmp_path, robot).load()
    assert "stopped uncleanly" in state.estop_reason and "pressed by client-3" in state.estop_reason


def test_a_shutdown_that_is_not_clean_starts_latched(tmp_path, robot):
    """`close(clean=False)`: the station stopped with a control step still running."""
    joints = (6.0, 0.1, 0.2, 0.3, 0.4, 0.5)
    persister = Persister(StateStore(tmp_path, robot), SavedState(None, robot.home))
    persister.close(joints, clean=False, estop_reason=None)
    state, why = StateStore(tmp_path, robot).load()
    assert why.startswith("the station stopped uncleanly at ") and state.estop_reason == why
    assert state.joints == joints


@pytest.mark.parametrize("mutate, problem", [
    (lambda d: d.pop("joints"), "invalid"),
    (lambda d: d.update(joints=[0, 0, 0, 0, 0, 0]), "outside"),  # d1 = 0 is below the mast's 2.5
    (lambda d: d.update(joints=[5, 0, 0]), "invalid"),
    (lambda d: d.update(mode="warp"), "unknown mode"),
    (lambda d: d.update(estop_reason=7), "estop_reason"),
    (lambda d: d.update(format=1), "format"),
    (lambda d: d.pop("clean"), "clean"),
    (lambda d: d.update(robot="another"), "another robot"),
])
def test_invalid_files_start_latched_at_home(tmp_path, robot, mutate, problem):
    store = StateStore(tmp_path, robot)
    saved(store, SavedState(None, (6.0, 0.1, 0.2, 0.3, 0.4, 0.5)), clean=True)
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
    saved(StateStore(tmp_path, robot), SavedState(None, robot.home), clean=True)
    other = Robot("other", (Joint("j", "revolute", 0, 0, 1, 0, -1, 1),), home=(0.0,))
    state, why = StateStore(tmp_path, other).load()
    assert "another robot" in why and state.joints == (0.0,)


def test_the_persister_marks_the_station_running_and_writes_latches_and_settings_at_once(
        tmp_path, robot):
    store = StateStore(tmp_path, robot)
    persister = Persister(store, SavedState(None, robot.home))
    assert on_disk(tmp_path)["clean"] is False  # running: a kill from now on comes back latched
    persister.save_reason("e-stop")
    assert latch_on_disk(tmp_path) == "e-stop"  # written before save_reason returned
    persister.offer(SavedState(None, robot.home, "absolute"))  # the snapshot's e-stop is ignored
    assert on_disk(tmp_path)["mode"] == "absolute" and latch_on_disk(tmp_path) == "e-stop"
    moved = [SavedState(None, (5.0 + i / 100, 0, 0, 0.5, 0.5, 0), "absolute") for i in range(50)]
    for state in moved:
        persister.offer(state)
    persister.close(estop_reason="e-stop")
    state, why = store.load()
    assert why is None and state == SavedState("e-stop", moved[-1].joints, "absolute")


def test_a_joint_write_never_undoes_a_latch(tmp_path, robot):
    """Joints written from the background while latches and resets come from other threads:
    the file always ends with the newest e-stop state."""
    store = StateStore(tmp_path, robot)
    persister = Persister(store, SavedState(None, robot.home))
    stop = threading.Event()

    def move():
        k = 0
        while not stop.is_set():
            k += 1
            persister.offer(SavedState(None, (5.0 + (k % 100) / 100, 0, 0, 0.5, 0.5, 0)))
            time.sleep(0.001)

    mover = threading.Thread(target=move)
    mover.start()
    try:
        for k in range(20):
            reason = None if k % 2 else f"latch {k}"
            persister.save_reason(reason)
            time.sleep(0.013)
            assert latch_on_disk(tmp_path) == reason
    finally:
        stop.set()
        mover.join()
    persister.close(estop_reason=None)
    assert store.load()[0].estop_reason is None and on_disk(tmp_path)["clean"] is True


def test_a_state_that_cannot_be_kept_is_said(tmp_path, robot):
    target = tmp_path / "state"
    target.write_text("a file where the directory should be")
    with pytest.raises(OSError):
        Persister(StateStore(target, robot), SavedState(None, robot.home))  # at start: refused
    store = StateStore(tmp_path / "ok", robot)
    failures = []
    persister = Persister(store, SavedState(None, robot.home), failed=failures.append)

    def full(*_args, **_kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    store.save = store.save_latch = full
    with pytest.raises(OSError):
        persister.save_reason("e-stop")  # the latch hears it (safety R13)
    with pytest.raises(OSError):
        persister.offer(SavedState(None, robot.home, "absolute"))
    persister.offer(SavedState(None, (5.5, 0, 0, 0.5, 0.5, 0), "absolute"))  # joints: the writer
    wait_for(failures)
    assert failures and failures[0].errno == errno.ENOSPC
    persister.close(estop_reason=None)  # logged, not raised


def test_a_joint_write_that_fails_in_any_way_is_said_and_the_writer_goes_on(tmp_path, robot):
    """A bug in the store (not the disk's OSError) used to end the writer thread silently: the
    joints were no longer kept, and nothing latched."""
    store = StateStore(tmp_path, robot)
    failures = []
    persister = Persister(store, SavedState(None, robot.home), failed=failures.append)

    def broken(*_args, **_kwargs):
        raise RuntimeError("a bug in the store")

    store.save = broken
    persister.offer(SavedState(None, (5.5, 0, 0, 0.5, 0.5, 0)))
    wait_for(failures)
    assert [str(f) for f in failures] == ["a bug in the store"]
    assert persister._thread.is_alive()  # and it writes the next joints when it can again
    persister.close(estop_reason=None)  # logged, not raised


def test_the_e_stop_record_is_the_authority_and_a_missing_or_torn_one_starts_latched(
        tmp_path, robot):
    store = StateStore(tmp_path, robot)
    joints = (6.0, 0.1, 0.2, 0.3, 0.4, 0.5)
    store.save(SavedState(None, joints), clean=True)
    state, why = StateStore(tmp_path, robot).load()
    assert "no e-stop record" in why and state.estop_reason and state.joints == robot.home
    store.save_latch("pressed by client-3")  # newer than the state file's copy (None)
    assert StateStore(tmp_path, robot).load()[0] == SavedState("pressed by client-3", joints)
    store.close()
    record = tmp_path / LATCH_FILE
    record.write_bytes(record.read_bytes()[:30])  # torn mid-write
    state, why = StateStore(tmp_path, robot).load()
    assert "unreadable" in why and state.estop_reason


def test_a_latch_write_to_a_silent_disk_times_out_and_the_record_ends_at_the_newest(tmp_path,
                                                                                       robot):
    """Safety R13 against a disk that does not answer: each write gives up after
    LATCH_WRITE_WITHIN s (it used to wait for ever, the latch's lock held); once the disk
    answers, the record ends at the newest e-stop state asked, those asked meanwhile skipped."""
    store = StateStore(tmp_path, robot)
    persister = Persister(store, SavedState(None, robot.home))
    disk = SilentDisk(store, "save_latch")
    for reason in ("e-stop", None, "e-stop again"):
        start = time.monotonic()
        with pytest.raises(TimeoutError, match="did not answer within"):
            persister.save_reason(reason)
        assert time.monotonic() - start < 10  # the gate holds the write for 30 s
    assert latch_on_disk(tmp_path) is None and disk.written == []
    disk.answer.set()
    deadline = time.monotonic() + 5
    while len(disk.written) < 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert disk.written == ["e-stop", "e-stop again"]  # the one under way, then the newest
    assert latch_on_disk(tmp_path) == "e-stop again"
    persister.save_reason(None)  # the disk answers again: on disk when it returns
    assert latch_on_disk(tmp_path) is None
    persister.close(estop_reason=None)


@pytest.mark.parametrize("disk_back", [True, False])
def test_a_latch_the_disk_lost_is_written_at_shutdown_or_the_next_start_is_latched(
        tmp_path, robot, disk_back):
    """A latch whose write failed still latches (R13); a clean shutdown used to write its mark
    over the old record, and the next start came up unlatched. Now the shutdown writes the
    e-stop as the latch ends, and without that write there is no clean mark."""
    store = StateStore(tmp_path, robot)
    persister = Persister(store, SavedState(None, robot.home))
    real = store.save_latch

    def full(_reason):
        raise OSError(errno.ENOSPC, "No space left on device")

    store.save_latch = full
    with pytest.raises(OSError):
        persister.save_reason("e-stop")
    if disk_back:
        store.save_latch = real
    persister.close(estop_reason="e-stop; the safety state can no longer be kept")
    state, why = StateStore(tmp_path, robot).load()
    if disk_back:
        assert why is None and state.estop_reason == "e-stop; the safety state can no longer be kept"
    else:
        assert why.startswith("the station stopped uncleanly") and state.estop_reason == why


def test_a_setting_written_to_a_silent_disk_times_out_and_the_file_gets_the_newest_state(
        tmp_path, robot):
    """A mode or speed change is written before its control step returns; on a disk that does
    not answer the step used to wait for as long as it stayed silent (the watchdog then found
    the control thread stalled, and it braked nothing). Now the write gives up after
    LATCH_WRITE_WITHIN s, so the step fails safe (R12); the file gets the state once the disk
    answers."""
    store = StateStore(tmp_path, robot)
    persister = Persister(store, SavedState(None, robot.home))
    disk = SilentDisk(store, "save")
    start = time.monotonic()
    with pytest.raises(TimeoutError, match="did not answer within"):
        persister.offer(SavedState(None, robot.home, "absolute"))
    assert time.monotonic() - start < 10
    persister.offer(SavedState(None, robot.home, "absolute"))  # no second wait: already asked
    disk.answer.set()
    deadline = time.monotonic() + 5
    while on_disk(tmp_path)["mode"] != "absolute" and time.monotonic() < deadline:
        time.sleep(0.01)
    assert on_disk(tmp_path)["mode"] == "absolute"
    disk.restore()
    persister.close(estop_reason=None)
    assert store.load()[0].mode == "absolute"


def test_a_shutdown_on_a_silent_disk_ends_in_time_and_the_next_start_is_latched(tmp_path,
                                                                                 robot):
    """The shutdown's last state-file write waited for as long as the disk stayed silent, so a
    SIGTERM never ended the process. Now each of its writes gives up in time, no clean mark is
    written, and the next start comes back latched, "stopped uncleanly"."""
    store = StateStore(tmp_path, robot)
    persister = Persister(store, SavedState(None, robot.home))
    disk = SilentDisk(store, "save")  # the e-stop's record answers: the state file does not
    start = time.monotonic()
    persister.close(robot.home, estop_reason=None)
    assert time.monotonic() - start < 10  # the disk holds every write for 30 s
    assert disk.written == [] and on_disk(tmp_path)["clean"] is False
    state, problem = StateStore(tmp_path, robot).load()  # the next start
    assert problem.startswith("the station stopped uncleanly") and state.estop_reason == problem
    disk.restore()
