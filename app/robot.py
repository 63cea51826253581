"""The arm as data: standard-DH rows, joint types and limits; FK, batched FK and the Jacobian.

T_i = Rz(theta) Tz(d) Tx(a) Rx(alpha). A joint's variable q adds `sign * q` to d (prismatic) or to
theta (revolute); `flip: true` makes sign = -1, which is how the paper's mast extends downward
(DESIGN.md: z = -d1; read literally none of Table 3's poses is reachable).

Each joint's link is also a capsule of `radius` (m) for the cell's clearance (app/cell): the
segments the scene draws, along z_{i-1} by d_i and along x_i by a_i, swept by that radius.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import NamedTuple

import numpy as np

from app import dh_kernels
from app.errors import DpsoError

JOINT_KINDS = ("prismatic", "revolute")
LINK_RADIUS = 0.07  # m: a link's capsule radius when its row gives none (the scene's link)
# A joint whose JSON omits them gets max_acceleration = ACCELERATION_PER_VELOCITY * max_velocity
# (full speed in 0.25 s) and max_jerk = JERK_PER_ACCELERATION * max_acceleration (full
# acceleration in 0.1 s): a mid-sized industrial drive's figures, scaled to the joint's speed.
ACCELERATION_PER_VELOCITY = 4.0  # 1/s
JERK_PER_ACCELERATION = 10.0  # 1/s
# A link whose JSON omits its `mass` weighs its capsule's volume at this density: a steel tube
# structure with its drives and cabling, averaged over the tube's whole volume (a rough figure,
# for simulators that load the URDF; an arm's own data belongs in its JSON).
LINK_DENSITY = 1000.0  # kg/m^3
GRAVITY = 9.81  # m/s^2
# A joint whose JSON omits its `effort` gets this many times the static load of holding every
# link outboard of it at full horizontal stretch (its weight, for a prismatic joint).
EFFORT_MARGIN = 2.0


class RobotError(DpsoError, ValueError):
    """A robot description or a joint vector is invalid; the message names the problem."""


class Singularity(NamedTuple):
    """How close a configuration is to a singularity (both 0 at one): Yoshikawa's manipulability
    sqrt(det(J J^T)) and the Jacobian's smallest singular value (m/s or rad/s per joint unit)."""

    manipulability: float
    min_singular_value: float


@dataclass(frozen=True)
class Joint:
    """One DH row with its joint type, position limits and the drive's limits: speed (m/s or
    rad/s), acceleration (/s^2) and jerk (/s^3). max_acceleration and max_jerk are the most any
    commanded step ever asks (an e-stop brakes just short of them); omitted, they follow from
    max_velocity (ACCELERATION_PER_VELOCITY, JERK_PER_ACCELERATION). `radius` (m) is its link's
    capsule's. `mass` (kg) is its link's (omitted: the capsule at LINK_DENSITY) and `effort`
    (N or N m) its drive's force or torque (omitted: Robot sets EFFORT_MARGIN x the static load);
    both are for the URDF's simulators, not the kinematics."""

    name: str
    kind: str
    theta: float
    d: float
    a: float
    alpha: float
    lower: float
    upper: float
    flip: bool = False
    max_velocity: float = 1.0
    max_acceleration: float | None = None
    max_jerk: float | None = None
    radius: float = LINK_RADIUS
    mass: float | None = None
    effort: float | None = None

    @property
    def length(self) -> float:
        """The link's body length (m): along z by d, then along x by a; a prismatic joint's
        body is the tube above the point it moves (its retracted length, `lower`, as the URDF
        draws it)."""
        tube = abs(self.lower) if self.kind == "prismatic" else 0.0
        return tube + abs(self.d) + abs(self.a)

    def __post_init__(self) -> None:
        where = f"joint {self.name!r}"
        if self.kind not in JOINT_KINDS:
            raise RobotError(f"{where}: unknown joint type {self.kind!r} (use prismatic or revolute)")
        velocity = self.max_velocity
        if isinstance(velocity, int | float) and not isinstance(velocity, bool):
            if self.max_acceleration is None:
                object.__setattr__(self, "max_acceleration", ACCELERATION_PER_VELOCITY * velocity)
            if self.max_jerk is None and isinstance(self.max_acceleration, int | float):
                object.__setattr__(self, "max_jerk", JERK_PER_ACCELERATION * self.max_acceleration)
        for key in ("theta", "d", "a", "alpha", "lower", "upper", "max_velocity",
                    "max_acceleration", "max_jerk", "radius", "mass", "effort"):
            value = getattr(self, key)
            if value is None and key in ("mass", "effort"):
                continue
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise RobotError(f"{where}: {key} must be a finite number, got {value!r}")
        for key in ("mass", "effort"):
            if getattr(self, key) is not None and getattr(self, key) <= 0:
                raise RobotError(f"{where}: {key} must be positive")
        if self.mass is None:
            r = self.radius
            object.__setattr__(self, "mass", LINK_DENSITY * math.pi * r * r
                               * (self.length + 4 * r / 3))
        if self.lower > self.upper:
            raise RobotError(f"{where}: lower limit {self.lower} is above upper limit {self.upper}")
        for key in ("max_velocity", "max_acceleration", "max_jerk"):
            if getattr(self, key) <= 0:
                raise RobotError(f"{where}: {key} must be positive")
        if self.radius < 0:
            raise RobotError(f"{where}: radius must not be negative")


@dataclass(frozen=True)
class Robot:
    """A serial DH arm. Joint vectors are ordered as `joints`."""

    name: str
    joints: tuple[Joint, ...]
    home: tuple[float, ...] = ()
    # The kernels' (MODEL_ROWS, dof) array: DH rows, precomputed cos/sin alpha, signs, limits.
    model: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not self.joints:
            raise RobotError("a robot needs at least one joint")
        names = [j.name for j in self.joints]
        if len(set(names)) != len(names):
            raise RobotError(f"joint names must be unique, got {names}")
        js = self.joints
        rows = {dh_kernels.IS_PRISMATIC: [float(j.kind == "prismatic") for j in js],
                dh_kernels.THETA: [j.theta for j in js], dh_kernels.D: [j.d for j in js],
                dh_kernels.A: [j.a for j in js],
                dh_kernels.COS_ALPHA: [math.cos(j.alpha) for j in js],
                dh_kernels.SIN_ALPHA: [math.sin(j.alpha) for j in js],
                dh_kernels.SIGN: [-1.0 if j.flip else 1.0 for j in js],
                dh_kernels.LOWER: [j.lower for j in js], dh_kernels.UPPER: [j.upper for j in js]}
        model = np.empty((dh_kernels.MODEL_ROWS, len(js)))
        for row, values in rows.items():
            model[row] = values
        model.flags.writeable = False
        object.__setattr__(self, "model", model)
        if any(j.effort is None for j in js):
            object.__setattr__(self, "joints", tuple(
                j if j.effort is not None else replace(j, effort=_static_effort(js, i))
                for i, j in enumerate(js)))
        home = self.home or tuple(0.5 * (j.lower + j.upper) for j in js)
        if len(home) != len(js):
            raise RobotError(f"home must have {len(js)} values, got {len(home)}")
        object.__setattr__(self, "home", tuple(float(v) for v in home))
        self.check_joints(self.home, "home")

    @property
    def dof(self) -> int:
        return len(self.joints)

    @property
    def lower(self) -> np.ndarray:
        """Lower joint limits (a read-only view: no copy on the hot path)."""
        return self.model[dh_kernels.LOWER]

    @property
    def upper(self) -> np.ndarray:
        return self.model[dh_kernels.UPPER]

    @property
    def revolute(self) -> np.ndarray:
        """True for each revolute joint (whose angles are equal up to 2 pi)."""
        return self.model[dh_kernels.IS_PRISMATIC] < 0.5

    @property
    def max_velocity(self) -> np.ndarray:
        return np.array([j.max_velocity for j in self.joints])

    @property
    def max_acceleration(self) -> np.ndarray:
        return np.array([j.max_acceleration for j in self.joints])

    @property
    def max_jerk(self) -> np.ndarray:
        return np.array([j.max_jerk for j in self.joints])

    def check_joints(self, q: object, field_name: str = "joints", within_limits: bool = True
                     ) -> np.ndarray:
        """Return q as a new float vector, or raise naming the field (length, finiteness, limits).

        One compiled pass (~1 us): it runs on every warm-started solve and teleop sample.
        """
        try:
            arr = np.array(q, dtype=float)
        except (TypeError, ValueError) as exc:
            raise RobotError(f"{field_name} must be {self.dof} numbers") from exc
        if arr.shape != (self.dof,):
            raise RobotError(f"{field_name} must have {self.dof} numbers, got shape {arr.shape}")
        bad = dh_kernels.first_bad_joint(arr, self.model,
                                         dh_kernels.LIMIT_SLACK if within_limits else math.inf)
        if bad < 0:
            return arr
        if not np.all(np.isfinite(arr)):
            raise RobotError(f"{field_name} must be finite (no NaN or inf)")
        j = self.joints[bad]
        raise RobotError(f"{field_name}[{bad}] = {arr[bad]:.6g} is outside "
                         f"{j.name}'s limits [{j.lower:.6g}, {j.upper:.6g}]")

    def fk(self, q: np.ndarray) -> np.ndarray:
        """Homogeneous end-effector pose (4, 4) of one joint vector."""
        return self.fk_batch(np.asarray(q, dtype=float).reshape(1, -1))[0]

    def fk_batch(self, Q: np.ndarray) -> np.ndarray:
        """End-effector poses (n, 4, 4) of an (n, dof) array, in one compiled pass."""
        # A private C-ordered writable copy: numba compiles one version per array type.
        Q = np.array(Q, dtype=float, order="C")
        return dh_kernels.fk_batch(Q, self.model, np.empty((Q.shape[0], 4, 4)))

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """Geometric Jacobian (6, dof): rows vx, vy, vz, wx, wy, wz in the base frame."""
        J = np.empty((6, self.dof))
        dh_kernels.jacobian(np.array(q, dtype=float), self.model, J)
        return J

    def singularity(self, q: np.ndarray) -> Singularity:
        """Manipulability and smallest singular value at q (compiled, ~2 us): what the teleop
        session slows down on near a singularity, and what every IK result reports."""
        return Singularity(*dh_kernels.singularity(np.array(q, dtype=float), self.model))

    def frames(self, q: np.ndarray) -> np.ndarray:
        """Poses (dof + 1, 4, 4) of every DH frame, base first: what the scene draws."""
        out = [np.eye(4)]
        T = np.eye(4)
        for j, qj in zip(self.joints, np.asarray(q, dtype=float), strict=True):
            sign = -1.0 if j.flip else 1.0
            th = j.theta + (0.0 if j.kind == "prismatic" else sign * qj)
            d = j.d + (sign * qj if j.kind == "prismatic" else 0.0)
            ct, st, ca, sa = math.cos(th), math.sin(th), math.cos(j.alpha), math.sin(j.alpha)
            T = T @ np.array([[ct, -st * ca, st * sa, j.a * ct], [st, ct * ca, -ct * sa, j.a * st],
                              [0.0, sa, ca, d], [0.0, 0.0, 0.0, 1.0]])
            out.append(T)
        return np.array(out)

    def random_joints(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """n joint vectors drawn uniformly inside the limits."""
        return rng.uniform(self.lower, self.upper, size=(n, self.dof))

    def as_dict(self) -> dict:
        """The JSON form, the same fields `from_dict` reads."""
        return {"name": self.name, "joints": [asdict(j) for j in self.joints],
                "home": list(self.home)}

    @classmethod
    def from_dict(cls, data: object) -> Robot:
        """Build and validate a robot from its JSON form; errors name the joint and field."""
        if not isinstance(data, dict):
            raise RobotError("a robot file must hold a JSON object")
        rows = data.get("joints")
        if not isinstance(rows, list) or not rows:
            raise RobotError("'joints' must be a non-empty list")
        allowed = {f for f in Joint.__dataclass_fields__}
        joints = []
        for i, row in enumerate(rows):
            if not isinstance(row, dict):
                raise RobotError(f"joints[{i}] must be an object")
            unknown = set(row) - allowed
            missing = {"kind", "d", "a", "alpha", "theta", "lower", "upper"} - set(row)
            if unknown or missing:
                raise RobotError(f"joints[{i}]: unknown fields {sorted(unknown)}, "
                                 f"missing fields {sorted(missing)}")
            joints.append(Joint(**{"name": f"joint{i + 1}", **row}))
        home = data.get("home") or ()
        if not isinstance(home, list | tuple):
            raise RobotError("'home' must be a list of joint values")
        return cls(name=str(data.get("name", "robot")), joints=tuple(joints), home=tuple(home))

    @classmethod
    def load(cls, path: str | Path) -> Robot:
        """Read a robot JSON file (same fields as `as_dict`)."""
        try:
            data = json.loads(Path(path).read_text())
        except OSError as exc:
            raise RobotError(f"cannot read robot file {path}: {exc.strerror}") from exc
        except json.JSONDecodeError as exc:
            raise RobotError(f"robot file {path} is not valid JSON: {exc}") from exc
        return cls.from_dict(data)


def _static_effort(joints: tuple[Joint, ...], i: int) -> float:
    """EFFORT_MARGIN x the static load on joint i: for a revolute joint, every outboard link's
    weight at the longest lever it can have (the links between laid out in a straight line,
    the link's mass at its middle), for a prismatic one their weight."""
    lever, load = 0.0, 0.0
    for link in joints[i:]:
        if joints[i].kind == "prismatic":
            load += link.mass * GRAVITY
        else:
            load += link.mass * GRAVITY * (lever + link.length / 2)
            lever += link.length
    return EFFORT_MARGIN * max(load, 1e-9)


def paper_robot() -> Robot:
    """The paper's 6-DOF arm (Tables 1 and 2) with the downward telescopic mast.

    Drive limits (the paper gives none; these are ours): the mast carries the whole arm and its
    tooling down a 7.5 m stroke, so it accelerates and changes acceleration far more gently
    (1 m/s^2, 4 m/s^3: full speed in ~0.6 s) than the shoulder and upper arm (3 rad/s^2), which
    swing the 0.8 m arm, and the light wrist and tool (6 and 8 rad/s^2), which move little mass.

    Capsule radii (the paper gives none either): the mast is the thick one (0.15 m), the upper
    arm 0.08 m, the forearm (elbow's link) 0.07 m, the tool 0.05 m. The shoulder's and wrist's
    links have no length (d = a = 0), so their radius bounds nothing.

    Masses and efforts (for simulators loading the URDF; nor does the paper give them) are the
    estimates `Joint` and `Robot` make from the capsules: about 191 kg of mast tube, 17 kg of
    upper arm, 14 kg of forearm, 6 kg of tool and 2 kg at each of the shoulder and wrist, and
    twice the static load at full stretch (the mast 4.6 kN).
    """
    pi = math.pi
    return Robot(name="dpso-paper-arm", joints=(
        Joint("mast", "prismatic", 0.0, 0.0, 0.0, 0.0, 2.5, 10.0, flip=True, max_velocity=0.5,
              max_acceleration=1.0, max_jerk=4.0, radius=0.15),
        Joint("shoulder", "revolute", 0.0, 0.0, 0.0, -pi / 2, -2 * pi, 2 * pi, max_velocity=1.0,
              max_acceleration=3.0, max_jerk=20.0, radius=0.08),
        Joint("upper_arm", "revolute", 0.0, 0.75, 0.0, pi / 2, -2 * pi, 2 * pi, max_velocity=1.0,
              max_acceleration=3.0, max_jerk=20.0, radius=0.08),
        Joint("elbow", "revolute", 0.0, 0.0, 0.82, 0.0, -3 * pi / 4, 3 * pi / 4, max_velocity=1.2,
              max_acceleration=4.0, max_jerk=30.0, radius=0.07),
        Joint("wrist", "revolute", 0.0, 0.0, 0.0, pi / 2, -3 * pi / 4, 3 * pi / 4, max_velocity=1.5,
              max_acceleration=6.0, max_jerk=50.0, radius=0.07),
        Joint("tool", "revolute", 0.0, 0.73, 0.0, 0.0, -2 * pi, 2 * pi, max_velocity=2.0,
              max_acceleration=8.0, max_jerk=60.0, radius=0.05),
    ), home=(5.0, 0.0, 0.0, 0.5, 0.5, 0.0))
