"""The live viser scene of the arm, shared by every viewer.

The arm is a viser kinematic tree: node /arm/f0/f1/.../f6 holds DH frame i relative to frame i-1,
so a state update writes just six relative transforms (plus the mast's length), all inside
`server.atomic()`, and a viewer never sees a half-moved arm. Each joint's link is drawn the DH
way: along z_{i-1} by d_i (attached to frame i-1), then along x_i by a_i (attached to frame i).
Beside the arm: the target (red, large, thin axes) and the actual (blue, small, thick axes)
end-effector frames, each labelled; trails of the desired (red) and actual (blue) points like the
paper's Fig. 7, drawn per viewer so that "Clear trail" clears only that viewer's; a ghost of
the stopping pose (a translucent copy of the arm at the state's `stop_joints`, where a controlled
stop started now would bring it to rest), shown only while that differs from the arm; uPlot charts
of the position (mm) and orientation (mrad) error like Figs. 5-6, their y axes scaled to what
they show; with a cell, its obstacles (see-through) and a line between the closest pair's
points, green beyond slow_distance, amber inside it, red at stop_distance and closer; and a
panel with the status as every channel shows it (level colour, label, the server's message; the
table is app/wire/statuses.py).

Cost control. The server side: viser's property setters cost ~25 us each, so only values that
changed are written. The viewer side matters more: the 3D client renders on demand, one frame
per batch of changes, and in a page that embeds it (the console) those frames share the page's
main thread with the gamepad loop. So the arm is redrawn at most ARM_REFRESH_HZ times a second
and the charts, trails and panel at most SLOW_REFRESH_HZ (the newest state waits and `flush()`
writes it), and shadows are off. The ghost is the arm's own geometry, translucent (as many
writes as the arm), so it is rewritten only when it moves by more than GHOST_STEP and at most
GHOST_REFRESH_HZ times a second. The control panel starts minimised: the view is for
the arm; a viewer opens the panel with its button.

Each viewer's camera follows the arm: aimed when the browser first reports its camera, re-aimed
(at the trails' pace) when the arm, the tool or the target leaves the inner part of the view,
until the viewer orbits (a camera the scene did not set); a view button aims it and follows again.
"""

from __future__ import annotations

import html
import math
import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import viser
import viser.uplot

from app.cell import Box, CellClearance, Cylinder, Plane, Sphere
from app.pose import matrix_to_quaternion, z_onto
from app.robot import Robot
from app.scene_stage import ViewerStage
from app.teleop.records import TeleopConfig
from app.wire.statuses import MOVING, STATUSES
from app.wire.teleop import PoseOut, StateMessage

TRAIL_POINTS = 2000
TRAIL_STEP = 0.003  # m: a new trail point only this far from the last one
TRAIL_PIXELS = 4.0  # line width on screen
PLOT_POINTS = 600
SLOW_REFRESH_HZ = 5.0
ARM_REFRESH_HZ = 30.0
FOV = math.radians(50.0)
IN_VIEW = 0.85  # the followed points stay inside this share of the view's half-width / height
AIMS_KEPT = 8  # the cameras a viewer's reports are compared with (the browser reports late)
AIM_TOLERANCE = 0.01  # m: a reported camera this close to one the scene set is that camera
CAMERA_SETTLE = 2.0  # s after the scene moves a camera in which the browser's reports are its glide
CAMERA_QUIET = 1.0  # s: ... and while they keep coming this often (a loaded browser is slower)
ASPECT_CHANGE = 0.02  # a browser's aspect this much off the one aimed for re-aims its camera
STEEL, JOINT, MAST, BASE = (150, 160, 175), (240, 140, 40), (200, 200, 205), (70, 75, 85)
DESIRED, ACTUAL = (235, 50, 45), (45, 120, 245)
LINK_RADIUS, JOINT_RADIUS = 0.07, 0.1
OBSTACLE, OBSTACLE_OPACITY = (120, 130, 150), 0.45
CLEAR, NEAR, STOPPED = (47, 191, 113), (240, 180, 41), (229, 72, 77)  # the closest pair's line
BAND = (TeleopConfig.slow_distance, TeleopConfig.stop_distance)
TOOL_SIZE = 0.12
GHOST, GHOST_OPACITY, GHOST_GIRTH = (90, 225, 255), 0.45, 0.9
GHOST_STEP = 1e-3  # m: the ghost shows, and is redrawn, only when it moves this far
GHOST_REFRESH_HZ = 10.0  # a prediction to read, not to track: rewritten at most this often
LEVEL_COLOURS = {"stop": "#e5484d", "warn": "#f0b429", "ok": "#2fbf71", "idle": "#8b95a5"}
# The three views: direction the camera looks along, its up vector.
VIEWS = {"default": ((-1.0, 1.0, -0.45), (0.0, 0.0, 1.0)),
         "side": ((0.0, 1.0, -0.08), (0.0, 0.0, 1.0)),
         "top": ((0.0, 0.0, -1.0), (0.0, 1.0, 0.0))}


def _dh_local(frames: np.ndarray) -> list[np.ndarray]:
    """Each joint's DH transform relative to the previous frame."""
    return [np.linalg.inv(frames[i]) @ frames[i + 1] for i in range(len(frames) - 1)]


def frame_points(points: np.ndarray, look: tuple[float, float, float], up: tuple[float, float, float],
                 fov: float, aspect: float, fill: float = 0.8) -> tuple[np.ndarray, np.ndarray]:
    """(camera position, look-at point) that shows every point, looking along `look`, with the
    points' extent filling `fill` of the view's height or width (a pinhole camera of vertical
    field of view `fov` and width / height `aspect`)."""
    f = np.asarray(look, float) / np.linalg.norm(look)
    r = np.cross(f, up)
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    centre = 0.5 * (points.min(axis=0) + points.max(axis=0))
    rel = points - centre
    ty = math.tan(fov / 2) * fill
    tx = ty * aspect
    # A point at depth z = rel.f + d shows at |rel.u| / z <= ty (and likewise across).
    depth = rel @ f
    d = max(float(np.max(np.abs(rel @ u) / ty - depth)), float(np.max(np.abs(rel @ r) / tx - depth)), 1.0)
    return centre - d * f, centre


def in_view(points: np.ndarray, position: np.ndarray, look_at: np.ndarray,
            up: np.ndarray, fov: float, aspect: float, share: float = IN_VIEW) -> bool:
    """Whether every point is in front of the camera and inside `share` of the view's half
    width and height (the same pinhole camera as `frame_points`)."""
    f = np.asarray(look_at, float) - np.asarray(position, float)
    if not np.linalg.norm(f) > 0:
        return False
    f /= np.linalg.norm(f)
    r = np.cross(f, up)
    if not np.linalg.norm(r) > 0:
        return False
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    rel = points - np.asarray(position, float)
    z = rel @ f
    if not (z > 0).all():
        return False
    t = math.tan(fov / 2) * share
    return bool((np.abs(rel @ u) <= t * z).all() and (np.abs(rel @ r) <= t * aspect * z).all())


def nice_ceiling(x: float, floor: float) -> float:
    """The smallest 1-2-5 step at or above x (at least `floor`): a y-axis top that reads well."""
    if x <= floor:
        return floor
    p = 10.0 ** math.floor(math.log10(x))
    return next(m * p for m in (1, 2, 5, 10) if m * p >= x)


def _axis_labels(top: float) -> tuple[str, ...]:
    digits = 0 if top >= 10 else 1 if top >= 1 else 2 if top >= 0.1 else 3
    return tuple(f"{v:.{digits}f}" for v in (0.0, top / 2, top))


@dataclass
class _Viewer:
    """One viewer's own part of the scene: its trails and where it last cleared them, and its
    camera: the view it asked for, whether the camera still follows the arm (until the viewer
    orbits) and the cameras the scene set (a report of one of those is not an orbit)."""

    desired: viser.LineSegmentsHandle | None = None
    actual: viser.LineSegmentsHandle | None = None
    cleared_at: int = 0
    drawn: int = -1
    view: str = "default"
    following: bool = True
    aimed: deque[np.ndarray] = field(default_factory=lambda: deque(maxlen=AIMS_KEPT))  # pos, look, aspect
    settle_until: float = -math.inf


@dataclass
class ArmNodes:
    """One drawn arm: the kinematic tree's frames (frame i in frame i-1) and the cylinders along
    each z_{i-1} whose length is the joint's d (the mast's varies), under one root node."""

    root: viser.FrameHandle
    frames: list[viser.FrameHandle]
    axial: list[viser.CylinderHandle]


def _arm_marks(frames: np.ndarray) -> np.ndarray:
    """Points that move whenever any part of the drawn arm does: every frame's origin and a
    corner of the tool (the last joint turns the tool about its own origin)."""
    tip = frames[-1, :3, :3] @ np.array([TOOL_SIZE / 2, TOOL_SIZE / 2, 0.0]) + frames[-1, :3, 3]
    return np.vstack([frames[:, :3, 3], tip])


def _apart(a: np.ndarray, b: np.ndarray) -> float:
    """How far the farthest of two arms' marks are apart (m)."""
    return float(np.max(np.linalg.norm(_arm_marks(a) - _arm_marks(b), axis=1)))


class ArmScene:
    """Draws one robot in a viser server and mirrors teleop / solve states into it."""

    def __init__(self, server: viser.ViserServer | ViewerStage, robot: Robot, reach: float,
                 z_range: tuple[float, float], clearance: CellClearance | None = None,
                 band: tuple[float, float] = BAND) -> None:
        """`server`: everyone's scene, or one viewer's stage (a replay's). `clearance`: the arm
        in its cell (drawn with the closest pair's line, coloured by `band`: slow_distance,
        stop_distance); None draws no cell."""
        self.server, self.robot = server, robot
        self.clearance, self.band = clearance, band
        self._lock = threading.Lock()
        self._t0 = time.monotonic()
        self._last_slow = -math.inf
        self._last_arm = -math.inf
        self._pending: dict | None = None  # the newest state the arm has not shown yet
        self._pending_slow: dict | None = None  # ... that the trails, plots and panel have not
        self._written: dict[tuple[int, str], tuple] = {}
        self._desired: deque[np.ndarray] = deque(maxlen=TRAIL_POINTS)
        self._actual: deque[np.ndarray] = deque(maxlen=TRAIL_POINTS)
        self._trail_count = 0  # points ever appended: a viewer's clear remembers this count
        self._viewers: dict[int, _Viewer] = {}
        self._plot: deque[tuple[float, float, float]] = deque(maxlen=PLOT_POINTS)
        self._reach = reach
        self._joints = np.array(robot.home)
        self._target: np.ndarray | None = None  # the target frame's position as drawn
        server.gui.configure_theme(show_share_button=False, dark_mode=True, control_width="medium")
        server.gui.main_panel.minimize()
        server.scene.set_up_direction("+z")
        server.scene.configure_default_lights(cast_shadow=False)
        position, look_at = self.camera_for("default", aspect=1.6)
        server.initial_camera.fov = FOV
        server.initial_camera.position = tuple(position)
        server.initial_camera.look_at = tuple(look_at)
        self._build_static(z_range)
        self._build_cell()
        self.arm = self._build_arm("/arm")
        self.frames = self.arm.frames  # the arm's kinematic tree, frame i in frame i-1
        self.ghost = self._build_arm("/ghost", GHOST_OPACITY, GHOST, GHOST_GIRTH)
        self.ghost.root.visible = False
        self._ghost_drawn: np.ndarray | None = None  # the ghost's frames as last written
        self._ghost_waiting: np.ndarray | None = None  # ... and as held back by its refresh limit
        self._ghost_at, self._ghost_shown = -math.inf, False
        self._build_gui()
        server.on_client_connect(self._connect)
        server.on_client_disconnect(lambda client: self._viewers.pop(client.client_id, None))
        home = robot.fk(np.array(robot.home))
        self.update_arm(np.array(robot.home), PoseOut(
            position=home[:3, 3].tolist(), quaternion=matrix_to_quaternion(home[:3, :3]).tolist()))

    # ----- construction ------------------------------------------------------------------------
    def _build_static(self, z_range: tuple[float, float]) -> None:
        scene = self.server.scene
        scene.add_grid("/floor", width=2 * self._reach + 2, height=2 * self._reach + 2,
                       position=(0.0, 0.0, z_range[0] - 0.2), cell_size=0.5, shadow_opacity=0.0)
        # See-through, so the top view (Fig. 7) shows the arm and its trails under the gantry.
        scene.add_box("/gantry", color=BASE, dimensions=(1.4, 1.4, 0.25), position=(0, 0, 0.2),
                      opacity=0.35, cast_shadow=False)
        self.target_frame = scene.add_frame("/target", axes_length=0.45, axes_radius=0.012,
                                            origin_radius=0.07, origin_color=DESIRED)
        scene.add_label("/target/label", "target", position=(0.0, 0.0, 0.22))
        self.ee_frame = scene.add_frame("/ee", axes_length=0.22, axes_radius=0.035,
                                        origin_radius=0.045, origin_color=ACTUAL)
        scene.add_label("/ee/label", "actual", position=(0.0, 0.0, -0.22))

    def _build_cell(self) -> None:
        """The obstacles, once, and the closest pair's line (moved by `update_arm`)."""
        self.closest_line: viser.LineSegmentsHandle | None = None
        if self.clearance is None:
            return
        scene = self.server.scene
        look = {"color": OBSTACLE, "opacity": OBSTACLE_OPACITY, "cast_shadow": False}
        for o in self.clearance.cell.obstacles:
            name = f"/cell/{o.name}"
            if isinstance(o, Plane):
                scene.add_grid(name, width=2 * self._reach + 2, height=2 * self._reach + 2,
                               position=o.point, wxyz=z_onto(np.array(o.normal)), cell_size=0.5,
                               plane_color=OBSTACLE, plane_opacity=0.15, shadow_opacity=0.0)
                continue
            wxyz = matrix_to_quaternion(o.rotation)
            if isinstance(o, Box):
                scene.add_box(name, dimensions=o.size, position=o.center, wxyz=wxyz, **look)
            elif isinstance(o, Sphere):
                scene.add_icosphere(name, radius=o.radius, position=o.center, **look)
            elif isinstance(o, Cylinder):
                scene.add_cylinder(name, radius=o.radius, height=o.length, position=o.center,
                                   wxyz=wxyz, **look)
        self.closest_line = scene.add_line_segments("/cell/closest", np.zeros((1, 2, 3)), CLEAR,
                                                    thickness=TRAIL_PIXELS,
                                                    thickness_units="screen")

    def closest_colour(self, distance: float) -> tuple[int, int, int]:
        """The closest pair line's colour at `distance` (m)."""
        slow, stop = self.band
        return STOPPED if distance <= stop else NEAR if distance < slow else CLEAR

    def _build_arm(self, root: str, opacity: float | None = None,
                   tint: tuple[int, int, int] | None = None, girth: float = 1.0) -> ArmNodes:
        """The arm's geometry at the home pose under `root`: solid, or every part in `tint` at
        `opacity` and `girth` times as thick (the ghost: inside the arm where the two agree, so it
        shows only where they part)."""
        scene, robot = self.server.scene, self.robot
        local = _dh_local(robot.frames(np.array(robot.home)))
        colour = (lambda c: c) if tint is None else (lambda c: tint)
        style = {"opacity": opacity, "cast_shadow": False} if opacity is not None else {}
        nodes = ArmNodes(scene.add_frame(root, show_axes=False), [], [])
        path = f"{root}/f0"
        scene.add_frame(path, show_axes=False)
        for j, (joint, T) in enumerate(zip(robot.joints, local, strict=True)):
            parent = path
            path = f"{path}/f{j + 1}"
            nodes.frames.append(scene.add_frame(path, show_axes=False, position=T[:3, 3],
                                                wxyz=matrix_to_quaternion(T[:3, :3])))
            radius = girth * JOINT_RADIUS * (1.6 if joint.kind == "prismatic" else 1.0)
            color = colour(MAST if joint.kind == "prismatic" else STEEL)
            # Along z_{j-1} by d (length varies for a prismatic joint: scaled on update).
            nodes.axial.append(scene.add_cylinder(f"{parent}/axial{j + 1}", radius=radius * 0.7,
                                                  height=1.0, color=color, **style))
            scene.add_icosphere(f"{parent}/joint{j + 1}", radius=radius, color=colour(JOINT), **style)
            if abs(joint.a) > 1e-9:  # along x_j by a, fixed in frame j
                scene.add_cylinder(f"{path}/link{j + 1}", radius=girth * LINK_RADIUS, height=abs(joint.a),
                                   color=colour(STEEL), position=(-joint.a / 2, 0.0, 0.0),
                                   wxyz=z_onto(np.array([1.0, 0.0, 0.0])), **style)
        scene.add_box(f"{path}/tool", color=colour(JOINT), dimensions=(girth * TOOL_SIZE,) * 3, **style)
        return nodes

    def _build_gui(self) -> None:
        gui = self.server.gui
        self.status_panel = gui.add_html(status_html("no_operator", "waiting"))
        self.telemetry = gui.add_markdown("")
        top = gui.add_button("Top view (Fig. 7)")
        side = gui.add_button("Side view")
        default = gui.add_button("Frame the arm")
        clear = gui.add_button("Clear my trail")
        top.on_click(lambda event: self.point_camera(event.client, "top"))
        side.on_click(lambda event: self.point_camera(event.client, "side"))
        default.on_click(lambda event: self.point_camera(event.client, "default"))
        clear.on_click(lambda event: self.clear_trail(event.client))
        self.plots = {"position": self._add_plot("Position error", "mm", "#e6492d"),
                      "orientation": self._add_plot("Orientation error", "mrad", "#2d7be6")}

    def _add_plot(self, title: str, unit: str, stroke: str) -> viser.GuiUplotHandle:
        empty = (np.zeros(0), np.zeros(0))
        return self.server.gui.add_uplot(
            empty, (viser.uplot.Series(label="t (s)"),
                    viser.uplot.Series(label=f"{title.lower()} ({unit})", stroke=stroke, width=2)),
            title=f"{title} ({unit})", scales=_plot_scales(nice_ceiling(0, 0.01)),
            axes=_plot_axes(nice_ceiling(0, 0.01), unit), legend=viser.uplot.Legend(show=False),
            aspect=2.0)

    # ----- viewers and their cameras -----------------------------------------------------------
    def _connect(self, client: viser.ClientHandle) -> None:
        """A new viewer: its camera is aimed at the arm on its first report (the browser is up
        and knows its aspect), and then follows the arm until the viewer orbits."""
        self._viewers[client.client_id] = _Viewer()
        client.camera.on_update(lambda _: self._camera_reported(client))

    def camera_for(self, view: str, aspect: float, fov: float = FOV) -> tuple[np.ndarray, np.ndarray]:
        """Where the camera goes for a view: the whole arm, the tool and the target (and, from the
        top, the trail) in frame."""
        points = self._followed()
        if view == "top":
            with self._lock:
                trail = np.array(self._desired, dtype=float).reshape(-1, 3)
            points = np.vstack([points, trail])
        else:
            points = np.vstack([points, [(0.7, 0.7, 0.35), (-0.7, -0.7, 0.35)]])
        look, up = VIEWS[view]
        return frame_points(points, look, up, fov, aspect, fill=0.7 if view == "top" else 0.8)

    def _followed(self) -> np.ndarray:
        """The points a following camera keeps in view: the arm's frames, the tool, the target."""
        marks = _arm_marks(self.robot.frames(self._joints))
        return marks if self._target is None else np.vstack([marks, self._target])

    def point_camera(self, client: viser.ClientHandle | None, view: str) -> None:
        """Aim a viewer's camera for `view`; it follows the arm again from here."""
        if client is None:
            return
        viewer = self._viewers.setdefault(client.client_id, _Viewer())
        camera = client.camera
        aspect = _aspect_of(camera)
        position, look_at = self.camera_for(view, aspect, camera.fov or FOV)
        viewer.view, viewer.following = view, True
        viewer.aimed.append(np.r_[position, look_at, aspect])
        viewer.settle_until = time.monotonic() + CAMERA_SETTLE
        with client.atomic():
            camera.up_direction = VIEWS[view][1]
            camera.position = tuple(position)
            camera.look_at = tuple(look_at)

    def _camera_reported(self, client: viser.ClientHandle) -> None:
        """The browser reported its camera. The first report aims it; reports while the camera
        glides to where the scene put it (viser animates a move) are the scene's own; after that,
        a camera the scene did not set means the viewer orbited: it stops following."""
        viewer = self._viewers.get(client.client_id)
        if viewer is None:
            return
        camera, now = client.camera, time.monotonic()
        if not viewer.aimed:
            self.point_camera(client, viewer.view)
        elif now < viewer.settle_until:
            viewer.settle_until = max(viewer.settle_until, now + CAMERA_QUIET)
            aimed_for = float(viewer.aimed[-1][6])
            if abs(_aspect_of(camera, aimed_for) - aimed_for) > ASPECT_CHANGE * aimed_for:
                self.point_camera(client, viewer.view)  # the browser's aspect was not known yet
        elif viewer.following:
            reported = np.r_[camera.position, camera.look_at]
            if min(float(np.max(np.abs(reported - aim[:6]))) for aim in list(viewer.aimed)) > AIM_TOLERANCE:
                viewer.following = False
            else:
                self._follow(client)

    def _follow(self, client: viser.ClientHandle) -> None:
        """Re-aim a following viewer's camera when the arm, the tool or the target leaves the
        inner IN_VIEW share of the view it was aimed at."""
        viewer = self._viewers.get(client.client_id)
        if viewer is None or not viewer.following or not viewer.aimed:
            return
        aim, camera = viewer.aimed[-1], client.camera
        if not in_view(self._followed(), aim[:3], aim[3:6], np.asarray(VIEWS[viewer.view][1]),
                       camera.fov or FOV, _aspect_of(camera, float(aim[6]))):
            self.point_camera(client, viewer.view)

    # ----- updates -----------------------------------------------------------------------------
    def _set(self, handle: object, attr: str, value: object) -> None:
        """Write a handle property only when it changed (caller holds the lock)."""
        key = (id(handle), attr)
        flat = tuple(np.ravel(value).tolist()) if not isinstance(value, bool) else (value,)
        if self._written.get(key) != flat:
            self._written[key] = flat
            setattr(handle, attr, value)

    def _pose(self, nodes: ArmNodes, frames: np.ndarray) -> None:
        """Write an arm's kinematic tree for these world frames (caller holds the lock)."""
        local = _dh_local(frames)
        for frame, Tl in zip(nodes.frames, local, strict=True):
            self._set(frame, "position", Tl[:3, 3])
            self._set(frame, "wxyz", matrix_to_quaternion(Tl[:3, :3]))
        for cyl, Tl in zip(nodes.axial, local, strict=True):
            d = float(Tl[2, 3])  # the offset along z_{j-1}
            visible = abs(d) > 1e-9
            self._set(cyl, "visible", visible)
            if visible:
                self._set(cyl, "scale", (1.0, 1.0, abs(d)))
                self._set(cyl, "position", (0.0, 0.0, d / 2))

    def _show_ghost(self, frames: np.ndarray, rest: np.ndarray | None, now: float | None) -> None:
        """The ghost at the rest joints: shown while it is more than GHOST_STEP from the arm and
        rewritten when it moved that far since it was last written: at once when it appears (or
        `now` is none), else at most GHOST_REFRESH_HZ times a second by the refresh clock `now`
        (a pose held back waits for `flush`). Caller holds the lock."""
        ghost = None if rest is None else self.robot.frames(rest)
        shown = ghost is not None and _apart(ghost, frames) > GHOST_STEP
        self._ghost_waiting = None
        if shown and (self._ghost_drawn is None or _apart(ghost, self._ghost_drawn) > GHOST_STEP):
            if now is None or not self._ghost_shown or now - self._ghost_at >= 1.0 / GHOST_REFRESH_HZ:
                self._write_ghost(ghost, now)
            else:
                self._ghost_waiting = ghost
        self._ghost_shown = shown
        self._set(self.ghost.root, "visible", shown)

    def _write_ghost(self, ghost: np.ndarray, now: float | None) -> None:
        """Pose the ghost at these frames and remember when (by the refresh clock)."""
        self._pose(self.ghost, ghost)
        self._ghost_drawn, self._ghost_at = ghost, -math.inf if now is None else now

    def update_arm(self, q: np.ndarray, target_pose: PoseOut | None,
                   rest: np.ndarray | None = None, now: float | None = None) -> None:
        """Move the arm (and the target frame) to joints q, and the ghost to the rest joints
        (none: hidden; `now`: the refresh clock that paces the ghost), in one atomic group."""
        frames = self.robot.frames(q)
        T = frames[-1]
        with self._lock, self.server.atomic():
            self._joints = np.array(q, dtype=float)
            self._pose(self.arm, frames)
            self._show_ghost(frames, rest, now)
            if self.clearance is not None and self.closest_line is not None:
                pair = self.clearance.closest(self._joints)
                if pair.link:
                    self._set(self.closest_line, "points",
                              np.array([[pair.link_point, pair.other_point]]))
                    self._set(self.closest_line, "colors", np.tile(
                        np.array(self.closest_colour(pair.distance), dtype=np.uint8), (1, 2, 1)))
            self._set(self.ee_frame, "position", T[:3, 3])
            self._set(self.ee_frame, "wxyz", matrix_to_quaternion(T[:3, :3]))
            if target_pose is not None:
                self._target = np.asarray(target_pose.position, dtype=float)
                self._set(self.target_frame, "position", self._target)
                self._set(self.target_frame, "wxyz", np.asarray(target_pose.quaternion))

    def show_state(self, state: StateMessage, moving: bool) -> None:
        """Mirror a teleop state: the arm at most ARM_REFRESH_HZ times a second, the trails, plots
        and panel at most SLOW_REFRESH_HZ; a state held back waits for `flush`. It runs on the
        scene feed's own thread (`server.scene_feed`), never on the control loop's."""
        now = time.monotonic()
        with self._lock:
            if moving:
                self._add_trail_point(state)
            self._plot.append((now - self._t0, 1000 * state.position_error,
                               1000 * state.orientation_error))
            self._pending = self._pending_slow = state
        self.flush(now)

    def show_history(self, errors: np.ndarray, desired: np.ndarray, actual: np.ndarray,
                     state: StateMessage) -> None:
        """A replay at one instant: the error plots (rows of t s, mm, mrad), the trails up to it
        (every viewer's, redrawn whole) and `state` on the arm and the panel, drawn at once."""
        with self._lock:
            self._plot = deque(map(tuple, errors[-PLOT_POINTS:]), maxlen=PLOT_POINTS)
            self._desired = deque(desired[-TRAIL_POINTS:], maxlen=TRAIL_POINTS)
            self._actual = deque(actual[-TRAIL_POINTS:], maxlen=TRAIL_POINTS)
            self._trail_count += 1
            for viewer in self._viewers.values():
                viewer.cleared_at, viewer.drawn = 0, -1
            self._pending = self._pending_slow = None
        self.update_arm(np.asarray(state.joints), shown_target(state), np.asarray(state.stop_joints))
        self._refresh_slow(state)

    def _add_trail_point(self, state: StateMessage) -> None:
        desired = _new_trail_point(self._desired, state)
        if desired is None:
            return
        self._desired.append(desired)
        self._actual.append(np.asarray(state.pose.position, dtype=np.float32))
        self._trail_count += 1

    @property
    def has_pending(self) -> bool:
        return (self._pending is not None or self._pending_slow is not None
                or self._ghost_waiting is not None)

    def flush(self, now: float | None = None) -> None:
        """Draw what is held back and due (also called by the station's ticker, so the scene
        always ends on the last state)."""
        now = time.monotonic() if now is None else now
        state = self._pending
        if state is not None and now - self._last_arm >= 1.0 / ARM_REFRESH_HZ:
            self._pending, self._last_arm = None, now
            self.update_arm(np.asarray(state.joints), shown_target(state),
                            np.asarray(state.stop_joints), now)
        if self._ghost_waiting is not None and now - self._ghost_at >= 1.0 / GHOST_REFRESH_HZ:
            with self._lock, self.server.atomic():
                if self._ghost_waiting is not None:
                    self._write_ghost(self._ghost_waiting, now)
                    self._ghost_waiting = None
        state = self._pending_slow
        if state is not None and now - self._last_slow >= 1.0 / SLOW_REFRESH_HZ:
            self._pending_slow, self._last_slow = None, now
            self._refresh_slow(state)

    def _refresh_slow(self, state: StateMessage) -> None:
        with self._lock, self.server.atomic():
            shown = np.array(self._plot).reshape(-1, 3)
            for key, column, unit in (("position", 1, "mm"), ("orientation", 2, "mrad")):
                top = nice_ceiling(1.1 * float(shown[:, column].max(initial=0.0)), 0.01)
                span = time_span(shown[:, 0])
                plot_handle = self.plots[key]
                plot_handle.data = (shown[:, 0], shown[:, column])
                self._set(plot_handle, "title", f"{key.capitalize()} error: {shown[-1, column]:.3f} {unit}")
                if self._written.get((id(plot_handle), "scales")) != (top, *span):
                    self._written[(id(plot_handle), "scales")] = (top, *span)
                    plot_handle.scales = _plot_scales(top, span)
                if self._written.get((id(plot_handle), "top")) != (top,):
                    self._written[(id(plot_handle), "top")] = (top,)
                    plot_handle.axes = _plot_axes(top, unit)
            self._set(self.status_panel, "content", status_html(
                state.status, state.message, state.estop_reason if state.estop else None))
            self._set(self.telemetry, "content", telemetry_markdown(state))
        for client in self.server.get_clients().values():
            self._draw_trails(client)
            self._follow(client)

    def _draw_trails(self, client: viser.ClientHandle) -> None:
        """This viewer's trails: the points since it last cleared them, as thick lines."""
        viewer = self._viewers.get(client.client_id)
        if viewer is None or viewer.drawn == self._trail_count:
            return
        with self._lock:
            n = min(self._trail_count - viewer.cleared_at, len(self._desired))
            desired = np.array(self._desired, dtype=np.float32)[len(self._desired) - n:]
            actual = np.array(self._actual, dtype=np.float32)[len(self._actual) - n:]
            viewer.drawn = self._trail_count
        with client.atomic():
            viewer.desired = _draw_polyline(client, viewer.desired, "/trail/desired", desired, DESIRED)
            viewer.actual = _draw_polyline(client, viewer.actual, "/trail/actual", actual, ACTUAL)

    def clear_trail(self, client: viser.ClientHandle | None) -> None:
        """Clear one viewer's trails; everyone else keeps theirs."""
        viewer = self._viewers.get(client.client_id) if client is not None else None
        if viewer is None:
            return
        viewer.cleared_at, viewer.drawn = self._trail_count, -1
        self._draw_trails(client)


def _aspect_of(camera: viser.CameraHandle, unknown: float = 1.6) -> float:
    """A browser's width / height, or `unknown` before it reported one."""
    return camera.aspect if camera.aspect and camera.aspect > 0 else unknown


def shown_target(state: StateMessage) -> PoseOut:
    """The target frame as drawn: a position-only target with the tool's own orientation."""
    if state.target.quaternion is not None:
        return state.target
    return state.target.model_copy(update={"quaternion": state.pose.quaternion})


def _new_trail_point(trail: Sequence[np.ndarray], state: StateMessage) -> np.ndarray | None:
    """The state's target position, if TRAIL_STEP or more from the trail's last point."""
    desired = np.asarray(state.target.position, dtype=np.float32)
    if len(trail) and np.linalg.norm(desired - trail[-1]) < TRAIL_STEP:
        return None
    return desired


def trail_of(states: Sequence[StateMessage]) -> tuple[np.ndarray, np.ndarray]:
    """The trails the live scene would have drawn from these states (a point per TRAIL_STEP of
    the target while the arm moves), as (points, 2 [desired, actual], 3) with the index of the
    state each point came from: what a replay shows up to an instant."""
    desired: list[np.ndarray] = []
    points, index = [], []
    for k, state in enumerate(states):
        point = _new_trail_point(desired, state) if state.status in MOVING else None
        if point is not None:
            desired.append(point)
            points.append((point, np.asarray(state.pose.position, dtype=np.float32)))
            index.append(k)
    return np.array(points, dtype=np.float32).reshape(-1, 2, 3), np.array(index, dtype=int)


def _draw_polyline(client: viser.ClientHandle, handle: viser.LineSegmentsHandle | None, name: str,
                   points: np.ndarray, colour: tuple[int, int, int]) -> viser.LineSegmentsHandle | None:
    """Points joined by line segments; created on the first two points (the client refuses an
    empty colour buffer), hidden while fewer than two."""
    if len(points) < 2:
        if handle is not None:
            handle.visible = False
        return handle
    segments = np.stack([points[:-1], points[1:]], axis=1)
    colours = np.broadcast_to(np.array(colour, np.uint8), segments.shape).copy()
    if handle is None:
        return client.scene.add_line_segments(name, segments, colours, thickness=TRAIL_PIXELS,
                                              thickness_units="screen")
    handle.points, handle.colors, handle.visible = segments, colours, True
    return handle


def time_span(t: np.ndarray) -> tuple[float, float]:
    """The time axis's range for these sample times (s): from the first to the last, at least
    one second wide, on the clock the samples carry (a replay's: the recording's), so the axis
    never autoscales round a lone sample."""
    if not len(t):
        return 0.0, 1.0
    first, last = float(t[0]), float(t[-1])
    return first, max(last, first + 1.0)


def _plot_scales(top: float, span: tuple[float, float] = (0.0, 1.0)) -> dict[str, viser.uplot.Scale]:
    return {"x": viser.uplot.Scale(time=False, auto=False, range=span),
            "y": viser.uplot.Scale(auto=False, range=(0.0, top))}


def _plot_axes(top: float, unit: str) -> tuple[viser.uplot.Axis, viser.uplot.Axis]:
    return (viser.uplot.Axis(label="t (s)"),
            viser.uplot.Axis(label=unit, splits=(0.0, top / 2, top), values=_axis_labels(top),
                             size=56))


def status_html(status: str, message: str, reason: str | None = None) -> str:
    """The status as every channel shows it: level colour, label, the server's message (and
    the e-stop's reason while latched)."""
    level, label = STATUSES.get(status, ("warn", status.replace("_", " ").upper()))
    colour = LEVEL_COLOURS[level]
    extra = f"<br><small>reason: {html.escape(reason)}</small>" if reason else ""
    return (f'<div style="border-left:6px solid {colour};padding:4px 8px;margin:4px 0;'
            f'background:{colour}22;border-radius:4px">'
            f'<b style="color:{colour};font-size:1.1em">{html.escape(label)}</b><br>'
            f"{html.escape(message)}{extra}</div>")


def telemetry_markdown(state: StateMessage) -> str:
    operator = state.operator or "nobody (no operator)"
    return (f"**operator** {operator} · **mode** {state.mode} · **speed** {state.speed}  \n"
            f"**solve** {state.solve_time_ms:.3f} ms · **samples** {state.sample_rate:.0f}/s  \n"
            f"**error** {1000 * state.position_error:.3f} mm · "
            f"{1000 * state.orientation_error:.3f} mrad")
