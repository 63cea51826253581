"""Continuity in rate mode: the branch guard before a step is shortened, the lag rule after.

The stick moves the target a little per step, so the arm must never jump: an IK answer on
another branch is refused like an unreachable target (`BranchGuard`, before any slow-down spends
a solve on it), and so is a step the arm cannot follow even after the slow-downs shortened it
(`LagRule`, last: the target never runs ahead of the arm). Both judge the output stage's
commanded state: the guard the time its jerk-limited trajectory needs to reach an answer, the
lag rule how far an answer leads it.
"""

from __future__ import annotations

from app.teleop.motion.limits.limit import Limit, Step, StepContext
from app.teleop.motion.outcome import Status

# Control steps at the joint speed limits one step's answer may be from the previous goal.
MAX_LAG_STEPS = 1.1
# s at the joint speed limits an answer may be ahead of the commanded state: tracking a shaped
# stick it trails by well under a step; a target running ahead (near a singularity) is refused
# before the arm would have to chase it for more than three steps.
MAX_LEAD = 0.05
CANNOT_FOLLOW = Status("unreachable", "the joints cannot follow this step even shortened (near a "
                                      "singularity): target held, back off")


class BranchGuard(Limit):
    """Refuses an answer that is neither local (found by the step-limited solve from the arm's
    joints) nor near enough to be: within `max_jump` s at the joint speed limits. A local answer
    may still need joints faster than their limits (near a singularity): the slow-downs shorten
    it and the lag rule judges it again. `max_jump`: the seconds the answer may add to the
    arm's trajectory."""

    def __init__(self, max_jump: float) -> None:
        self.max_jump = max_jump  # s

    def apply(self, step: Step, ctx: StepContext) -> Step:
        answer = step.solved
        if answer.branch == "local" or ctx.travel(answer) <= self.max_jump:
            return step
        return step.refused(Status("unreachable", (
            f"the next IK solution is on another branch ({ctx.travel(answer):.1f} s further "
            "along the arm's trajectory): target held, back off or switch to absolute mode")))


class LagRule(Limit):
    """Refuses a step whose joints would move faster than `max_steps` control steps at their
    speed limits allow, or whose answer is more than MAX_LEAD ahead of the output stage's
    commanded state (where the slow-downs could not shorten it enough)."""

    def __init__(self, max_steps: float = MAX_LAG_STEPS) -> None:
        self.max_steps = max_steps

    def apply(self, step: Step, ctx: StepContext) -> Step:
        if ctx.steps_away(step.solved) <= self.max_steps and ctx.lead(step.solved) <= MAX_LEAD:
            return step
        return step.refused(CANNOT_FOLLOW)
