"""What a control step decides: a status the operator is told, and the outcome of a mode's policy.

Typed so that a policy's answer cannot be half read: the session applies an `Outcome` as a whole
(the goal the arm steps towards, the target it shows, the status it reports).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from app.pose import Target


@dataclass(frozen=True)
class Status:
    """One status of `app.wire.statuses.STATUSES`, with what the operator is told about it."""

    name: str
    message: str = ""


HOLDING = Status("holding")
MOVING = Status("moving")


@dataclass(frozen=True)
class Outcome:
    """A mode policy's answer for one step."""

    goal: np.ndarray  # the joints the arm steps towards (an IK answer, or where it already was)
    target: Target  # the pose shown as the operator's target
    status: Status  # the step's verdict (the motion layer's, before the arm's say)
    refused: bool = False  # the step could not be taken: the target is held where it was
