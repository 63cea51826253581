"""A Foxglove layout for the station's recordings: `GET /recordings/layout.json`,
`python -m app foxglove-layout`. Import it in Foxglove (Layouts, Import from file), then open a
recording: a 3D panel (the arm from /tf and /robot_description, the target, the cell), plots of
the position and orientation errors and of the joint velocities, the status over time and the
raw states.

The file is the one Foxglove exports and imports (its layout browser saves `configById` panel
configs by panel id `Type!name`, `globalVariables`, `userNodes`, `playbackConfig` and `layout`,
a react-mosaic tree of panel ids). Each panel's config is built with foxglove-sdk's layout
classes (`foxglove.layouts`, generated from the panels' own config schemas), so the keys are
the panels' own.
"""

from __future__ import annotations

import json

from foxglove import layouts as fl

from app import foxglove_topics as fox
from app.cell import Cell
from app.recording import STATE
from app.robot import Robot
from app.teleop.workspace import Workspace

THREE_D, ERRORS, VELOCITIES, STATUS, RAW = ("3D!recording", "Plot!errors", "Plot!velocities",
                                            "StateTransitions!status", "RawMessages!state")


def _config(config: fl.ThreeDeeConfig | fl.PlotConfig | fl.StateTransitionsConfig
            | fl.RawMessagesConfig, title: str) -> dict:
    """A panel config as Foxglove stores it (camelCase, unset fields left out), titled."""
    return {**json.loads(config.to_json()), "foxglovePanelTitle": title}


def _series(path: str, label: str) -> fl.PlotSeries:
    return fl.PlotSeries(value=f"{STATE}.{path}", label=label, enabled=True,
                         timestamp_method="receiveTime")


def _split(direction: str, first: object, second: object, percent: float) -> dict:
    return {"direction": direction, "first": first, "second": second, "splitPercentage": percent}


def layout(robot: Robot, cell: Cell | None) -> dict:
    """The layout for recordings of `robot` (with /cell drawn when there is a `cell`)."""
    ws = Workspace.of(robot)
    topics: dict[str, fl.BaseRendererTopicSettings] = {
        fox.ROBOT_DESCRIPTION: fl.BaseRendererUrdfTopicSettings(visible=True),
        fox.TARGET: fl.BaseRendererSceneUpdateTopicSettings(visible=True)}
    if cell is not None:
        topics[fox.CELL] = fl.BaseRendererSceneUpdateTopicSettings(visible=True)
    three_d = fl.ThreeDeeConfig(
        follow_tf=fox.WORLD, fixed_frame=fox.WORLD, follow_mode="follow-none", topics=topics,
        camera_state=fl.ThreeDeeCameraState(
            distance=3 * ws.radius + (ws.z_max - ws.z_min), perspective=True, phi=70.0,
            theta_offset=45.0, target_offset=(0.0, 0.0, (ws.z_min + ws.z_max) / 2)),
        scene=fl.BaseRendererSceneSettings(transforms=fl.BaseRendererTransforms(
            show_label=True, axis_size=0.3)))
    errors = fl.PlotConfig(paths=[_series("position_error", "position error (m)"),
                                  _series("orientation_error", "orientation error (rad)")],
                           show_legend=True, x_axis_val="timestamp")
    velocities = fl.PlotConfig(paths=[_series(f"velocities[{i}]", f"{j.name} "
                                              f"({'m/s' if j.kind == 'prismatic' else 'rad/s'})")
                                      for i, j in enumerate(robot.joints)],
                               show_legend=True, x_axis_val="timestamp")
    status = fl.StateTransitionsConfig(paths=[
        fl.StateTransitionsSeries(value=f"{STATE}.status", label="status", enabled=True,
                                  timestamp_method="receiveTime"),
        fl.StateTransitionsSeries(value=f"{STATE}.estop", label="e-stop", enabled=True,
                                  timestamp_method="receiveTime")])
    raw = fl.RawMessagesConfig(topic_path=STATE, diff_enabled=False)
    return {
        "configById": {THREE_D: _config(three_d, "arm, target and cell"),
                       ERRORS: _config(errors, "position and orientation error"),
                       VELOCITIES: _config(velocities, "joint velocities"),
                       STATUS: _config(status, "status"), RAW: _config(raw, "states")},
        "globalVariables": {}, "userNodes": {}, "linkedGlobalVariables": [],
        "playbackConfig": {"speed": 1.0},
        "layout": _split("row", THREE_D,
                         _split("column", ERRORS,
                                _split("column", VELOCITIES, _split("column", STATUS, RAW, 30),
                                       45), 30), 55)}
