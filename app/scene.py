"""The live viser scene of the arm, shared by every viewer.

The arm is a viser kinematic tree: node /arm/f0/f1/.../f6 holds DH frame i relative to frame i-1,
so a state update writes just six relative transforms (plus the mast's length), all inside
`server.atomic()`, and a viewer never sees a half-moved arm. Each joint's link is drawn the DH
way: along z_{i-1} by d_i (attached to frame i-1), then along x_i by a_i (attached to frame i).
Beside the arm: the target and the actual end-effector frames, a trail of desired (red) and
actual (blue) points like the paper's Fig. 7, uPlot charts of the position and orientation error
like Figs. 5-6, and a telemetry panel.

Cost control (viser's property setters cost ~25 us each): only values that changed are written,
the arm is redrawn at most ARM_REFRESH_HZ times a second (a viewer's display cannot show more;
the newest state waits in `_pending` and `flush()` writes it), and charts, trail and telemetry at
most SLOW_REFRESH_HZ times a second.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque

import numpy as np
import viser
import viser.uplot

from app.pose import matrix_to_quaternion
from app.robot import Robot

TRAIL_POINTS = 3000
PLOT_POINTS = 600
SLOW_REFRESH_HZ = 10.0
ARM_REFRESH_HZ = 120.0
STEEL, JOINT, MAST, BASE = (150, 160, 175), (240, 140, 40), (200, 200, 205), (70, 75, 85)
LINK_RADIUS, JOINT_RADIUS = 0.07, 0.1


def _z_to(direction: np.ndarray) -> np.ndarray:
    """Quaternion (w, x, y, z) turning +z onto `direction` (cylinders stand along +z)."""
    d = direction / np.linalg.norm(direction)
    axis = np.cross([0.0, 0.0, 1.0], d)
    s, c = float(np.linalg.norm(axis)), float(d[2])
    if s < 1e-12:
        return np.array([1.0, 0, 0, 0]) if c > 0 else np.array([0.0, 1.0, 0, 0])
    half = math.atan2(s, c) / 2
    return np.r_[math.cos(half), axis / s * math.sin(half)]


def _dh_local(frames: np.ndarray) -> list[np.ndarray]:
    """Each joint's DH transform relative to the previous frame."""
    return [np.linalg.inv(frames[i]) @ frames[i + 1] for i in range(len(frames) - 1)]


class ArmScene:
    """Draws one robot in a viser server and mirrors teleop / solve states into it."""

    def __init__(self, server: viser.ViserServer, robot: Robot, reach: float,
                 z_range: tuple[float, float]) -> None:
        self.server, self.robot = server, robot
        self._lock = threading.Lock()
        self._t0 = time.monotonic()
        self._last_slow = -math.inf
        self._last_arm = -math.inf
        self._pending: dict | None = None
        self._written: dict[tuple[int, str], tuple] = {}
        self._desired: deque[np.ndarray] = deque(maxlen=TRAIL_POINTS)
        self._actual: deque[np.ndarray] = deque(maxlen=TRAIL_POINTS)
        self._plot: deque[tuple[float, float, float]] = deque(maxlen=PLOT_POINTS)
        self._z_mid = 0.5 * (z_range[0] + z_range[1])
        self._reach = reach
        server.gui.configure_theme(show_share_button=False, dark_mode=True)
        server.scene.set_up_direction("+z")
        server.initial_camera.position = (1.5 * reach + 1.5, -1.5 * reach - 1.5, -2.0)
        server.initial_camera.look_at = (0.0, 0.0, self._z_mid)
        self._build_static(z_range)
        self._build_arm()
        self._build_gui()
        self.update_arm(np.array(robot.home), None)

    # ----- construction ------------------------------------------------------------------------
    def _build_static(self, z_range: tuple[float, float]) -> None:
        scene = self.server.scene
        scene.add_grid("/floor", width=2 * self._reach + 2, height=2 * self._reach + 2,
                       position=(0.0, 0.0, z_range[0] - 0.2), cell_size=0.5)
        scene.add_box("/gantry", color=BASE, dimensions=(1.4, 1.4, 0.25), position=(0, 0, 0.2))
        self.target_frame = scene.add_frame("/target", axes_length=0.35, axes_radius=0.02)
        self.ee_frame = scene.add_frame("/ee", axes_length=0.25, axes_radius=0.03)
        empty = np.zeros((0, 3), dtype=np.float32)
        # Hidden while empty: the client rejects a zero-length colour buffer.
        self.trail_desired = scene.add_point_cloud("/trail/desired", empty, (230, 40, 40),
                                                   point_size=0.03, precision="float32",
                                                   visible=False)
        self.trail_actual = scene.add_point_cloud("/trail/actual", empty, (40, 110, 240),
                                                  point_size=0.03, precision="float32",
                                                  visible=False)

    def _build_arm(self) -> None:
        scene, robot = self.server.scene, self.robot
        local = _dh_local(robot.frames(np.array(robot.home)))
        self.frames: list[viser.FrameHandle] = []
        self.axial: list[viser.CylinderHandle] = []
        path = "/arm/f0"
        scene.add_frame(path, show_axes=False)
        for j, (joint, T) in enumerate(zip(robot.joints, local, strict=True)):
            parent = path
            path = f"{path}/f{j + 1}"
            frame = scene.add_frame(path, show_axes=False, position=T[:3, 3],
                                    wxyz=matrix_to_quaternion(T[:3, :3]))
            self.frames.append(frame)
            radius = JOINT_RADIUS * (1.6 if joint.kind == "prismatic" else 1.0)
            color = MAST if joint.kind == "prismatic" else STEEL
            # Along z_{j-1} by d (length varies for a prismatic joint: scaled on update).
            self.axial.append(scene.add_cylinder(f"{parent}/axial{j + 1}", radius=radius * 0.7,
                                                 height=1.0, color=color))
            scene.add_icosphere(f"{parent}/joint{j + 1}", radius=radius, color=JOINT)
            if abs(joint.a) > 1e-9:  # along x_j by a, fixed in frame j
                scene.add_cylinder(f"{path}/link{j + 1}", radius=LINK_RADIUS, height=abs(joint.a),
                                   color=STEEL, position=(-joint.a / 2, 0.0, 0.0),
                                   wxyz=_z_to(np.array([1.0, 0.0, 0.0])))
        scene.add_box(f"{path}/tool", color=JOINT, dimensions=(0.12, 0.12, 0.12))

    def _build_gui(self) -> None:
        gui = self.server.gui
        self.telemetry = gui.add_markdown("**status** waiting")
        top = gui.add_button("Top view (Fig. 7)")
        side = gui.add_button("Side view")
        clear = gui.add_button("Clear trail")
        top.on_click(lambda event: self._camera(event.client, top_view=True))
        side.on_click(lambda event: self._camera(event.client, top_view=False))
        clear.on_click(lambda _: self.clear_trail())
        x_scale = {"x": viser.uplot.Scale(time=False, auto=True)}
        empty = (np.zeros(0), np.zeros(0))
        self.position_plot = gui.add_uplot(
            empty, (viser.uplot.Series(label="t (s)"),
                    viser.uplot.Series(label="position error (mm)", stroke="#e6492d", width=2)),
            title="Position error (cf. Fig. 5)", scales=x_scale, aspect=2.0)
        self.orientation_plot = gui.add_uplot(
            empty, (viser.uplot.Series(label="t (s)"),
                    viser.uplot.Series(label="orientation error (mrad)", stroke="#2d7be6",
                                       width=2)),
            title="Orientation error (cf. Fig. 6)", scales=x_scale, aspect=2.0)

    def _camera(self, client: viser.ClientHandle | None, top_view: bool) -> None:
        if client is None:
            return
        with client.atomic():
            if top_view:
                client.camera.position = (0.0, 0.0, 4.0)
                client.camera.look_at = (0.0, 0.0, self._z_mid)
                client.camera.up_direction = (0.0, 1.0, 0.0)
            else:
                client.camera.up_direction = (0.0, 0.0, 1.0)
                client.camera.position = (3 * self._reach + 3, -3 * self._reach - 3, 1.0)
                client.camera.look_at = (0.0, 0.0, self._z_mid)

    # ----- updates -----------------------------------------------------------------------------
    def _set(self, handle: object, attr: str, value: object) -> None:
        """Write a handle property only when it changed (caller holds the lock)."""
        key = (id(handle), attr)
        flat = tuple(np.ravel(value).tolist()) if not isinstance(value, bool) else (value,)
        if self._written.get(key) != flat:
            self._written[key] = flat
            setattr(handle, attr, value)

    def update_arm(self, q: np.ndarray, target_pose: dict | None) -> None:
        """Move the arm (and the target frame) to joints q in one atomic group."""
        frames = self.robot.frames(q)
        local = _dh_local(frames)
        T = frames[-1]
        with self._lock, self.server.atomic():
            for frame, Tl in zip(self.frames, local, strict=True):
                self._set(frame, "position", Tl[:3, 3])
                self._set(frame, "wxyz", matrix_to_quaternion(Tl[:3, :3]))
            for cyl, Tl in zip(self.axial, local, strict=True):
                d = float(Tl[2, 3])  # the offset along z_{j-1}
                visible = abs(d) > 1e-9
                self._set(cyl, "visible", visible)
                if visible:
                    self._set(cyl, "scale", (1.0, 1.0, abs(d)))
                    self._set(cyl, "position", (0.0, 0.0, d / 2))
            self._set(self.ee_frame, "position", T[:3, 3])
            self._set(self.ee_frame, "wxyz", matrix_to_quaternion(T[:3, :3]))
            if target_pose is not None:
                self._set(self.target_frame, "position", np.asarray(target_pose["position"]))
                self._set(self.target_frame, "wxyz", np.asarray(target_pose["quaternion"]))

    def show_state(self, state: dict, moving: bool) -> None:
        """Mirror a teleop state: the arm at ARM_REFRESH_HZ at most (the newest state is kept
        for `flush`), trail, plots and telemetry at SLOW_REFRESH_HZ."""
        now = time.monotonic()
        if moving and now - self._last_arm < 1.0 / ARM_REFRESH_HZ:
            self._pending = state
        else:
            self._draw(state, now)
        with self._lock:
            if moving:
                self._desired.append(np.asarray(state["target"]["position"], dtype=np.float32))
                self._actual.append(np.asarray(state["pose"]["position"], dtype=np.float32))
            self._plot.append((now - self._t0, 1000 * state["position_error"],
                               1000 * state["orientation_error"]))
            slow_due = now - self._last_slow >= 1.0 / SLOW_REFRESH_HZ
            if slow_due:
                self._last_slow = now
        if slow_due or not moving:
            self._refresh_slow(state)

    @property
    def has_pending(self) -> bool:
        return self._pending is not None

    def flush(self) -> None:
        """Draw a state held back by the arm's refresh limit (called by the station's ticker)."""
        state = self._pending
        if state is not None:
            self._draw(state, time.monotonic())

    def _draw(self, state: dict, now: float) -> None:
        self._pending = None
        self._last_arm = now
        self.update_arm(np.asarray(state["joints"]), state["target"])

    def _refresh_slow(self, state: dict) -> None:
        with self._lock:
            desired = np.array(self._desired, dtype=np.float32).reshape(-1, 3)
            actual = np.array(self._actual, dtype=np.float32).reshape(-1, 3)
            plot = np.array(self._plot).reshape(-1, 3)
        with self.server.atomic():
            self.trail_desired.points = desired
            self.trail_actual.points = actual
            self.trail_desired.colors = np.tile(np.array([230, 40, 40], np.uint8), (len(desired), 1))
            self.trail_actual.colors = np.tile(np.array([40, 110, 240], np.uint8), (len(actual), 1))
            self.trail_desired.visible = len(desired) > 0
            self.trail_actual.visible = len(actual) > 0
            self.position_plot.data = (plot[:, 0], plot[:, 1])
            self.orientation_plot.data = (plot[:, 0], plot[:, 2])
            self.telemetry.content = telemetry_markdown(state)

    def clear_trail(self) -> None:
        with self._lock:
            self._desired.clear()
            self._actual.clear()
        with self.server.atomic():
            self.trail_desired.visible = self.trail_actual.visible = False


def telemetry_markdown(state: dict) -> str:
    operator = state.get("operator") or "nobody"
    return (f"**status** `{state['status']}`  \n{state.get('message') or ''}  \n"
            f"**operator** {operator} · **mode** {state.get('mode', '-')} · "
            f"**speed** {state.get('speed', '-')}  \n"
            f"**solve** {state['solve_time_ms']:.3f} ms · "
            f"**samples** {state.get('sample_rate', 0):.0f}/s  \n"
            f"**error** {1000 * state['position_error']:.3f} mm · "
            f"{1000 * state['orientation_error']:.3f} mrad")
