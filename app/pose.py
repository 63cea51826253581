"""Poses and rotations: intrinsic X-Y-Z roll-pitch-yaw, quaternions (w, x, y, z), pose errors.

Conventions (DESIGN.md): R = Rx(roll) @ Ry(pitch) @ Rz(yaw); orientation error is the geodesic
angle of R_target^T R_actual, position error the Euclidean distance. Nothing here differences RPY
angles, because pitch = +-pi/2 (Table 3, pose 3) is this convention's gimbal lock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from app.errors import DpsoError


class PoseError(DpsoError, ValueError):
    """A pose argument is malformed; the message names the field."""


def finite_vector(value: object, length: int, field: str) -> np.ndarray:
    """Return `value` as a float vector of `length`, or raise naming `field`. (A list of
    finite floats, what the wire gives, is checked in plain floats: numpy's per-call cost on
    three numbers is most of a request's validation.)"""
    if type(value) is list and len(value) == length and \
            all(type(v) is float and math.isfinite(v) for v in value):
        return np.array(value)
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise PoseError(f"{field} must be {length} numbers") from exc
    if arr.shape != (length,):
        raise PoseError(f"{field} must have {length} numbers, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise PoseError(f"{field} must be finite (no NaN or inf)")
    return arr


def rpy_to_matrix(rpy: np.ndarray) -> np.ndarray:
    """Intrinsic X-Y-Z: R = Rx(roll) Ry(pitch) Rz(yaw)."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = (math.cos(r), math.sin(r), math.cos(p), math.sin(p),
                              math.cos(y), math.sin(y))
    return np.array([
        [cp * cy, -cp * sy, sp],
        [cr * sy + sr * sp * cy, cr * cy - sr * sp * sy, -sr * cp],
        [sr * sy - cr * sp * cy, sr * cy + cr * sp * sy, cr * cp],
    ])


def matrix_to_rpy(R: np.ndarray) -> np.ndarray:
    """Inverse of `rpy_to_matrix`; at gimbal lock (|pitch| = pi/2) yaw is set to 0.

    Next to the lock, roll's usual formula divides by cos(pitch); there roll is solved from the
    second row given yaw and pitch instead (a 2x2 system with determinant -sin(pitch)), so the
    angles rebuild R to rounding everywhere."""
    return np.array(_rpy(np.asarray(R).tolist()))


def _rpy(R: list[list[float]]) -> list[float]:
    """matrix_to_rpy on the rows of R as floats (the wire's form, without arrays between)."""
    cp = math.hypot(R[0][0], R[0][1])
    sp = float(R[0][2])
    pitch = math.atan2(sp, cp)  # not asin: accurate next to +-pi/2 too
    # At the lock itself only roll +- yaw is defined: the first row is (0, 0, +-1), so yaw is
    # atan2(0, 0) = 0 and the second row's system puts all of it into roll.
    yaw = math.atan2(-R[0][1], R[0][0]) if cp > 0.0 else 0.0
    if cp > 0.5:
        return [math.atan2(-R[1][2], R[2][2]), pitch, yaw]
    cy, sy = math.cos(yaw), math.sin(yaw)
    roll = math.atan2((cy * R[1][0] - sy * R[1][1]) / math.sin(pitch),
                      sy * R[1][0] + cy * R[1][1])
    return [roll, pitch, yaw]


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) to a rotation matrix; the input is normalised first."""
    w, x, y, z = (float(v) for v in q)
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if norm < 1e-12:
        raise PoseError("quaternion must not be zero")
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Rotation matrix to a unit quaternion (w, x, y, z) with w >= 0 (Shepperd's method), in
    plain floats (every answer and every state carries one)."""
    return np.array(_quaternion(np.asarray(R).tolist()))


def _quaternion(R: list[list[float]]) -> list[float]:
    """matrix_to_quaternion on the rows of R as floats."""
    tr = R[0][0] + R[1][1] + R[2][2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [0.25 * s, (R[2][1] - R[1][2]) / s, (R[0][2] - R[2][0]) / s, (R[1][0] - R[0][1]) / s]
    elif R[0][0] > R[1][1] and R[0][0] > R[2][2]:
        s = 2.0 * math.sqrt(1.0 + R[0][0] - R[1][1] - R[2][2])
        q = [(R[2][1] - R[1][2]) / s, 0.25 * s, (R[0][1] + R[1][0]) / s, (R[0][2] + R[2][0]) / s]
    elif R[1][1] > R[2][2]:
        s = 2.0 * math.sqrt(1.0 + R[1][1] - R[0][0] - R[2][2])
        q = [(R[0][2] - R[2][0]) / s, (R[0][1] + R[1][0]) / s, 0.25 * s, (R[1][2] + R[2][1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + R[2][2] - R[0][0] - R[1][1])
        q = [(R[1][0] - R[0][1]) / s, (R[0][2] + R[2][0]) / s, (R[1][2] + R[2][1]) / s, 0.25 * s]
    norm = math.sqrt(sum(v * v for v in q))
    sign = -1.0 if q[0] < 0 else 1.0
    return [sign * v / norm for v in q]


def z_onto(direction: np.ndarray) -> np.ndarray:
    """Quaternion (w, x, y, z) turning +z onto `direction` (cylinders and planes stand along
    +z)."""
    d = direction / np.linalg.norm(direction)
    axis = np.cross([0.0, 0.0, 1.0], d)
    s, c = float(np.linalg.norm(axis)), float(d[2])
    if s < 1e-12:
        return np.array([1.0, 0, 0, 0]) if c > 0 else np.array([0.0, 1.0, 0, 0])
    half = math.atan2(s, c) / 2
    return np.r_[math.cos(half), axis / s * math.sin(half)]


def geodesic_angle(R_target: np.ndarray, R_actual: np.ndarray) -> float:
    """Angle of R_target^T R_actual in [0, pi], accurate near 0 and near pi."""
    D = R_target.T @ R_actual
    sin_part = 0.5 * math.sqrt((D[2, 1] - D[1, 2]) ** 2 + (D[0, 2] - D[2, 0]) ** 2
                               + (D[1, 0] - D[0, 1]) ** 2)
    cos_part = 0.5 * (D[0, 0] + D[1, 1] + D[2, 2] - 1.0)
    return math.atan2(sin_part, cos_part)


def rotation_exp(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues: the rotation matrix of a rotation vector (axis * angle). In plain floats: the
    teleop loop calls it every step, and numpy's per-call overhead on 3x3 is most of its cost."""
    x, y, z = (float(v) for v in rotvec)
    angle = math.sqrt(x * x + y * y + z * z)
    if angle < 1e-12:
        return np.eye(3)
    x, y, z = x / angle, y / angle, z / angle
    s, c = math.sin(angle), math.cos(angle)
    t = 1.0 - c
    return np.array([[c + t * x * x, t * x * y - s * z, t * x * z + s * y],
                     [t * x * y + s * z, c + t * y * y, t * y * z - s * x],
                     [t * x * z - s * y, t * y * z + s * x, c + t * z * z]])


def rotation_log(R: np.ndarray) -> np.ndarray:
    """The rotation vector of R (inverse of `rotation_exp`), robust near 0 and near pi."""
    v = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    s = float(np.linalg.norm(v))
    angle = math.atan2(s, 0.5 * (np.trace(R) - 1.0))
    if s > 1e-9:
        return v * (angle / s)
    if angle < 1.0:
        return v
    # angle ~ pi: the axis is the dominant column of (R + I) / 2 = a a^T.
    B = 0.5 * (R + np.eye(3))
    i = int(np.argmax(np.diag(B)))
    return B[:, i] / math.sqrt(B[i, i]) * angle


@dataclass(frozen=True)
class Target:
    """What IK is asked for: a position, and an orientation unless the target is position only."""

    position: np.ndarray
    rotation: np.ndarray | None = None

    @classmethod
    def build(cls, position: object, rpy: object | None = None,
              quaternion: object | None = None) -> Target:
        """Validate the wire fields (position, optional rpy or quaternion) into a target."""
        pos = finite_vector(position, 3, "position")
        if rpy is not None and quaternion is not None:
            raise PoseError("give rpy or quaternion, not both")
        rotation = None
        if rpy is not None:
            rotation = rpy_to_matrix(finite_vector(rpy, 3, "rpy"))
        elif quaternion is not None:
            rotation = quaternion_to_matrix(finite_vector(quaternion, 4, "quaternion"))
        return cls(pos, rotation)

    @classmethod
    def of_pose(cls, T: np.ndarray) -> Target:
        """The full-pose target a homogeneous pose (4, 4) describes (copies, not views)."""
        return cls(T[:3, 3].copy(), T[:3, :3].copy())

    @property
    def position_only(self) -> bool:
        return self.rotation is None

    @property
    def goal(self) -> np.ndarray:
        """The target as one contiguous (4, 4) pose (identity rotation when position only): the
        form the compiled kernels take, built once per target. Cached by hand: Python 3.11's
        cached_property takes a lock, and with np.eye that was 8 us of a 30 us warm start."""
        goal = self.__dict__.get("_goal")
        if goal is None:
            goal = np.zeros((4, 4))
            goal[:3, 3] = self.position
            if self.rotation is None:
                goal[0, 0] = goal[1, 1] = goal[2, 2] = 1.0
            else:
                goal[:3, :3] = self.rotation
            goal[3, 3] = 1.0
            object.__setattr__(self, "_goal", goal)  # frozen: the cache is not a field
        return goal

    def toward(self, other: Target, fraction: float) -> Target:
        """The pose `fraction` of the way to `other` (straight line, geodesic rotation)."""
        position = self.position + fraction * (other.position - self.position)
        if self.rotation is None or other.rotation is None:
            return Target(position, other.rotation)
        step = rotation_exp(fraction * rotation_log(self.rotation.T @ other.rotation))
        return Target(position, self.rotation @ step)

    def errors(self, T: np.ndarray) -> tuple[float, float]:
        """(position error m, orientation error rad) of the homogeneous pose T to this target."""
        pos_err = math.dist(T[:3, 3], self.position)
        ori_err = 0.0 if self.rotation is None else geodesic_angle(self.rotation, T[:3, :3])
        return pos_err, ori_err

    def as_dict(self) -> dict:
        """The wire form: position, and rpy + quaternion when an orientation is set."""
        if self.rotation is None:
            return {"position": self.position.tolist()}
        return _wire(self.position.tolist(), np.asarray(self.rotation).tolist())


def pose_dict(T: np.ndarray) -> dict:
    """The wire form of a homogeneous pose: position, rpy and quaternion (Target.as_dict's of
    its full pose), from its rows as floats: every answer and every state carries one."""
    rows = np.asarray(T).tolist()
    return _wire([row[3] for row in rows[:3]], [row[:3] for row in rows[:3]])


def _wire(position: list[float], R: list[list[float]]) -> dict:
    """A full pose's wire form from its position and rotation rows as floats."""
    return {"position": position, "rpy": _rpy(R), "quaternion": _quaternion(R)}
