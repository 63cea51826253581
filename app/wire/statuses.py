"""Every teleop status, in precedence order, with the level and label every channel shows.

One table so that the console, the observer dashboard, the viser panel and the safety rules
cannot disagree: the server sends it in the welcome message, the scene reads it here, and the
safety rules report the first of their statuses that holds in its order (`safety` R7). Levels:
"stop" (red: the arm is stopped by a safety function), "warn" (amber: holding or limited, the
operator must act or knows why), "ok" (green: following the operator), "idle" (grey: nobody is
driving).
"""

from __future__ import annotations

# Precedence, in this order (DESIGN.md): estop > stale > stopping > no_operator > the deadman and
# motion statuses. `stopping`: a controlled stop (IEC 60204-1 category 2) is braking the arm.
STATUSES: dict[str, tuple[str, str]] = {
    "estop": ("stop", "E-STOP LATCHED"),
    "stale": ("stop", "LINK STALE"),
    "stopping": ("warn", "STOPPING"),
    "no_operator": ("idle", "NO OPERATOR"),
    "deadman_released": ("warn", "DEADMAN RELEASED"),
    "holding": ("warn", "HOLDING"),
    "unreachable": ("warn", "TARGET UNREACHABLE"),
    "collision": ("warn", "NEAR OBSTACLE"),
    "workspace_limit": ("warn", "WORKSPACE LIMIT"),
    "singularity": ("warn", "NEAR SINGULARITY"),
    "orientation_limited": ("warn", "ORIENTATION LIMITED"),
    "joint_speed_limit": ("ok", "JOINT SPEED LIMIT"),
    "homing": ("ok", "HOMING"),
    "moving": ("ok", "MOVING"),
}

# What each status means to a visitor (the observer dashboard): plain words, no controls, no
# figures; the operator's console shows the server's own message with its detail.
PLAIN: dict[str, str] = {
    "estop": "The emergency stop is on: the arm is held still until the operator checks it and "
             "resets it.",
    "stale": "The station has lost touch with the operator's controls: the arm holds still.",
    "stopping": "The arm is coming to a smooth stop.",
    "no_operator": "Nobody is driving the arm at the moment.",
    "deadman_released": "The operator has let go of the safety button: the arm holds still.",
    "holding": "The arm is holding still.",
    "unreachable": "The operator asked for a point the arm cannot reach: it stays as close as "
                   "it can.",
    "collision": "The arm is close to an obstacle: it moves slowly there.",
    "workspace_limit": "The arm is at the edge of where it may go: it moves slowly there.",
    "singularity": "The arm is near a position where it moves slowly.",
    "orientation_limited": "The arm cannot turn the tool any further this way.",
    "joint_speed_limit": "The arm is moving as fast as its joints allow.",
    "homing": "The arm is going back to its resting position.",
    "moving": "The operator is moving the arm.",
}

# The statuses in which the arm follows the operator (or homes): what "moving" means everywhere
# (the scene's trail, the solve-time metric, the fault bench's "no motion after a stop").
MOVING = frozenset({"moving", "joint_speed_limit", "workspace_limit", "singularity", "collision",
                    "orientation_limited", "homing"})


def status_table() -> dict[str, dict[str, str]]:
    """The wire form, sent in every welcome (the observer pages show `plain`)."""
    return {name: {"level": level, "label": label, "plain": PLAIN[name]}
            for name, (level, label) in STATUSES.items()}
