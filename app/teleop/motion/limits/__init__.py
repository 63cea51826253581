"""The motion limits, one class each behind `Limit` (see `limit` for the interface and where the
jerk-limited output stage and collision clearance go)."""

from app.teleop.motion.limits.branch import BranchGuard, LagRule
from app.teleop.motion.limits.joint_speed import SLOWED, JointSpeedSlowDown
from app.teleop.motion.limits.limit import Limit, Note, Step, StepContext, apply
from app.teleop.motion.limits.singularity import SingularitySlowDown
from app.teleop.motion.limits.workspace import WorkspaceClamp

__all__ = ["SLOWED", "BranchGuard", "JointSpeedSlowDown", "LagRule", "Limit", "Note", "SingularitySlowDown",
           "Step", "StepContext", "WorkspaceClamp", "apply"]
