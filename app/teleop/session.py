"""The teleop session: what the operator asks, turned into bounded joint steps under the safety rules.

Layers, each knowing nothing of the ones above it:
- `safety.Safety` decides whether the arm may move this step (e-stop, deadman, watchdog, control);
- `mapping` turns the newest pad sample into a command (velocities, or an absolute pose);
  `motion.shaping` ramps rate mode's velocities so the joints can follow them (slowed near
  singularities and where the joints' speeds would not allow them, before the ramp);
- `motion`: the mode's policy (rate, absolute, home) turns the command into an outcome (the goal
  joints, the target, the status) under the motion limits (workspace clamp, branch guard and lag
  rule, joint speed slow-down), with one IK deadline per step;
- `motion.output`: the jerk-limited output stage between the goal and the arm: the commanded
  joint state within every joint's velocity, acceleration and jerk limits;
- here: the wiring (safety's verdict -> the mode's policy, with the limits it applies -> the
  output stage -> the arm), one commanded state of the arm (`arm.Arm`) per control step, and
  the status the motion layer keeps between steps;
- a step the safety rules do not allow drops the goal: the arm makes a controlled stop
  (IEC 60204-1 category 2; an e-stop latch: at the maximum deceleration), which goes on at the
  control loop's ticks when no samples come, and the target becomes its pose at rest (so a new
  mode or a fresh deadman press starts from there). An arm that cannot follow latches.
- with a cell (`clearance`), the rate steps' limits include the avoidance (`ClearanceLimit`: it
  judges the goal and the arm's own motion, the output stage's next state and its controlled
  stop, forecast by `motion.forecast`), and absolute mode and homing take a goal only when the
  output stage's trajectory to it is clear (`ClearPath`: else the target is held at the last
  clear pose); and in every mode a step is commanded only when the controlled stop from the
  state after it is clear (`StopCheck`: else the arm brakes along the stop checked a step
  earlier), so every stop, from every commanded state, is clear.
Not thread-safe, by design: the control loop (`teleop.control`) is the one thread that calls it.
Nothing here knows HTTP or websockets; callers pass parsed samples and a monotonic `now`.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from app.cell import CellClearance
from app.pose import Target
from app.robot import Robot
from app.teleop.arm import Arm, SimulatedArm
from app.teleop.faults import Seams
from app.teleop.mapping import Sample, absolute_command, rate_command
from app.teleop.motion.forecast import FeedForward
from app.teleop.motion.hysteresis import StatusMemory, at_speed_limits
from app.teleop.motion.limits import (
    SLOWED,
    BranchGuard,
    ClearanceLimit,
    ClearPath,
    JointSpeedSlowDown,
    LagRule,
    StepContext,
    StopCheck,
)
from app.teleop.motion.limits.clearance import Band, describe
from app.teleop.motion.limits.singularity import SingularitySlowDown, scaled
from app.teleop.motion.outcome import HOLDING, MOVING, Outcome, Status
from app.teleop.motion.output import OutputStage
from app.teleop.motion.policies import AbsolutePolicy, HomePolicy, RatePolicy
from app.teleop.motion.shaping import CommandShaper
from app.teleop.motion.solver import StepSolver
from app.teleop.persistence import SavedState
from app.teleop.records import Clearance, TeleopConfig, TeleopState
from app.teleop.safety import (
    Change,
    Claim,
    EstopLatch,
    Hold,
    Safety,
    SafetyConfig,
    SafetyEvent,
    latched_start,
)
from app.teleop.workspace import Workspace

ACTIONS = ("home", "estop", "reset", "mode", "speed", "release", "take")
AT_HOME = Status("holding", "at home")
LATE = Status("holding", "held: a latch or hold came during this step")
STOPPING = "controlled stop: braking along the path to rest"
SETTLED = 1e-4  # m/s or rad/s: an arm slower than this on every joint has settled
# statuses a slow-down of the shaped stick outranks (motion.limits.limit.PRECEDENCE)
SHAPED = ("moving", "joint_speed_limit", "workspace_limit")
SPEED_LIMITED = 0.999  # of max_velocity: a commanded joint this fast is at its speed limit


class Late(Exception):
    """R10: the arm refused a step computed before the newest latch or hold."""


class TeleopSession:
    """One arm, one operator at a time."""

    def __init__(self, robot: Robot, config: TeleopConfig | None = None,
                 saved: SavedState | None = None, arm: Arm | None = None,
                 estop: EstopLatch | None = None, clearance: CellClearance | None = None) -> None:
        """`estop`: the latch shared with the other threads (safety R9); by default a private
        one latched as `saved` says. `clearance`: the arm in its cell (None: no cell)."""
        self.robot = robot
        self.config = c = config or TeleopConfig()
        self.workspace = Workspace.of(robot)
        # The motion limits, in the order they judge a rate step (see motion.limits.limit).
        guard, lag, joint_speed = BranchGuard(c.max_branch_jump), LagRule(), JointSpeedSlowDown()
        self.clearance = clearance
        # rate mode's feed-forward to the output stage (the avoidance forecasts with it)
        self._feed = FeedForward(robot)
        self._stops = None if clearance is None else StopCheck(
            clearance, Band(c.slow_distance, c.stop_distance))
        avoid: tuple[ClearanceLimit, ...] = () if clearance is None else (ClearanceLimit(
            clearance, c.slow_distance, c.stop_distance, self._feed, self._stops),)
        self._clear_path = None if clearance is None else ClearPath(clearance, c.stop_distance)
        self._rate = RatePolicy(self.workspace, (guard, joint_speed, *avoid, lag),
                                (guard, joint_speed, *avoid, lag))
        self._absolute, self._home = AbsolutePolicy(self.workspace), HomePolicy(robot)
        saved = saved or SavedState(latched_start("no saved safety state"), robot.home)
        self.arm = arm or SimulatedArm(robot, np.array(saved.joints))
        self.output = OutputStage(robot, self._inside(self.arm.measured()))
        # rate mode's stick, slowed near singularities and ramped as the joints can follow
        self._shaper = CommandShaper(robot, SingularitySlowDown(
            c.singularity_slow, c.singularity_stop, c.singularity_floor))
        self._now = 0.0  # the station's clock at the newest step (s)
        self.safety = Safety(c.mapping, SafetyConfig(c.stale_after, c.takeover_after, robot.home),
                             estop=estop or EstopLatch(saved.estop_reason), mode=saved.mode,
                             speed=saved.speed)
        self.safety.listeners.append(self._on_safety)
        self.seams = Seams()  # which part of a step runs now (the watchdog reads it)
        self._ticket = 0  # safety R10: the latch generation this step started under
        joints = self.arm.measured()
        self.goal = joints  # the IK answer the arm is stepping towards
        self.target = Target.of_pose(robot.fk(joints))
        self._status = HOLDING  # the motion layer's, when safety has nothing to say
        self._memory = StatusMemory()  # what the motion status keeps between steps
        self._held = True
        self._last_step_at: float | None = None
        self._sample_times: deque[float] = deque(maxlen=4096)
        self._solve_time_ms = 0.0
        self._client_time: float | None = None

    # ----- events (the safety rules decide; the session follows their events: `_on_safety`) ---
    def claim(self, client: str, now: float, take: bool = False) -> tuple[Claim, str | None]:
        """Safety R6 (`take`: asked by a take on an open link)."""
        return self.safety.claim(client, now, take)

    def release(self, client: str, disconnected: bool = False) -> bool:
        return self.safety.release(client, disconnected)

    def samples(self, client: str, batch: list[Sample], now: float,
                latches_seen: list[int] | None = None) -> bool:
        """Read every sample of a batch (R5: their safety content all counts); step once.
        `latches_seen[i]`: the latch count when sample i was read (safety R9)."""
        was_latched = self.safety.latched
        seen = latches_seen or [None] * len(batch)
        accepted = [s for s, k in zip(batch, seen, strict=True)
                    if self.safety.sample(client, s, now, k)]
        if not accepted:
            return False
        position = [s for s in accepted if s.pad == 0]
        self._client_time = accepted[-1].client_time
        self._sample_times.extend([now] * len(position))
        if position or self.safety.latched != was_latched:
            self._step(position[-1] if position else None, now)
            return True
        return False

    def command(self, client: str, action: str, value: object = None,
                latches_seen: int | None = None) -> None:
        """Console buttons; raises safety.Refused (read_only, estop_held, estop_relatched,
        bad_command, internal). `latches_seen`: the latch count when a reset was read."""
        s = self.safety
        if action == "estop":
            s.latch(f"e-stop pressed by {client}")
        elif action == "reset":
            s.reset(client, latches_seen)
        elif action == "home":
            s.home(client)
        elif action == "mode":
            s.set_mode(client, str(value))
        elif action == "speed":
            s.set_speed(client, str(value))
        else:
            raise ValueError(f"unknown action {action!r}")

    def tick(self, now: float) -> bool:
        """The watchdog (R4), and a stop under way braking on when no samples come, until the
        arm has settled where it stopped; True when the state changed (the link has just gone
        stale, or the arm moved)."""
        stale = self.safety.tick(now)
        if (self._held or self.safety.latched) and not self._settled():
            self._stop_step(self._dt(now))
            return True
        return stale

    def hold(self) -> None:
        """R8 after a fault (R12): the motion layer drops its goal; the latch does the rest."""
        self._held = False
        self._hold()

    def _on_safety(self, event: SafetyEvent) -> None:
        """Safety's events, on this thread: every hold stops the arm where it is (R8); a new
        operator's first step has the default length."""
        if isinstance(event, Hold):
            self._hold()
        elif event.change in (Change.GRANTED, Change.DISPLACED):
            self._last_step_at = None

    # ----- what the session reports ------------------------------------------------------------
    @property
    def joints(self) -> np.ndarray:
        return self.arm.measured()

    @property
    def operator(self) -> str | None:
        return self.safety.operator

    def state(self) -> TeleopState:
        s = self.safety
        generation = s.estop.generation  # read first: the state is at least this new
        with self.seams.part("the arm backend"):
            joints = self.arm.measured()
            velocities = self.arm.velocities()
        T = self.robot.fk(joints)
        pos_err, ori_err = self.target.errors(T)
        status, message = s.status() or (self._status.name, self._status.message)
        if self.output.stopping and self._held and status not in ("estop", "stale"):
            status, message = "stopping", STOPPING
        singularity = self.robot.singularity(joints)
        return TeleopState(
            seq=s.seq, joints=joints, target=self.target, pose=T,
            reached=pos_err <= self.config.tolerance_position
            and ori_err <= self.config.tolerance_orientation,
            position_error=pos_err, orientation_error=ori_err, solve_time_ms=self._solve_time_ms,
            status=status, message=message, mode=s.mode, speed=s.speed, deadman=s.deadman,
            estop=s.latched, estop_reason=s.estop_reason, needs_rearm=s.needs_rearm,
            operator=s.operator, sample_rate=round(self._sample_rate(), 1),
            client_time=self._client_time, manipulability=singularity.manipulability,
            min_singular_value=singularity.min_singular_value, generation=generation,
            velocities=velocities, time=self._now, stop_joints=self.output.rest_joints(),
            clearance=self._closest(joints))

    def _closest(self, joints: np.ndarray) -> Clearance | None:
        """The closest checked pair at `joints`, on every state (None: no cell)."""
        if self.clearance is None:
            return None
        pair = self.clearance.closest(joints)
        return Clearance(pair.distance, pair.link, pair.other)

    def snapshot(self) -> SavedState:
        """What must survive a restart (persistence.SavedState)."""
        s = self.safety
        return SavedState(s.estop_reason, tuple(self.arm.measured().tolist()), s.mode, s.speed)

    # ----- the control step --------------------------------------------------------------------
    def _dt(self, now: float) -> float:
        """This step's length (the default after a change of hands, never over max_dt)."""
        c = self.config
        dt = c.default_dt if self._last_step_at is None else \
            min(max(now - self._last_step_at, 0.0), c.max_dt)
        self._last_step_at, self._now = now, now
        return dt

    def _step(self, sample: Sample | None, now: float) -> None:
        c = self.config
        dt = self._dt(now)
        self._ticket = self.safety.estop.ticket()
        solver = StepSolver(self.robot, (c.tolerance_position, c.tolerance_orientation),
                            self._solve_budget(dt), max(self.safety.seq, 0), self.seams)
        try:
            self._drive(sample, now, dt, solver)
        finally:
            self._solve_time_ms = solver.solve_time_ms

    def _drive(self, sample: Sample | None, now: float, dt: float, solver: StepSolver) -> None:
        """Safety's verdict, then the mode's policy, then the arm."""
        verdict = self.safety.verdict()
        if sample is None or not verdict.go or (self.output.emergency and self.output.stopping):
            self._hold()
            if not verdict.go:
                self._status = Status(verdict.status, verdict.message)
            self._stop_step(dt)
            return
        if self.output.emergency:  # an e-stop that was reset: start again from where it rested
            self.output.reset(self.output.state.position)
        self._held = False
        pad1 = self.safety.pad1(now)
        try:
            if self.safety.homing:
                self._home_step(dt)
            else:
                self._move(sample, pad1, dt, solver)
        except Late:
            self._hold()
            self._status = LATE
            self._stop_step(dt)

    def _hold(self) -> None:
        """R8: a controlled stop: the goal becomes the joints where it brings the arm to rest,
        and the target their pose unless that is on the target (then the operator's target
        stays exact)."""
        if not self._held:
            self._held = True
            self._memory = StatusMemory()
            self._rest_goal()

    def _rest_goal(self) -> None:
        """The goal becomes the joints where a controlled stop now brings the arm to rest, the
        target their pose unless that is on the target (then the operator's target stays
        exact), and the stick ramps up again from rest."""
        self._shaper.reset()
        self._feed.last = None
        self.goal = self.output.rest_joints()
        T = self.robot.fk(self.goal)
        pos_err, ori_err = self.target.errors(T)
        if pos_err > self.config.tolerance_position \
                or ori_err > self.config.tolerance_orientation:
            self.target = Target.of_pose(T)

    def _home_step(self, dt: float) -> None:
        outcome = self._cleared(self._home.step(), self.goal, self.target)
        outcome = self._stoppable(outcome, self.goal, self.target, None, None, dt)
        self._memory = StatusMemory()
        if outcome.refused and not self.output.state.resting:  # no clear stop after the step
            self._brake_held(dt)
            self._status = outcome.status
            return
        self.goal, self.target = outcome.goal, outcome.target
        limited = self._arm_step(dt, None)
        with self.seams.part("the arm backend"):
            joints = self.arm.measured()
        if limited or outcome.status.name == "collision" or not self.output.state.resting \
                or not self.safety.homed(joints):
            self._status = outcome.status
        else:
            self._status = AT_HOME

    def _move(self, sample: Sample, pad1: Sample | None, dt: float, solver: StepSolver) -> None:
        s, m = self.safety, self.config.mapping
        with self.seams.part("the arm backend"):
            joints = self.arm.measured()
        ctx = StepContext(self.robot, joints, self.target, self.goal, dt, solver, self.output)
        rate = s.mode == "rate"
        if rate:
            cmd = self._shaper.step(rate_command(m, sample, pad1, s.speed), self.goal, dt)
            outcome = self._rate.step(cmd, ctx, self._memory)
        else:
            outcome = self._cleared(self._absolute.step(absolute_command(m, sample, pad1), ctx,
                                                        self._memory), ctx.goal, ctx.target)
        # The goal's feed-forward (a held target stands still: none)
        velocity, speeding = self._feed.of(self.target, outcome.target, outcome.goal, dt) \
            if rate and not outcome.refused else (None, None)
        if not outcome.refused:
            outcome = self._stoppable(outcome, ctx.goal, ctx.target, velocity, speeding, dt)
        if outcome.refused:
            velocity = speeding = None
        if outcome.refused and not self.output.state.resting:
            # The target is held while the arm moves: it stops as for a hold (a controlled stop
            # along its path, the target its rest pose) rather than chasing the held goal and
            # coming back to it. The steps after it brake on until the arm is near enough; a
            # stop the cell's avoidance began keeps saying so (the rest goal leads the braking
            # arm, so the lag rule refuses the steps after it too, with its own status).
            if not (self.output.stopping and self._status.name == "collision"):
                self._memory = self._memory.after(outcome.status, dt)
                self._status = self._memory.shown()
            self._brake_held(dt)
            return
        if rate and velocity is None:  # a target that stood still: the arm comes to rest at the goal
            self._shaper.reset()
        self._feed.last = velocity
        self.goal, self.target = outcome.goal, outcome.target
        self._memory = self._memory.after(outcome.status, dt)
        status = self._memory.shown()
        if rate and status.name in SHAPED:  # the shaper's own slow-downs, by PRECEDENCE
            if self._shaper.singular_scale < 1:
                status = scaled(self.robot.singularity(self.goal).min_singular_value,
                                self._shaper.singular_scale)
            elif self._shaper.slowed and status == MOVING:  # it aimed below the stick
                status = Status(SLOWED.status, SLOWED.text)
        if self._arm_step(dt, velocity, speeding):
            status = at_speed_limits(status, rate)
        elif status == HOLDING and not self.output.state.resting:  # on its way to the goal
            status = MOVING
        self._status = status

    def _cleared(self, outcome: Outcome, goal: np.ndarray, target: Target) -> Outcome:
        """The outcome, or the last clear goal and target held when the output stage's
        trajectory to its goal is not clear (absolute mode and homing, with a cell)."""
        if self._clear_path is None or np.array_equal(outcome.goal, goal):
            return outcome
        pair = self._clear_path.blocked(self.output.state, outcome.goal)
        if pair is None:
            return outcome
        return Outcome(goal, target, Status("collision", describe(
            pair, "target held at the last clear pose")))

    def _stoppable(self, outcome: Outcome, goal: np.ndarray, target: Target,
                   velocity: np.ndarray | None, speeding: np.ndarray | None, dt: float
                   ) -> Outcome:
        """With a cell, every mode: the outcome, or refused (the goal and target held, and the
        arm brakes along the stop checked a step earlier) when the step the output stage would
        take towards it, at the goal's `velocity` and `speeding`, leaves no clear controlled
        stop (rate mode's avoidance judged its own steps: asking again costs nothing)."""
        if self._stops is None or (self.output.state.resting
                                   and np.array_equal(outcome.goal, self.output.state.position)):
            return outcome
        pair = self._stops.after(self.output, outcome.goal, velocity, speeding, dt)
        if pair is None:
            return outcome
        return Outcome(goal, target, Status("collision", describe(
            pair, "braking to a stop (it could not stop clear otherwise)")), refused=True)

    def _arm_step(self, dt: float, goal_velocity: np.ndarray | None,
                  goal_acceleration: np.ndarray | None = None) -> bool:
        """One jerk-limited step of the arm towards the goal (True: a joint at its speed limit),
        unless a latch or hold came since this step began (safety R10: raises Late)."""
        if not self.safety.estop.permits(self._ticket):
            raise Late
        command = self.output.track(self.goal, goal_velocity, dt, goal_acceleration)
        with self.seams.part("the arm backend"):
            self.arm.follow(command, dt)
        self._check_following()
        return bool(np.any(np.abs(command.velocity) >= SPEED_LIMITED * self.robot.max_velocity))

    def _brake_held(self, dt: float) -> None:
        """A refused step while the arm moves: the controlled stop begun (its rest the goal)
        or followed on."""
        if not self.output.stopping:
            self._rest_goal()
        self._stop_step(dt)

    def _stop_step(self, dt: float) -> None:
        """One step of the stop under way (never refused: braking is always allowed): an e-stop
        while latched, else a controlled stop."""
        command = self.output.stop(dt, emergency=self.safety.estop.in_force)
        with self.seams.part("the arm backend"):
            self.arm.follow(command, dt)
        self._check_following()

    def _check_following(self) -> None:
        """An arm that cannot follow its commands latches the e-stop, naming the joint."""
        with self.seams.part("the arm backend"):
            error = self.arm.following_error()
        if error is not None:
            self.safety.latch(error.message)

    def _settled(self) -> bool:
        """The stop is over and the arm's servo has caught up with it."""
        if not self.output.state.resting:
            return False
        with self.seams.part("the arm backend"):
            return bool(np.all(np.abs(self.arm.velocities()) < SETTLED))

    def _inside(self, joints: np.ndarray) -> np.ndarray:
        """Measured joints (encoder noise included) inside the limits, for the output stage."""
        return np.minimum(np.maximum(joints, self.robot.lower), self.robot.upper)

    def _solve_budget(self, dt: float) -> float:
        """Half the step, within [min_solve_budget, solve_budget]: an unreachable target must
        not make the session fall behind a fast sample stream."""
        return min(max(0.5 * dt, self.config.min_solve_budget), self.config.solve_budget)

    def _sample_rate(self) -> float:
        """Position-pad samples per second over the last second (times are in order)."""
        times = self._sample_times
        while times and times[-1] - times[0] > 1.0:
            times.popleft()
        span = times[-1] - times[0] if len(times) > 1 else 0.0
        return (len(times) - 1) / span if span > 0 else 0.0
