"""The session's typed state in its wire form (`app.wire.teleop.StateMessage`), made at the edge."""

from __future__ import annotations

from app.pose import pose_dict
from app.teleop.records import TeleopState
from app.wire.teleop import StateMessage


def state_fields(state: TeleopState, server_ms: float | None, notice: str | None = None,
                 operator_name: str | None = None, estop_event: dict | None = None) -> dict:
    """A state's fields as plain JSON values (what `StateMessage` validates); the operator's
    display name and the newest e-stop event are the station's, not the session's."""
    return {
        "seq": state.seq, "joints": state.joints.tolist(),
        "velocities": state.velocities.tolist(), "time": state.time,
        "stop_joints": state.stop_joints.tolist(), "target": state.target.as_dict(),
        "pose": pose_dict(state.pose), "reached": state.reached,
        "position_error": state.position_error, "orientation_error": state.orientation_error,
        "solve_time_ms": state.solve_time_ms, "status": state.status, "message": state.message,
        "mode": state.mode, "speed": state.speed, "deadman": state.deadman, "estop": state.estop,
        "estop_reason": state.estop_reason, "needs_rearm": state.needs_rearm,
        "operator": state.operator, "sample_rate": state.sample_rate,
        "client_time": state.client_time, "server_ms": server_ms,
        "manipulability": state.manipulability, "min_singular_value": state.min_singular_value,
        "notice": notice, "operator_name": operator_name, "estop_event": estop_event,
        "clearance": None if state.clearance is None else state.clearance._asdict()}


def state_message(state: TeleopState, server_ms: float | None = None,
                  notice: str | None = None, operator_name: str | None = None,
                  estop_event: dict | None = None) -> StateMessage:
    """The wire model of a state (validating a dict is faster than constructing)."""
    return StateMessage.model_validate(state_fields(state, server_ms, notice, operator_name,
                                                    estop_event))
