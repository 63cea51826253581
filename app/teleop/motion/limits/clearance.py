"""Collision avoidance as a motion limit: each near pair's approach slowed to a stop, nothing else.

Per checked pair (a link capsule and an obstacle, or two links that are not neighbours) at
distance d, the speed at which they close along their closest direction is kept under
MAX_APPROACH * (d - stop) / (slow - stop) inside the band [stop_distance, slow_distance]: full
speed at the band's edge, zero at stop_distance, which the distance then nears but never
crosses (it decays like an exponential: one step never takes more than KEEP of what is left).
Motion sideways or away changes no pair's distance for the worse and is not slowed: unlike one
speed scale for the whole arm (MoveIt Servo's), the step is corrected only along what approaches.

How a rate step is corrected: the step is a twist of the target (position and rotation); each
pair's approach is linear in it near the arm's joints (its normal through the link point's
Jacobian and the tool Jacobian's inverse), so the twist is projected onto the allowed approaches
(weighted to correct by translation first: the orientation the operator asked is kept where it
can be), solved again on the arm's branch, and measured again: what the linear model missed (a
curved obstacle, a pair that was not near yet) is corrected from the new answer's own pairs, a
few times. The straight joint path of the step is swept (`CellClearance.sweep`), so a fast step
cannot pass through a thin wall between two configurations that are both clear: a step that
dips is shortened to where the sweep stopped. A step that cannot be made to keep the rules is
refused (held), with status `collision` naming the pair.

The arm follows the jerk-limited output stage, not the goal: it lags the goal and brakes at its
acceleration limits, so a goal braked inside the band faster than the arm can brake would be
overrun. The step is therefore judged on the arm's own motion too (`motion.forecast`): the
output stage's state after it, and the controlled stop from that state (the trajectory the
braking arm follows, sampled: a straight joint line where the stop is phase-synchronised, a
curve where it is only time-synchronised). Every step keeps that stop clear (its rest no closer
than the stop distance, or than the rest before it; the whole stop and the step's own path
swept), so from every commanded state there is a clear stop: a step that would break this is
shortened along its approach (the longest such step, so the goal stays ahead of the braking arm)
or, failing that, refused, and the session brakes along the stop checked one step earlier. The
band itself counts from each pair's distance at the arm or, closer, at its rest pose: where a
braking arm will get anyway. What a step may miss by (TOLERANCE) and the stop's sweep slack are
allowed relative to the state before it, so near the stop distance they would add up step after
step (a 10,000-path run crept 1.7 mm in): no after-state, stop or rest may come nearer than
stop_distance less HARD_FLOOR, whatever the states before it. Absolute mode and homing
(`ClearPath`) sweep the stage's own trajectory to the goal, sampled. And in every mode the
session asks `StopCheck` once more of the step it commands (a step the avoidance did not judge:
a target standing still, absolute mode, homing): a stop leaves the trajectory to the goal, so
each step is taken only when the stop from the state after it is clear (else the arm brakes
along the stop checked a step earlier). An e-stop (each joint braking on its own, harder) is
not judged against the cell.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from itertools import pairwise

import numpy as np

from app.cell import CellClearance, Closest
from app.pose import Target, rotation_exp, rotation_log
from app.robot import Robot
from app.teleop.motion.forecast import FeedForward, Forecast
from app.teleop.motion.limits.limit import Limit, Note, Step, StepContext
from app.teleop.motion.outcome import Status
from app.teleop.motion.output import JointState, OutputStage

MAX_APPROACH = 1.0  # m/s of approach allowed at slow_distance, falling to 0 at stop_distance
KEEP = 0.5  # one step closes at most this fraction of a pair's distance beyond stop_distance
# m: the swept path must keep stop_distance less this (the sweep's own tolerance); a step's goal
# or its stop's rest may end this far under stop_distance (rounding at the wall, never more)
SLACK = 5e-4
# m: the stop's path, where the braking arm's states lie, is swept with its least distance less
# this (the sweep's own tolerance)
STOP_SWEEP_SLACK = 5e-4
TOLERANCE = 1e-4  # m a corrected step may miss its allowed distance by
# m under stop_distance that no state of the arm may come (its after-states, its stops' states
# and rests): the TOLERANCE a step may miss by, and the sweep's own slack, must not add up step
# after step while the arm works just inside stop_distance less SLACK
HARD_FLOOR = 9e-4
ORIENTATION_WEIGHT = 0.01  # the projection's weight on rotation against translation (m^2/rad^2)
TRIES = 4  # solves a step may spend on being corrected
DAMPING = 1e-3  # of the tool Jacobian's inverse near a singularity
# halvings of the approach kept, searching the longest step the arm can still stop clear after
BISECTIONS = 3


def describe(pair: Closest, what: str) -> str:
    """The operator's message: which link, how far from what, and what was done."""
    where = f"{pair.distance:.2f} m from" if pair.distance > 0 else "touching"
    return f"{pair.link} {where} {pair.other}: {what}"


@dataclass(frozen=True)
class Band:
    """The avoidance band: slowing from `slow` (m) down to a stop at `stop` (m)."""

    slow: float
    stop: float

    @property
    def hard(self) -> float:
        """m: the hard floor, stop less HARD_FLOOR, that no after-state, stop or rest crosses."""
        return self.stop - HARD_FLOOR

    def floor(self, before: float, dt: float) -> float:
        """The least distance a pair `before` m apart may have after a step of `dt` s."""
        if before <= self.stop:
            return before
        d = min(before, self.slow)
        speed = MAX_APPROACH * (d - self.stop) / (self.slow - self.stop)
        return d - min(speed * dt, KEEP * (d - self.stop))

    def keeps(self, before: float, after: float, dt: float) -> bool:
        """Whether a pair going from `before` to `after` m in a step keeps the band's rule."""
        return after >= self.floor(before, dt) - TOLERANCE and (
            after >= self.stop - SLACK or after >= before)



def stop_floor(band: Band, now: float) -> float:
    """The least distance (m) a pair `now` m apart may come to along the arm's motion and its
    stop: stop_distance less SLACK; nearer than that already, TOLERANCE less than now but never
    under the hard floor (stop_distance less HARD_FLOOR); under the hard floor already (a
    start there), no nearer at all."""
    if now < band.hard:
        return now
    return min(band.stop - SLACK, max(now - TOLERANCE, band.hard))


def swept_margin(stop: float, nearest: float) -> float:
    """The margin a step's swept path must keep, from the nearest pair's distance before it."""
    return min(stop, nearest) - SLACK


def _key(pair: Closest) -> tuple[str, str]:
    return pair.link, pair.other


class Geometry:
    """How a pair's distance changes with the target's twist at joints q (linearised)."""

    def __init__(self, robot: Robot, clearance: CellClearance, q: np.ndarray) -> None:
        self.robot = robot
        self._index = {j.name: i for i, j in enumerate(robot.joints)}
        self._links = {c.link for c in clearance.capsules}
        frames = robot.frames(q)
        self._axes = frames[:-1, :3, 2] * np.array([-1.0 if j.flip else 1.0
                                                    for j in robot.joints])[:, None]
        self._origins = frames[:-1, :3, 3]
        self._revolute = np.array([j.kind == "revolute" for j in robot.joints])
        J = robot.jacobian(q)
        # c = J^-T g, damped: the twist direction along which the pair's distance grows.
        self._inverse_t = J @ np.linalg.inv(J.T @ J + DAMPING**2 * np.eye(robot.dof))

    def _point_jacobian(self, link: str, x: np.ndarray) -> np.ndarray:
        """(3, dof): the velocity of point x fixed to `link`'s capsule per joint velocity."""
        m = self._index[link] + 1  # the joints up to the link's own move it
        a, r = self._axes[:m], x - self._origins[:m]
        turned = np.column_stack([a[:, 1] * r[:, 2] - a[:, 2] * r[:, 1],
                                  a[:, 2] * r[:, 0] - a[:, 0] * r[:, 2],
                                  a[:, 0] * r[:, 1] - a[:, 1] * r[:, 0]])
        Jp = np.zeros((3, self.robot.dof))
        Jp[:, :m] = np.where(self._revolute[:m, None], turned, a).T
        return Jp

    def growth(self, pair: Closest) -> np.ndarray:
        """(6,): the distance's rate of change per unit of twist (dp, dtheta)."""
        n = pair.normal
        g = -(n @ self._point_jacobian(pair.link, pair.link_point))
        if pair.other in self._links:
            g += n @ self._point_jacobian(pair.other, pair.other_point)
        return self._inverse_t @ g


def _twist(start: Target, end: Target) -> np.ndarray:
    rot = np.zeros(3) if start.rotation is None or end.rotation is None else \
        rotation_log(end.rotation @ start.rotation.T)
    return np.concatenate([end.position - start.position, rot])


def _moved(start: Target, twist: np.ndarray) -> Target:
    rotation = None if start.rotation is None else rotation_exp(twist[3:]) @ start.rotation
    return Target(start.position + twist[:3], rotation)


WEIGHT = np.array([1.0, 1.0, 1.0, ORIENTATION_WEIGHT, ORIENTATION_WEIGHT, ORIENTATION_WEIGHT])


def _along(twist: np.ndarray, growth: np.ndarray) -> np.ndarray:
    """The part of the twist that closes a pair whose distance grows by `growth` . twist (in
    the WEIGHT metric), or the whole twist where none does (the arm's own momentum closes it)."""
    closing = growth @ twist
    norm = growth @ (WEIGHT * growth)
    return closing / norm * (WEIGHT * growth) if closing < 0 and norm > 1e-12 else twist


def _project(twist: np.ndarray, rows: list[tuple[np.ndarray, float]]) -> np.ndarray:
    """The twist moved least (in the WEIGHT metric) so that every row's growth . twist >= its
    least growth: a few cyclic projections onto each half-space in turn."""
    for _ in range(3):
        for c, least in rows:
            short = least - c @ twist
            norm = c @ (WEIGHT * c)
            if short > 0 and norm > 1e-12:
                twist = twist + short / norm * (WEIGHT * c)
    return twist


class StopCheck:
    """Whether the arm, after the step the session is about to command, can still make a
    controlled stop that keeps clear. Rate mode's avoidance asks it of each step it tries; the
    session asks it once more of the step it commands, in every mode (a step the avoidance
    did not see: a target standing still, absolute mode, homing). Answers are kept for the
    commanded state they start from, so asking again for a judged step costs nothing."""

    def __init__(self, clearance: CellClearance, band: Band) -> None:
        self.clearance, self.band = clearance, band
        self.forecast = Forecast(clearance.robot)
        # the state the answers start from, its bounds, and the answers per step asked
        self._seen: tuple[JointState, float, tuple[dict[tuple[str, str], float], float],
                          dict[tuple, Closest | None]] | None = None

    def after(self, motion: OutputStage, goal: np.ndarray, velocity: np.ndarray | None,
              acceleration: np.ndarray | None, dt: float) -> Closest | None:
        """The pair that `motion`'s next step towards `goal` (at the goal's `velocity` and
        `acceleration`, as `OutputStage.track` takes them), then a controlled stop, would bring
        too close; None when the arm can take that step and still stop clear."""
        state = motion.state
        if self._seen is None or self._seen[0] is not state or self._seen[1] != dt:
            self._seen = (state, dt, self.bounds(state.position, motion.rest_joints(), dt), {})
        _, _, (before, least), answers = self._seen
        key = tuple(None if x is None else x.tobytes() for x in (goal, velocity, acceleration))
        if key not in answers:
            stop = self.forecast.stop_after(state, goal, velocity, dt, acceleration)
            answers[key] = self.fault(state.position, stop, before, least)
        return answers[key]

    def bounds(self, position: np.ndarray, rest: np.ndarray, dt: float
               ) -> tuple[dict[tuple[str, str], float], float]:
        """What the motion after a step from `position` must keep, where a stop begun now ends
        at `rest`: each near pair's distance at that rest (no pair's rest may come closer
        unless it stays beyond the stop distance), and the least distance (m) for the state
        after the step and along its stop."""
        before = {_key(p): p.distance for p in self.clearance.within(
            rest, self.band.slow + MAX_APPROACH * dt)}
        nearest = min(self.clearance.distance(rest), self.clearance.distance(position))
        return before, stop_floor(self.band, nearest)

    def fault(self, position: np.ndarray, stop: list[np.ndarray],
              before: dict[tuple[str, str], float], least: float) -> Closest | None:
        """The pair the arm's motion from `position` to the output stage's next state, then its
        controlled stop (`stop`: its joints from that state to its rest), would bring too
        close, or None. The rest is judged pair by pair; the state after the step and the
        whole stop keep `least` (m), swept piece by piece (less STOP_SWEEP_SLACK): the braking
        arm's states lie along it. The step's own path, between two states, is swept with half
        of it, for thin walls (conservative advancement proves a path that runs along an
        obstacle just beyond its margin only in many small steps)."""
        rest = stop[-1]
        for pair in self.clearance.within(rest, self.band.slow):
            if pair.distance < stop_floor(self.band, before.get(_key(pair), self.band.slow)):
                return pair
        sweep = self.clearance.sweep(position, stop[0], 0.5 * least)
        if sweep.clear_fraction < 1.0:
            return sweep.limit
        hard = self.band.hard
        margin = max(least - STOP_SWEEP_SLACK, hard) if least >= hard else \
            least - STOP_SWEEP_SLACK
        for a, b in pairwise(stop):
            sweep = self.clearance.sweep(a, b, margin)
            if sweep.clear_fraction < 1.0:
                return sweep.limit
        return None


class ClearanceLimit(Limit):
    """Rate mode's avoidance (the module's docstring says how)."""

    def __init__(self, clearance: CellClearance, slow: float, stop: float,
                 feed: FeedForward | None = None, stops: StopCheck | None = None) -> None:
        """`feed`: the session's feed-forward to its output stage (by default one with no step
        before); `stops`: the session's stop check (by default one of its own)."""
        self.clearance = clearance
        self.band = Band(slow, stop)
        self.stops = stops or StopCheck(clearance, self.band)
        self.feed = feed or FeedForward(clearance.robot)

    def _near(self, q: np.ndarray, dt: float) -> list[Closest]:
        """The pairs a step from q could bring under the band's edge (or that are in it)."""
        reach = MAX_APPROACH * dt + self.band.slow
        return self.clearance.within(q, reach)

    def _faults(self, before: dict[tuple[str, str], float], q1: np.ndarray, dt: float
                ) -> list[tuple[Closest, float]]:
        """Each pair at q1 that breaks the band's rule, with the least distance it may have."""
        out = []
        for pair in self.clearance.within(q1, self.band.slow):
            d0 = before.get(_key(pair), self.band.slow)
            if not self.band.keeps(d0, pair.distance, dt):
                out.append((pair, self.band.floor(d0, dt)))
        return out

    def apply(self, step: Step, ctx: StepContext) -> Step:
        step = self._goal_step(step, ctx)
        return step if step.refusal is not None else self._stoppable(step, ctx)

    def _goal_step(self, step: Step, ctx: StepContext) -> Step:
        """The step with its goal's approach within the band and its swept path clear. The band
        counts from each pair's distance at the arm's joints or, closer, where a controlled stop
        would bring the arm to rest: a braking arm gets there anyway, and a goal held further
        back than that would only make it come back."""
        q0, dt = ctx.joints, ctx.dt
        near = self._near(q0, dt)
        before = {_key(p): p.distance for p in near}
        margin = swept_margin(self.band.stop, min(before.values(), default=np.inf))
        if not near and self.clearance.distance(step.solved.joints) > self.band.slow \
                and self.clearance.sweep(q0, step.solved.joints, margin).clear_fraction >= 1.0:
            return step  # the common case: nothing near, before or after
        for pair in self._near(ctx.motion.rest_joints(), dt):
            before[_key(pair)] = min(before.get(_key(pair), np.inf), pair.distance)
        twist = _twist(ctx.target, step.target)
        # The linear prediction: each near pair's approach within what the band allows.
        geometry = Geometry(ctx.robot, self.clearance, q0)
        corrected = _project(twist, [(geometry.growth(p), self.band.floor(before[_key(p)], dt)
                                      - p.distance) for p in near])
        changed = not np.allclose(corrected, twist, atol=1e-12)
        reason = "held (the step would come closer than the stop distance)"
        blocking = self.clearance.closest(q0)
        for _ in range(TRIES):
            if changed:
                target, answer = ctx.solver.local(_moved(ctx.target, corrected), q0,
                                                  step.priority)
                if answer is None:
                    break
                step = replace(step, target=target, answer=answer)
                corrected = _twist(ctx.target, target)
            q1 = step.solved.joints
            faults = self._faults(before, q1, dt)
            if faults:  # what the linear model missed, corrected from q1's own pairs
                here = Geometry(ctx.robot, self.clearance, q1)
                rows = []
                for pair, least in faults:
                    c = here.growth(pair)
                    rows.append((c, least - pair.distance + TOLERANCE / 2 + c @ corrected))
                corrected, blocking = _project(corrected, rows), faults[0][0]
            else:
                sweep = self.clearance.sweep(q0, q1, margin)
                if sweep.clear_fraction >= 1.0:
                    return self._noted(step) if changed else step
                # The path dips between two clear ends (a thin wall): stop short of the dip.
                corrected, blocking = 0.9 * sweep.clear_fraction * corrected, sweep.limit
                reason = "held (the step's path would pass closer than the stop distance)"
            changed = True
            if ctx.solver.out_of_time():
                break
        return step.refused(Status("collision", describe(blocking, reason)))

    def _stoppable(self, step: Step, ctx: StepContext) -> Step:
        """The step, its approach shortened as little as it must be (or refused: the session
        then brakes along the controlled stop checked one step earlier) so that the arm's own
        motion keeps clear: the output stage's state after it, and where a controlled stop from
        there would bring the arm to rest (no pair under the stop distance, or closer than at
        the rest pose before the step; the straight joint paths of the step and of that stop
        swept). The longest such step keeps the goal ahead of the braking arm, not behind it."""
        fault = self._stop_fault(ctx, step)
        if fault is None:
            return step
        twist = _twist(ctx.target, step.target)
        approach = _along(twist, Geometry(ctx.robot, self.clearance, ctx.joints).growth(fault))
        best, low, high = None, 0.0, 1.0
        for scale in (0.0, *[None] * BISECTIONS):
            scale = 0.5 * (low + high) if scale is None else scale
            target, answer = ctx.solver.local(_moved(ctx.target, twist - (1 - scale) * approach),
                                              ctx.joints, step.priority)
            shorter = None if answer is None else replace(step, target=target, answer=answer)
            if shorter is not None and self._stop_fault(ctx, shorter) is None:
                best, low = shorter, scale
            elif scale == 0.0:
                break
            else:
                high = scale
            if ctx.solver.out_of_time():
                break
        if best is None:  # named at the arm's joints (the fault's distance is the forecast's)
            here = next((p for p in self.clearance.within(ctx.joints, self.band.slow)
                         if _key(p) == _key(fault)), fault)
            return step.refused(Status("collision", describe(
                here, "braking to a stop (it could not stop clear otherwise)")))
        return self._noted(best)

    def _stop_fault(self, ctx: StepContext, step: Step) -> Closest | None:
        """The pair the arm's motion after `step` (to the output stage's next state, then its
        controlled stop) would bring too close, or None (`StopCheck.after`)."""
        velocity, speeding = self.feed.of(ctx.target, step.target, step.solved.joints, ctx.dt)
        return self.stops.after(ctx.motion, step.solved.joints, velocity, speeding, ctx.dt)

    def _noted(self, step: Step) -> Step:
        """The corrected step, its note naming the nearest pair it ends at."""
        pair = self.clearance.closest(step.solved.joints)
        return step.noted(Note("collision", describe(pair, "approach slowed")))


class ClearPath:
    """Absolute mode's and homing's rule: a goal is taken only when it, and the trajectory the
    output stage takes to it (each joint on its own time-optimal profile, from the commanded
    state: not the straight joint line), keep the stop distance (or, from closer, come no
    closer). Each step on the way is judged by `StopCheck` as every step is."""

    def __init__(self, clearance: CellClearance, stop: float) -> None:
        self.clearance = clearance
        self.stop = stop
        self.forecast = Forecast(clearance.robot)

    def blocked(self, state: JointState, q1: np.ndarray) -> Closest | None:
        """The pair in the way of the arm from its commanded `state` to rest at q1, or None when
        the way is clear (a goal the stage finds no trajectory to is blocked by its own pair)."""
        nearest = self.clearance.distance(state.position)
        end = self.clearance.closest(q1)
        if end.distance < min(self.stop, nearest) - TOLERANCE:
            return end
        path = self.forecast.path(state, q1)
        if path is None:
            return end
        margin = swept_margin(self.stop, nearest)
        for a, b in pairwise(path):
            sweep = self.clearance.sweep(a, b, margin)
            if sweep.clear_fraction < 1.0:
                return sweep.limit
        return None
