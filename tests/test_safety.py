"""The safety rules under random interleavings of events (hypothesis stateful testing).

Two machines: `SafetyRules` drives `teleop.safety.Safety` alone against a reference model written
from the rules in its docstring (not from its code), and checks after every event that the verdict,
the reported status and the events it tells (R16: every change of hands as the model's operator
changes, a hold for every hold event, none otherwise) are exactly what the rules say.
`SessionRules` drives the whole session (real IK, the simulated arm) and checks the physical
invariants: no joint moves while the e-stop is latched, the deadman is up, the link is stale or
the sender is not the operator; motion resumes only after a fresh press; a joint never steps
further than its speed limit allows.
"""

import threading

import numpy as np
import pytest
from conftest import examples
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, precondition, rule

from app import ik
from app.robot import paper_robot
from app.teleop.mapping import PadMapping, Sample
from app.teleop.persistence import SavedState
from app.teleop.records import TeleopConfig
from app.teleop.safety import (
    Change,
    Claim,
    ControlChanged,
    EstopLatch,
    Hold,
    Refused,
    Safety,
    SafetyConfig,
)
from app.teleop.session import TeleopSession

M = PadMapping()
CLIENTS = ("alice", "bob", "eve")
STALE, TAKEOVER = 0.25, 2.0
HOME = (0.0, 0.5, -0.5, 0.0, 0.3, 0.0)
EDGE_BUTTONS = {"mode": M.mode, "slower": M.slower, "faster": M.faster, "home": M.home,
                "reset": M.reset}


def pad_sample(seq, deadman=False, estop=False, pressed=(), pad=0, axes=(0.0, 0.0, 0.0, 0.0)):
    buttons = [False] * 17
    buttons[M.deadman] = deadman
    buttons[M.estop] = estop
    for b in pressed:
        buttons[b] = True
    return Sample(seq, tuple(axes), tuple(buttons), pad)


class SafetyRules(RuleBasedStateMachine):
    """The reference model: plain flags updated from the rules' wording."""

    @initialize(latched=st.booleans())
    def start(self, latched):
        self.now = 100.0
        self.disk_full = False
        self.m = Safety(M, SafetyConfig(STALE, TAKEOVER, HOME),
                        estop=EstopLatch("saved state latched" if latched else None, self._write))
        self.told_control, self.told_holds = [], []  # R16: what the machine told
        self.m.listeners.append(
            lambda e: (self.told_holds if isinstance(e, Hold) else self.told_control).append(e))
        self.expected_control = []  # the changes of hands the rules make
        self.hold_told = False  # a hold event the rules say has happened since the last step
        self.pad1 = None  # R14: the operator's newest pad-1 sample, and when it came
        self.pad1_at = None
        self.on_disk = "saved state latched" if latched else None
        self.latches = 0  # R9: latches since the start, as the reader would count them
        self.latched = latched
        self.operator = None
        self.fresh_needed = True  # R3: start-up disarms
        self.deadman = False
        self.estop_button = False
        self.stale = False
        self.last_sample = None
        self.seq = -1
        self.hold_event = True
        self.previous_pressed = set()
        self.mode, self.speed, self.homing = "rate", "normal", False

    def _write(self, reason):
        """The latch's durable hook: a disk that fills up refuses every write (R13). While a
        latch or a reset is being written, no step reaches the arm (R9, R10) and the state
        shows what is on disk (R13)."""
        estop = self.m.estop
        assert not estop.permits(estop.ticket()), "a step could reach the arm during a write"
        assert estop.latched == (reason is None), "a latch or reset visible before it is on disk"
        if self.disk_full:
            raise OSError(28, "No space left on device")
        self.on_disk = reason

    def _disarm(self):
        self.fresh_needed = True
        self.hold_event = True
        self.hold_told = True

    # ----- time ----------------------------------------------------------------------------
    @rule(dt=st.sampled_from([0.001, 0.01, 0.1, 0.2, 0.3, 1.0, 2.1, 2.5]))
    def wait(self, dt):
        self.now += dt

    @rule()
    def tick(self):
        went_stale = self.m.tick(self.now)
        expect = (self.operator is not None and not self.stale and self.last_sample is not None
                  and self.now - self.last_sample > STALE)
        assert went_stale == expect
        if expect:
            self.stale, self.deadman, self.homing = True, False, False
            self._disarm()

    # ----- control -------------------------------------------------------------------------
    @rule(client=st.sampled_from(CLIENTS))
    def claim(self, client):
        outcome, other = self.m.claim(client, self.now)
        if self.operator == client:
            assert outcome is Claim.ALREADY
            return
        displaceable = (self.operator is not None and self.last_sample is not None
                        and self.now - self.last_sample > STALE + TAKEOVER)
        if self.operator is not None and not displaceable:
            assert outcome is Claim.HELD and other == self.operator
            self.expected_control.append(ControlChanged(Change.REFUSED, client, self.operator))
            return
        assert outcome is (Claim.DISPLACED if self.operator else Claim.GRANTED)
        self.expected_control.append(ControlChanged(
            Change.DISPLACED if self.operator else Change.GRANTED, client, self.operator))
        self.pad1 = self.pad1_at = None
        self.operator, self.seq, self.previous_pressed = client, -1, set()
        self.last_sample, self.stale, self.deadman, self.homing = self.now, False, False, False
        self._disarm()

    @rule(client=st.sampled_from(CLIENTS), disconnected=st.booleans())
    def release(self, client, disconnected):
        released = self.m.release(client, disconnected)
        assert released == (client == self.operator)
        if released:
            self.expected_control.append(ControlChanged(
                Change.DISCONNECTED if disconnected else Change.RELEASED, client))
            self.pad1 = self.pad1_at = None
            self.operator, self.deadman, self.stale, self.homing = None, False, False, False
            self.previous_pressed = set()
            self._disarm()

    # ----- samples -------------------------------------------------------------------------
    @rule(client=st.sampled_from(CLIENTS), seq_step=st.sampled_from([-1, 0, 1, 1, 1, 2]),
          deadman=st.booleans(), estop=st.sampled_from([False, False, False, True]),
          edges=st.sets(st.sampled_from(sorted(EDGE_BUTTONS)), max_size=2),
          pad=st.sampled_from([0, 0, 0, 1]))
    def sample(self, client, seq_step, deadman, estop, edges, pad):
        self._sample(client, max(self.seq + seq_step, 0), deadman, estop, edges, pad)

    @precondition(lambda self: self.operator is not None)
    @rule(deadman=st.booleans(), edges=st.sets(st.sampled_from(sorted(EDGE_BUTTONS)), max_size=1)
          | st.just(set()), pad=st.sampled_from([0, 0, 0, 1]))
    def operator_sample(self, deadman, edges, pad):
        """The operator's next sample: the common case, so sequences reach deep states."""
        self._sample(self.operator, self.seq + 1, deadman, False, edges, pad)

    @precondition(lambda self: self.operator is not None)
    @rule()
    def blink(self):
        """The operator lets go of the deadman and presses it again between two steps."""
        self._sample(self.operator, self.seq + 1, False, False, set(), 0)
        self._sample(self.operator, self.seq + 1, True, False, set(), 0)

    def _sample(self, client, seq, deadman, estop, edges, pad):
        pressed = {EDGE_BUTTONS[e] for e in edges}
        sample = pad_sample(seq, deadman, estop, pressed, pad)
        accepted = self.m.sample(client, sample, self.now)
        expect = client == self.operator and seq > self.seq
        assert accepted == expect
        if not expect:
            return
        self.seq = seq
        if estop:
            self._latch()
        if pad != 0:
            self.pad1, self.pad1_at = sample, self.now
            return
        self.estop_button = estop
        self.stale = False  # R4: the deadman stays disarmed (the tick did it)
        self.last_sample = self.now
        new = pressed - self.previous_pressed
        self.previous_pressed = pressed
        if M.reset in new and self.latched and not estop and not self.disk_full:
            self.latched = False  # R13: a reset that cannot be saved leaves it latched
            self._disarm()
        if M.mode in new:
            self.mode = "absolute" if self.mode == "rate" else "rate"
            self.homing = False
            self._disarm()
        speeds = ("slow", "normal", "fast")
        i = speeds.index(self.speed) + (M.faster in new) - (M.slower in new)
        speed = speeds[min(max(i, 0), 2)]
        if speed != self.speed:
            self.speed = speed
            self._disarm()
        if M.home in new and not self.homing:
            self.homing = True
            self._disarm()
        if not deadman:
            if self.deadman:
                self.hold_event = self.hold_told = True
            self.fresh_needed = False
        self.deadman = deadman

    def _latch(self):
        if not self.latched:
            self.latches += 1
            self.hold_told = True  # a latch already in force is no new hold event
        self.latched = True
        self.homing = False
        self.hold_event = True

    # ----- other threads (R9-R13) --------------------------------------------------------
    @rule(full=st.booleans())
    def disk(self, full):
        self.disk_full = full

    @rule()
    def latch_from_another_thread(self):
        """The websocket reader, the watchdog or a fault latches, not the control thread."""
        was = self.latched
        self.m.estop.latch("from another thread")
        if not was:  # latched already: nothing happens (the first reason stays)
            self._latch()
            assert ("can no longer be kept" in self.m.estop_reason) == self.disk_full
            if not self.disk_full:
                assert self.on_disk == self.m.estop_reason  # on disk before it is visible

    @rule()
    def hold_from_the_watchdog(self):
        ticket = self.m.estop.ticket()
        self.m.estop.hold()
        assert not self.m.estop.permits(ticket), "a step begun before the hold reached the arm (R10)"
        self._disarm()

    # ----- commands ------------------------------------------------------------------------
    @rule(client=st.sampled_from(CLIENTS))
    def estop_command(self, client):
        self.m.latch(f"pressed by {client}")
        self._latch()

    @rule(client=st.sampled_from(CLIENTS), behind=st.sampled_from([0, 0, 1]))
    def reset_command(self, client, behind):
        """`behind`: latches that came after the reset was read (R9)."""
        seen = self.latches - behind
        ticket = self.m.estop.ticket()
        try:
            self.m.reset(client, seen)
        except Refused as exc:
            if exc.code == "read_only":
                assert client != self.operator
            elif exc.code == "estop_held":
                assert self.latched and self.estop_button
            elif exc.code == "estop_relatched":
                assert self.latched and behind
            else:
                assert exc.code == "internal" and self.latched and self.disk_full
            assert self.m.latched == self.latched
            return
        assert client == self.operator and not (self.latched and self.estop_button)
        if self.latched:
            assert not behind and not self.disk_full, "a reset cleared a newer latch or was lost"
            assert self.on_disk is None  # on disk before it is visible (R13)
            assert not self.m.estop.permits(ticket), \
                "a step begun while latched reached the arm after the reset"
            self.latched = False
            self._disarm()

    @rule(client=st.sampled_from(CLIENTS), mode=st.sampled_from(["rate", "absolute"]))
    def mode_command(self, client, mode):
        try:
            self.m.set_mode(client, mode)
        except Refused as exc:
            assert client != self.operator and exc.code == "read_only"
            return
        assert client == self.operator
        if mode != self.mode:
            self.mode, self.homing = mode, False
            self._disarm()

    @rule(client=st.sampled_from(CLIENTS))
    def home_command(self, client):
        try:
            self.m.home(client)
        except Refused:
            assert client != self.operator
            return
        if not self.homing:
            self.homing = True
            self._disarm()

    # ----- the step --------------------------------------------------------------------------
    @rule(at_home=st.booleans(), off=st.sampled_from([1e-3, 0.2]))
    def homing_step(self, at_home, off):
        """R15: the motion layer reports where a homing step left the arm."""
        joints = HOME if at_home else (HOME[0] + off, *HOME[1:])
        ended = self.m.homed(joints)
        assert ended == (self.homing and at_home), "homing ended away from home, or never"
        if ended:
            self.homing = False

    @rule()
    def step(self):
        verdict = self.m.verdict()
        may_move = (not self.latched and self.operator is not None and not self.stale
                    and self.deadman and not self.fresh_needed and not self.hold_event)
        assert verdict.go == may_move, (verdict, self.__dict__)
        self.hold_event = False
        # R8, R16: a step follows a hold event iff a Hold was told since the last one (what
        # other threads did is told by the step's own verdict at the latest)
        assert bool(self.told_holds) == self.hold_told, (self.told_holds, self.__dict__)
        self.told_holds.clear()
        self.hold_told = False

    @invariant()
    def every_change_of_hands_is_told_as_it_happens(self):
        if not hasattr(self, "m"):
            return
        assert self.told_control == self.expected_control
        self.told_control.clear()
        self.expected_control.clear()

    @invariant()
    def pad1_drives_only_while_fresh(self):
        if not hasattr(self, "m"):
            return
        fresh = self.pad1 is not None and self.now - self.pad1_at <= STALE
        assert self.m.pad1(self.now) == (self.pad1 if fresh else None)

    @invariant()
    def status_follows_the_precedence(self):
        if not hasattr(self, "m"):
            return
        status = self.m.status()
        if self.latched:
            expected = "estop"
        elif self.stale:
            expected = "stale"
        elif self.operator is None:
            expected = "no_operator"
        elif not self.deadman or self.fresh_needed:
            expected = "deadman_released"
        else:
            expected = None
        assert (status[0] if status else None) == expected
        assert self.m.latched == self.latched
        assert self.m.mode == self.mode and self.m.speed == self.speed
        assert self.m.homing == self.homing
        assert self.m.estop.permits(self.m.estop.ticket()) == (not self.latched), \
            "the arm takes fresh steps iff not latched"


TestSafetyRules = SafetyRules.TestCase
TestSafetyRules.settings = settings(max_examples=examples(300), stateful_step_count=60)


class SessionRules(RuleBasedStateMachine):
    """The whole session: the joints only move when every rule allows it."""

    def __init__(self):
        super().__init__()
        self.robot = paper_robot()
        self.s = TeleopSession(self.robot, TeleopConfig(),
                               SavedState("restart test: latched", self.robot.home))
        self.now = 50.0
        self.seq = {c: 0 for c in CLIENTS}
        self.pressed_since_disarm = False
        self.released_since_disarm = False
        self.interrupt = None  # "latch" | "hold": what another thread does during the next solve
        self.interrupted = False
        self._solve = ik.solve
        ik.solve = self._interrupting_solve  # the seam every solve goes through

    def _interrupting_solve(self, *args, **kwargs):
        """A solve during which the reader latches or the watchdog holds (safety R9-R11)."""
        if self.interrupt is not None:
            estop = self.s.safety.estop
            estop.latch("pressed during a solve") if self.interrupt == "latch" else estop.hold()
            self.interrupt, self.interrupted = None, True
        return self._solve(*args, **kwargs)

    def teardown(self):
        ik.solve = self._solve

    @rule(what=st.sampled_from(["latch", "hold"]))
    def during_the_next_solve(self, what):
        self.interrupt = what

    @rule()
    def latch_from_another_thread(self):
        self.s.safety.estop.latch("from another thread")

    def _disarmed(self):
        self.released_since_disarm = False
        self.pressed_since_disarm = False

    @rule(dt=st.sampled_from([0.005, 0.016, 0.05, 0.3, 2.5]))
    def wait(self, dt):
        self.now += dt

    @rule()
    def tick(self):
        if self.s.tick(self.now):
            self._disarmed()

    @rule(client=st.sampled_from(CLIENTS))
    def claim(self, client):
        outcome, _ = self.s.claim(client, self.now)
        if outcome in (Claim.GRANTED, Claim.DISPLACED):
            self._disarmed()

    @rule(client=st.sampled_from(CLIENTS))
    def release(self, client):
        self.s.release(client)

    @rule(client=st.sampled_from(CLIENTS), action=st.sampled_from(["estop", "reset", "home"]))
    def command(self, client, action):
        was_latched = self.s.safety.latched
        try:
            self.s.command(client, action)
        except Refused:
            return
        if (action == "reset" and was_latched) or action == "home":
            self._disarmed()

    @rule(client=st.sampled_from(CLIENTS), n=st.integers(1, 4), deadman=st.booleans(),
          estop=st.sampled_from([False, False, False, False, True]),
          mode=st.sampled_from([False, False, False, True]),
          axes=st.tuples(*[st.sampled_from([-1.0, -0.5, 0.0, 0.7, 1.0])] * 4))
    def samples(self, client, n, deadman, estop, mode, axes):
        s = self.s
        before = s.joints.copy()
        operator_before = s.operator
        stale_before = s.safety.stale
        batch = []
        for i in range(n):
            self.seq[client] = max(self.seq[client], s.safety.seq if client == s.operator else 0) + 1
            last = i == n - 1
            batch.append(pad_sample(self.seq[client], deadman if last else True, estop and last,
                                    (M.mode,) if mode and last else (), axes=axes))
        self.interrupted = False
        stepped = s.samples(client, batch, self.now)
        after = s.joints
        moved = not np.array_equal(before, after)
        if self.interrupted:
            self._disarmed()  # a hold disarms (R11), a latch needs a reset that disarms
        if moved:
            assert not self.interrupted, "a step computed before a latch or hold moved the arm"
            assert stepped
            assert client == operator_before, "only the operator's samples move the arm"
            assert not s.safety.latched and deadman and not estop, "moved while it must hold"
            assert not stale_before, "moved on the sample that ended a stale link"
            assert self.released_since_disarm, "moved without a fresh deadman press"
            limit = self.robot.max_velocity * TeleopConfig().max_dt + 1e-9
            assert np.all(np.abs(after - before) <= limit), "a joint stepped past its speed limit"
        if client == operator_before and stepped:
            if mode:
                self._disarmed()
            if not deadman:
                self.released_since_disarm = True

    @invariant()
    def latched_is_always_reported_as_estop(self):
        state = self.s.state()
        if self.s.safety.latched:
            assert state.status == "estop" and state.estop
        assert np.all(state.joints >= self.robot.lower - 1e-12)
        assert np.all(state.joints <= self.robot.upper + 1e-12)


TestSessionRules = SessionRules.TestCase
TestSessionRules.settings = settings(max_examples=examples(60), stateful_step_count=40,
                                     suppress_health_check=[HealthCheck.too_slow])


def test_a_restart_comes_back_latched_and_still():
    robot = paper_robot()
    joints = (6.0, 0.3, -0.2, 0.4, 0.6, 0.1)
    s = TeleopSession(robot, saved=SavedState("pressed before the restart", joints))
    assert s.state().status == "estop"
    s.claim("op", 0.0)
    s.samples("op", [pad_sample(1)], 0.01)
    s.samples("op", [pad_sample(2, deadman=True, axes=(1, 0, 0, 0))], 0.02)
    np.testing.assert_array_equal(s.joints, joints)
    assert "pressed before the restart" in s.state().message


@pytest.mark.parametrize("edge", ["mode", "faster", "home"])
def test_a_change_with_the_deadman_held_holds_until_a_fresh_press(edge):
    robot = paper_robot()
    s = TeleopSession(robot, saved=SavedState(None, robot.home))
    s.claim("op", 0.0)
    t, seq = 0.0, 0
    for deadman in (False, True, True, True):
        t, seq = t + 0.016, seq + 1
        s.samples("op", [pad_sample(seq, deadman, axes=(0.8, 0, 0, 0))], t)
    assert s.state().status in ("moving", "joint_speed_limit")
    t, seq = t + 0.016, seq + 1
    s.samples("op", [pad_sample(seq, True, pressed=(EDGE_BUTTONS[edge],), axes=(1, 1, 1, 1))], t)
    # A controlled stop: the arm brakes to where the stop that began ends, and stays there.
    rest = s.state().stop_joints.copy()
    joints = [s.joints.copy()]
    for _ in range(60):
        t, seq = t + 0.016, seq + 1
        s.samples("op", [pad_sample(seq, True, axes=(1, 1, 1, 1))], t)
        np.testing.assert_array_equal(s.state().stop_joints, rest)
        joints.append(s.joints.copy())
    np.testing.assert_allclose(joints[-1], rest, atol=1e-9)
    travel = np.abs(np.asarray(joints) - rest).max(axis=1)
    assert np.all(np.diff(travel) <= 1e-12)  # ever closer to the rest pose, never past it
    state = s.state()
    assert state.status == "deadman_released" and state.needs_rearm
    assert "release and press" in state.message


@pytest.mark.parametrize("mode", ["rate", "absolute"])
@pytest.mark.parametrize("interrupt", ["latch", "hold"])
def test_a_step_computed_before_a_latch_or_hold_never_reaches_the_arm(monkeypatch, mode, interrupt):
    """R10: the reader latches (or the watchdog holds) while the step's solve runs."""
    robot = paper_robot()
    s = TeleopSession(robot, saved=SavedState(None, robot.home, mode))
    s.claim("op", 0.0)
    t, seq = 0.0, 0
    for deadman in (False, True, True):
        t, seq = t + 0.016, seq + 1
        s.samples("op", [pad_sample(seq, deadman, axes=(0.8, 0.3, 0, 0))], t)
    assert s.state().status in ("moving", "joint_speed_limit")
    before, solve = s.joints.copy(), ik.solve

    solves = []

    def interrupted(*args, **kwargs):
        s.safety.estop.latch("pressed during the solve") if interrupt == "latch" \
            else s.safety.estop.hold()
        solves.append(1)
        return solve(*args, **kwargs)

    monkeypatch.setattr(ik, "solve", interrupted)
    rest = None
    for k in range(3):
        t, seq = t + 0.016, seq + 1
        s.samples("op", [pad_sample(seq, True, axes=(0.7 - 0.1 * k, 0.3, 0, 0))], t)
        # The arm only brakes (a stop is always allowed): the stop that began at the first
        # interruption goes on, and no later step's answer replaces it.
        rest = s.output.rest_joints() if rest is None else rest
        np.testing.assert_array_equal(s.output.rest_joints(), rest)
        assert s.output.stopping or s.output.state.resting
    assert not np.array_equal(rest, before)  # the arm was moving: it brakes past `before`
    assert solves, "the steps solved (and were interrupted)"
    for _ in range(120):  # the stop goes on and ends; the arm stays held
        t, seq = t + 0.016, seq + 1
        s.samples("op", [pad_sample(seq, True, axes=(0.7, 0.3, 0, 0))], t)
    np.testing.assert_allclose(s.joints, rest, atol=1e-9)
    state = s.state()
    assert state.status == ("estop" if interrupt == "latch" else "deadman_released")


def test_pad1_drives_while_fresh_and_a_change_of_hands_forgets_it():
    """R14, directed: the operator's pad-1 sample counts for `stale_after` s, and not for the
    client that displaces it, even while it is fresh (pad 1 does not keep the link alive)."""
    s = Safety(M, SafetyConfig(STALE, TAKEOVER, HOME))
    s.claim("alice", 0.0)
    s.sample("alice", pad_sample(1), 0.0)
    orientation = pad_sample(2, pad=1, axes=(0.5, 0.0, 0.0, 0.0))
    assert s.sample("alice", orientation, 2.3)
    assert s.pad1(2.3 + STALE) == orientation and s.pad1(2.31 + STALE) is None
    assert s.claim("bob", 2.4) == (Claim.DISPLACED, "alice")
    assert s.pad1(2.4) is None


def test_homing_ends_only_at_home_and_a_latch_ends_it_first():
    """R15, directed: near home is not home; a latch (from any thread) stops homing, so a later
    arrival ends nothing."""
    s = Safety(M, SafetyConfig(STALE, TAKEOVER, HOME))
    s.claim("op", 0.0)
    s.home("op")
    assert not s.homed((HOME[0] + 1e-3, *HOME[1:])) and s.homing
    assert s.homed(HOME) and not s.homing
    s.home("op")
    s.estop.latch("another thread")
    assert not s.homing and not s.homed(HOME)


@pytest.mark.parametrize("fault", [OSError(5, "Input/output error"),
                                   RuntimeError("a bug in the store")])
def test_a_latch_whose_write_fails_in_any_way_still_latches_and_its_reset_is_refused(fault):
    """R13 for any failure of the durable hook, not only the disk's own: a bug in the store
    used to escape `latch()` before the reason was set, so that press was lost."""
    def failing(_reason):
        raise fault

    estop = EstopLatch(durable=failing)
    assert estop.latch("e-stop pressed by op") is True
    assert estop.reason == ("e-stop pressed by op; the safety state can no longer be kept "
                            f"({type(fault).__name__}: {fault})")
    with pytest.raises(Refused) as refused:
        estop.clear()
    assert refused.value.code == "internal" and estop.latched


def test_a_latch_is_in_force_while_its_write_hangs_and_permits_never_waits_for_it():
    """R9 against a disk that does not answer: the latch used to write under the lock that
    `permits` takes, so the control thread waited for the disk and the arm got no step, braking
    or not. Now every step is refused from the moment the latch is asked, `permits` answers
    while the write hangs, and the latch shows only once written (R13)."""
    writing, answer = threading.Event(), threading.Event()

    def silent(_reason):
        writing.set()
        assert answer.wait(30)

    estop = EstopLatch(durable=silent)
    ticket = estop.ticket()
    assert estop.permits(ticket)
    latcher = threading.Thread(target=estop.latch, args=("e-stop pressed by op",))
    latcher.start()
    try:
        assert writing.wait(10)
        assert not estop.permits(ticket) and not estop.permits(estop.ticket())
        assert estop.in_force and not estop.latched  # refused at once, shown once on disk
        assert latcher.is_alive()  # permits answered with the write still hanging
    finally:
        answer.set()
        latcher.join(10)
    assert estop.latched and estop.reason == "e-stop pressed by op"
    assert not estop.permits(estop.ticket())
