"""The motion limits, one class each behind `Limit` (see `limit` for the interface and where the
jerk-limited output stage and collision clearance go). The singularity slow-down (`singularity`)
is a speed scale of rate mode's stick, applied before the command shaping, not a limit of a
solved step."""

from app.teleop.motion.limits.branch import BranchGuard, LagRule
from app.teleop.motion.limits.clearance import ClearanceLimit, ClearPath, StopCheck
from app.teleop.motion.limits.joint_speed import SLOWED, JointSpeedSlowDown
from app.teleop.motion.limits.limit import Limit, Note, Step, StepContext, apply
from app.teleop.motion.limits.workspace import WorkspaceClamp

__all__ = ["SLOWED", "BranchGuard", "ClearPath", "ClearanceLimit", "JointSpeedSlowDown", "LagRule",
           "Limit", "Note", "Step", "StepContext", "StopCheck", "WorkspaceClamp", "apply"]
