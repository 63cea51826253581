"""The teleop session: the server-side owner of the target, the joints, the mode and the safety.

The browser is an input device; everything that decides whether the arm moves is here:
- deadman: motion only while button 4 is held; after a stale link or an e-stop reset it must be
  released and pressed again (re-armed) before motion resumes;
- watchdog: no fresh sample for `stale_after` s -> hold, status "stale" (see `check_watchdog`);
- sequence numbers: a sample not newer than the last one is dropped;
- e-stop: latched by button or command, cleared only by an explicit reset with the button up;
- joint-step limit: per sample a joint moves at most max_velocity * dt, so a far IK answer is
  approached smoothly over several samples, never jumped to; in rate mode the target itself is
  slowed to what the arm achieves, so it never runs ahead of the arm;
- workspace: a target outside the reachable set is held at the last reachable target (the
  boundary) and reported; the joints only ever move towards an IK answer that reached its target;
- continuity: in rate mode an IK answer on another branch (further than max_branch_jump seconds
  of joint motion) is refused like an unreachable target, so the arm never swings across its
  workspace to follow a small stick motion.
Nothing here knows HTTP or websockets: callers pass parsed samples and a monotonic `now`.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from app import ik
from app.ik import SolveOptions
from app.pose import Target, matrix_to_rpy, pose_dict, rotation_exp, rpy_to_matrix
from app.robot import Robot
from app.teleop.mapping import (
    MODES,
    SPEEDS,
    Command,
    PadMapping,
    Sample,
    absolute_command,
    button_edges,
    rate_command,
)
from app.teleop.workspace import Workspace

ACTIONS = ("home", "estop", "reset", "mode", "speed", "release", "take")


@dataclass(frozen=True)
class TeleopConfig:
    mapping: PadMapping = field(default_factory=PadMapping)
    stale_after: float = 0.25  # s without a fresh sample -> hold, "stale"
    default_dt: float = 1 / 60  # s, the first sample's step
    max_dt: float = 0.05  # s: one sample never carries more than this much motion
    solve_budget: float = 0.004  # s per sample at most: a 60 Hz loop has 16 ms in all
    min_solve_budget: float = 0.001  # s: and at least this, however fast samples come
    # Rate mode moves the target a little per sample, so an IK answer further than this (in
    # seconds of motion at joint speed limits) is a jump to another branch and is refused.
    max_branch_jump: float = 0.25
    tolerance_position: float = 1e-4
    tolerance_orientation: float = 1e-3


class TeleopSession:
    """One arm, one operator at a time; every method is thread-safe and returns a state dict."""

    def __init__(self, robot: Robot, config: TeleopConfig | None = None) -> None:
        self.robot = robot
        self.config = config or TeleopConfig()
        self.workspace = Workspace.of(robot)
        self._lock = threading.Lock()
        home = np.array(robot.home)
        self.joints = home.copy()
        self.goal = home.copy()  # the last IK answer the joints are moving towards
        self.target = Target.of_pose(robot.fk(home))
        self.mode, self.speed = "rate", "normal"
        self.estop = False
        self.armed = True
        self.homing = False
        self.operator: str | None = None
        self.status, self.message = "no_operator", "waiting for an operator"
        self.seq = -1
        self.last_sample_at: float | None = None
        self.stale = False
        self.deadman = False
        self._pad0: Sample | None = None
        self._pad1: Sample | None = None
        self._pad1_at = -math.inf
        self._sample_times: deque[float] = deque(maxlen=2048)
        self.solve_time_ms = 0.0
        self.client_time: float | None = None

    # ----- roles -------------------------------------------------------------------------------
    def claim(self, operator: str) -> bool:
        """Take control if nobody holds it; motion needs a fresh deadman press."""
        with self._lock:
            if self.operator not in (None, operator):
                return False
            if self.operator is None:
                self.operator, self.armed, self.seq = operator, False, -1
                self.last_sample_at, self._pad0, self._pad1 = None, None, None
                self._set("holding", "operator connected: hold the deadman (LB) to move")
            return True

    def release(self, operator: str) -> dict | None:
        """The operator left or gave up control: hold where the arm is."""
        with self._lock:
            if self.operator != operator:
                return None
            self.operator, self.deadman = None, False
            self._hold_here()
            self._set("no_operator", "control released: the arm holds")
            return self._state()

    # ----- inputs ------------------------------------------------------------------------------
    def handle_sample(self, sample: Sample, now: float) -> dict | None:
        """Apply one gamepad sample; None when it is dropped (older than the last one)."""
        with self._lock:
            if sample.seq <= self.seq:
                return None
            self.seq = sample.seq
            self.client_time = sample.client_time
            if sample.pad == 1:
                self._pad1, self._pad1_at = sample, now
                return None
            dt = self.config.default_dt if self.last_sample_at is None else \
                min(max(now - self.last_sample_at, 0.0), self.config.max_dt)
            self.last_sample_at = now
            self._sample_times.append(now)
            was_stale, self.stale = self.stale, False
            if was_stale:
                self.armed = False
            previous, self._pad0 = self._pad0, sample
            self._step(sample, previous, now, dt)
            return self._state()

    def handle_command(self, action: str, value: object = None) -> dict:
        """Console buttons: home, estop, reset, mode (rate|absolute), speed (slow|normal|fast)."""
        with self._lock:
            if action == "estop":
                self._latch_estop("e-stop pressed on the console")
            elif action == "reset":
                self._reset_estop(self._pad0 is not None
                                  and self._pad0.button(self.config.mapping.estop))
            elif action == "home":
                self.homing = True
                self._set("homing", "homing: hold the deadman to move")
            elif action == "mode":
                if value not in MODES:
                    raise ValueError(f"mode must be one of {list(MODES)}")
                self._switch_mode(str(value))
            elif action == "speed":
                if value not in SPEEDS:
                    raise ValueError(f"speed must be one of {list(SPEEDS)}")
                self.speed = str(value)
            else:
                raise ValueError(f"unknown action {action!r}; use one of {list(ACTIONS)}")
            return self._state()

    def check_watchdog(self, now: float) -> dict | None:
        """Called periodically: a state when the link just went stale, else None."""
        with self._lock:
            if self.operator is None or self.stale or self.last_sample_at is None:
                return None
            if now - self.last_sample_at <= self.config.stale_after:
                return None
            self.stale, self.deadman = True, False
            self._hold_here()
            self._set("stale", f"no gamepad sample for {1000 * self.config.stale_after:.0f} ms: "
                               "holding (press the deadman again to resume)")
            return self._state()

    def state(self) -> dict:
        with self._lock:
            return self._state()

    # ----- the control step --------------------------------------------------------------------
    def _step(self, sample: Sample, previous: Sample | None, now: float, dt: float) -> None:
        m = self.config.mapping
        edges = button_edges(m, sample, previous)
        self._apply_edges(edges, sample)
        if sample.button(m.estop):
            self._latch_estop("e-stop button pressed")
        self.deadman = sample.button(m.deadman)
        if self.estop:
            return self._set("estop", "e-stop latched: release it, then reset (Start) to resume")
        if not self.deadman:
            self.armed = True
            return self._set("deadman_released", "hold the deadman (LB) to move")
        if not self.armed:
            return self._set("deadman_released", "release and press the deadman again to resume")
        pad1 = self._pad1 if now - self._pad1_at <= self.config.stale_after else None
        if self.homing:
            return self._home_step(dt)
        if self.mode == "rate":
            cmd = rate_command(m, sample, pad1, self.speed)
        else:
            cmd = absolute_command(m, sample, pad1)
        self._move(cmd, dt)

    def _apply_edges(self, edges: frozenset[str], sample: Sample) -> None:
        if "reset" in edges:
            self._reset_estop(sample.button(self.config.mapping.estop))
        if "mode" in edges:
            self._switch_mode("absolute" if self.mode == "rate" else "rate")
        if "slower" in edges or "faster" in edges:
            i = SPEEDS.index(self.speed) + ("faster" in edges) - ("slower" in edges)
            self.speed = SPEEDS[min(max(i, 0), len(SPEEDS) - 1)]
        if "home" in edges:
            self.homing = True

    def _hold_here(self) -> None:
        """Stop where the arm is: the goal and the target become its current joints and pose."""
        self.goal = self.joints.copy()
        self.target = Target.of_pose(self.robot.fk(self.joints))

    def _switch_mode(self, mode: str) -> None:
        """A new mode starts from where the arm is, not from where the old one was heading."""
        if mode != self.mode:
            self.mode = mode
            self._hold_here()

    def _home_step(self, dt: float) -> None:
        self.goal = np.array(self.robot.home)
        self.target = Target.of_pose(self.robot.fk(self.goal))
        if self._approach(dt):
            self._set("homing", "homing")
        else:
            self.homing = False
            self._set("holding", "at home")

    def _move(self, cmd: Command, dt: float) -> None:
        proposed, clamped = self._propose(cmd, dt)
        moved_target = not (np.allclose(proposed.position, self.target.position, atol=1e-12)
                            and np.allclose(proposed.rotation, self.target.rotation, atol=1e-12))
        status, message = "holding", ""
        if moved_target:
            self.solve_time_ms = 0.0
            result = self._solve(proposed, dt)
            jump = float(np.max(np.abs(result.joints - self.joints) / self.robot.max_velocity))
            if result.reached and (self.mode == "absolute" or jump <= self.config.max_branch_jump):
                status = "workspace_limit" if clamped else "moving"
                message = "target held at the workspace boundary" if clamped else ""
                if self.mode == "rate":
                    proposed, result, slowed = self._slow_down(proposed, result, dt)
                    if slowed:
                        status = "joint_speed_limit"
                        message = "slowed down to the joint speed limits (near a singularity?)"
                self.goal, self.target = result.joints, proposed
            elif result.reached:
                status = "unreachable"
                message = (f"the next IK solution is on another branch ({jump:.1f} s away at joint "
                           "speed limits): target held, back off or switch to absolute mode")
            else:
                status = "unreachable"
                message = ("target outside the reachable workspace: held at the last reachable "
                           "pose")
        if self._approach(dt):
            status, message = "joint_speed_limit", "approaching the IK answer at joint speed limits"
        self._set(status, message)

    def _solve(self, target: Target, dt: float) -> ik.IKResult:
        """Warm-started dpso from the current joints; solve_time_ms sums this sample's solves."""
        result = ik.solve(self.robot, target, "dpso", SolveOptions(
            tolerance_position=self.config.tolerance_position,
            tolerance_orientation=self.config.tolerance_orientation,
            time_budget=self._solve_budget(dt), random_seed=max(self.seq, 0),
            seed_joints=self.joints))
        self.solve_time_ms += result.solve_time_ms
        return result

    def _slow_down(self, proposed: Target, result: ik.IKResult, dt: float
                   ) -> tuple[Target, ik.IKResult, bool]:
        """Rate mode: when this step would need joints faster than their limits, take only the
        fraction of the Cartesian step they allow, so the target stays on the commanded path
        and never runs ahead of the arm."""
        limit = self.robot.max_velocity * max(dt, 1e-3)
        ratio = float(np.max(np.abs(result.joints - self.joints) / limit))
        if ratio <= 1.0:
            return proposed, result, False
        partial = self.target.toward(proposed, 1.0 / ratio)
        slowed = self._solve(partial, dt)
        if not slowed.reached:
            return proposed, result, True
        return partial, slowed, True

    def _solve_budget(self, dt: float) -> float:
        """Half the sample interval, within [min_solve_budget, solve_budget]: an unreachable
        target must not make the session fall behind a fast sample stream."""
        return min(max(0.5 * dt, self.config.min_solve_budget), self.config.solve_budget)

    def _propose(self, cmd: Command, dt: float) -> tuple[Target, bool]:
        """The target this command asks for, clamped into the workspace's bounding shape."""
        R = self.target.rotation
        if cmd.absolute_xy is not None and cmd.absolute_rpy is not None:
            position = self.workspace.absolute_point(cmd.absolute_xy, self.target.position[2])
            roll = matrix_to_rpy(R)[0]
            pitch, yaw = cmd.absolute_rpy
            rotation = rpy_to_matrix([roll, pitch * math.pi / 2 * 0.99, yaw * math.pi])
        else:
            position = self.target.position + cmd.linear * dt
            rotation = rotation_exp(cmd.angular * dt) @ R
        position, clamped = self.workspace.clamp(position)
        return Target(position, rotation), clamped

    def _approach(self, dt: float) -> bool:
        """Move the joints towards the goal within max_velocity * dt; True when limited."""
        limit = self.robot.max_velocity * max(dt, 1e-3)
        delta = self.goal - self.joints
        limited = bool(np.any(np.abs(delta) > limit + 1e-12))
        self.joints = np.clip(self.joints + np.clip(delta, -limit, limit), self.robot.lower,
                              self.robot.upper)
        return limited

    # ----- safety and bookkeeping --------------------------------------------------------------
    def _latch_estop(self, why: str) -> None:
        if not self.estop:
            self.estop, self.homing = True, False
            self._hold_here()
            self._set("estop", why)

    def _reset_estop(self, button_held: bool) -> None:
        if not self.estop:
            return
        if button_held:
            self._set("estop", "release the e-stop button before resetting")
            return
        self.estop, self.armed = False, False
        self._set("holding", "e-stop reset: press the deadman to move")

    def _set(self, status: str, message: str) -> None:
        self.status, self.message = status, message

    def _sample_rate(self) -> float:
        times = self._sample_times
        if len(times) < 2:
            return 0.0
        recent = [t for t in times if times[-1] - t <= 1.0]
        span = recent[-1] - recent[0]
        return (len(recent) - 1) / span if span > 0 else 0.0

    def _state(self) -> dict:
        T = self.robot.fk(self.joints)
        pos_err, ori_err = self.target.errors(T)
        return {
            "type": "state", "seq": self.seq, "joints": self.joints.tolist(),
            "target": self.target.as_dict(),
            "pose": pose_dict(T),
            "reached": bool(pos_err <= self.config.tolerance_position
                            and ori_err <= self.config.tolerance_orientation),
            "position_error": pos_err, "orientation_error": ori_err,
            "solve_time_ms": self.solve_time_ms, "status": self.status, "message": self.message,
            "mode": self.mode, "speed": self.speed, "deadman": self.deadman, "estop": self.estop,
            "operator": self.operator, "sample_rate": round(self._sample_rate(), 1),
            "client_time": self.client_time,
        }
