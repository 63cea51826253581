"""Optional adapters to third-party IK solvers, run side by side with ours in the benchmark.

The benchmark follows the TRAC-IK protocol: reachable targets from FK of random joints, every
solver seeded at random inside the limits, and every answer re-checked by our own FK. The solver
packages live in the "bench" extra, so they are imported lazily and a missing one is skipped.
Each adapter converts our DH rows to the solver's own model and checks at construction that the
two FKs agree, so a conversion slip fails loudly instead of skewing the figures.
"""

from __future__ import annotations

import contextlib
import math
import xml.etree.ElementTree as ET
from collections.abc import Callable
from typing import Protocol

import numpy as np

from app.pose import matrix_to_quaternion
from app.robot import Joint, Robot
from app.urdf import BASE_LINK, robot_urdf
from app.urdf import TOOL_LINK as TIP_LINK

FK_CHECK_SAMPLES = 16
FK_CHECK_TOLERANCE = 1e-9
# rtb's `tol` bounds E = 0.5 e^T e (e: 6-vector of position and angle-axis error); a margin of
# 10 under our tolerance makes a "success" also pass our FK check, at almost no cost because LM
# converges quadratically near the solution.
RTB_TOLERANCE_MARGIN = 0.1
RTB_ILIMIT = 30  # LM iterations per search
RTB_SLIMIT = 100  # searches: the first from the seed, then random restarts inside the limits
RTB_DAMPING = 0.1
TRACIK_TIMEOUT = 0.005  # s
TRACIK_EPS = 1e-5  # the reference setting; tighter when the benchmark asks a tighter tolerance
WRIST_TIP_LINK = "wrist_tip"
# roboticstoolbox's standard-DH models that the benchmark also solves (the six arms a new user
# was asked to try); joints without limits there get +-2 pi (what UR arms allow).
RTB_MODELS = ("UR5", "Puma560", "Stanford", "LWR4", "IRB140", "KR5")
UNLIMITED = 2 * math.pi


class Baseline(Protocol):
    """A third-party IK solver behind our joint order, limits and pose convention."""

    name: str

    def solve(self, target: np.ndarray, seed: np.ndarray, position_only: bool) -> np.ndarray:
        """Joints (dof,) for a 4x4 target from a (dof,) seed; the best found even on failure."""
        ...


def available_baselines(robot: Robot, tolerance_position: float, tolerance_orientation: float,
                        tracik_timeout: float = TRACIK_TIMEOUT) -> list[Baseline]:
    """Adapters for whichever of roboticstoolbox-python / pytracik import; [] when none do.

    TRAC-IK stops on a wall-clock timeout, so on a loaded machine it finds less: the tests,
    which check correctness and not speed, give it a longer one.
    """
    out: list[Baseline] = []
    with contextlib.suppress(ImportError):
        out.append(RtbBaseline(robot, tolerance_position, tolerance_orientation))
    with contextlib.suppress(ImportError):
        out.append(TracIkBaseline(robot, min(TRACIK_EPS, RTB_TOLERANCE_MARGIN * min(
            tolerance_position, tolerance_orientation)), tracik_timeout))
    return out


def rtb_model_dicts(names: tuple[str, ...] = RTB_MODELS) -> dict[str, dict]:
    """roboticstoolbox's DH models in the project's robot JSON form (DH rows only: a model's
    base and tool transforms are left out, for our solvers and ik_LM alike)."""
    import roboticstoolbox as rtb

    out = {}
    for name in names:
        model = getattr(rtb.models.DH, name)()
        if model.mdh:
            raise ValueError(f"{name} uses modified DH; the project's model is standard DH")
        joints = []
        for i, link in enumerate(model.links):
            lower, upper = (-UNLIMITED, UNLIMITED) if link.qlim is None else map(float, link.qlim)
            prismatic = bool(link.isprismatic)
            joints.append({"name": f"q{i + 1}", "kind": "prismatic" if prismatic else "revolute",
                           "theta": float(link.theta if prismatic else link.offset),
                           "d": float(link.offset if prismatic else link.d), "a": float(link.a),
                           "alpha": float(link.alpha), "lower": lower, "upper": upper,
                           "flip": bool(link.isflip)})
        out[name] = {"name": name, "joints": joints}
    return out


class RtbBaseline:
    """roboticstoolbox-python's C++ Levenberg-Marquardt `ETS.ik_LM` (Chan damping)."""

    name = "rtb-ik_LM"

    def __init__(self, robot: Robot, tolerance_position: float,
                 tolerance_orientation: float) -> None:
        import roboticstoolbox as rtb

        def link(j: Joint) -> object:
            common = {"a": j.a, "alpha": j.alpha, "flip": j.flip, "qlim": [j.lower, j.upper]}
            if j.kind == "prismatic":
                return rtb.PrismaticDH(theta=j.theta, offset=j.d, **common)
            return rtb.RevoluteDH(d=j.d, offset=j.theta, **common)

        # DHRobot.ets() turns each `offset` into a constant ET, which the C++ solvers need:
        # older releases ignore an offset left on a joint ET, 1.5 rejects it.
        self._ets = rtb.DHRobot([link(j) for j in robot.joints], name=robot.name).ets()
        self._lower, self._upper = robot.lower, robot.upper
        margin = RTB_TOLERANCE_MARGIN
        self._tol_pose = 0.5 * (margin * min(tolerance_position, tolerance_orientation)) ** 2
        self._tol_position = 0.5 * (margin * tolerance_position) ** 2
        self._mask_pose, self._mask_position = np.ones(6), np.array([1.0, 1, 1, 0, 0, 0])
        check_same_fk(robot, self._ets.eval, self.name)

    def solve(self, target: np.ndarray, seed: np.ndarray, position_only: bool) -> np.ndarray:
        tol, mask = ((self._tol_position, self._mask_position) if position_only
                     else (self._tol_pose, self._mask_pose))
        sol = self._ets.ik_LM(np.asarray(target, dtype=float), q0=np.asarray(seed, dtype=float),
                              ilimit=RTB_ILIMIT, slimit=RTB_SLIMIT, tol=tol, mask=mask,
                              joint_limits=True, k=RTB_DAMPING, method="chan")
        return np.clip(sol.q, self._lower, self._upper)


class TracIkBaseline:
    """TRAC-IK (KDL Newton + NLopt SQP raced in two threads) through the pytracik binding.

    The binding does not expose TRAC-IK's Cartesian bounds, so position-only targets go to a
    second chain with a virtual full-range roll-pitch-yaw wrist at the tip: any orientation is
    then reachable at the tip position, and the three wrist joints are dropped from the answer.
    """

    name = "trac-ik"

    def __init__(self, robot: Robot, eps: float = TRACIK_EPS,
                 timeout: float = TRACIK_TIMEOUT) -> None:
        import pytracik

        def make(tip: str) -> object:
            return pytracik.TRAC_IK(BASE_LINK, tip, tracik_urdf(robot), timeout, eps,
                                    pytracik.SolveType.Speed)

        self._ik = pytracik.ik
        self._pose_solver, self._position_solver = make(TIP_LINK), make(WRIST_TIP_LINK)
        self._lower, self._upper = robot.lower, robot.upper
        check_same_fk(robot, lambda q: pytracik.fk(self._pose_solver, q), self.name)

    def solve(self, target: np.ndarray, seed: np.ndarray, position_only: bool) -> np.ndarray:
        target = np.asarray(target, dtype=float)
        seed = np.clip(np.asarray(seed, dtype=float), self._lower, self._upper)
        x, y, z = target[:3, 3]
        if position_only:
            # Any orientation will do; the identity keeps the virtual wrist's seed at zero.
            solver, q0, quat = self._position_solver, np.r_[seed, 0.0, 0.0, 0.0], (1, 0, 0, 0)
        else:
            solver, q0, quat = self._pose_solver, seed, matrix_to_quaternion(target[:3, :3])
        w, qx, qy, qz = quat
        out = self._ik(solver, q0, x, y, z, qx, qy, qz, w)
        # out[0] is the status (< 0: failed, and out[1:] is then uninitialised memory).
        if out[0] < 0:
            return seed
        # TRAC-IK stores limits as float32, so answers may sit ~1e-7 outside ours.
        return np.clip(out[1:1 + seed.size], self._lower, self._upper)


def tracik_urdf(robot: Robot) -> str:
    """The station's own URDF (app.urdf: FK equal to ours) plus a virtual wrist at the tool,
    tool0 -> wrist_x -> wrist_y -> wrist_tip (revolute about x, y, z, +-pi), which only the
    position-only solver's chain reaches."""
    root = ET.fromstring(robot_urdf(robot))
    parent = TIP_LINK
    for name, axis in zip(("wrist_x", "wrist_y", WRIST_TIP_LINK), np.eye(3), strict=True):
        ET.SubElement(root, "link", name=name)
        joint = ET.SubElement(root, "joint", name=f"{name}_joint", type="revolute")
        ET.SubElement(joint, "parent", link=parent)
        ET.SubElement(joint, "child", link=name)
        ET.SubElement(joint, "origin", xyz="0 0 0", rpy="0 0 0")
        ET.SubElement(joint, "axis", xyz=" ".join(repr(float(v)) for v in axis))
        ET.SubElement(joint, "limit", lower=repr(-math.pi), upper=repr(math.pi), effort="0",
                      velocity="1")
        parent = name
    return ET.tostring(root, encoding="unicode")


def check_same_fk(robot: Robot, fk: Callable[[np.ndarray], np.ndarray], name: str) -> None:
    """Raise if a solver's own FK disagrees with ours, i.e. the model conversion is wrong."""
    Q = robot.random_joints(np.random.default_rng(0), FK_CHECK_SAMPLES)
    for q in Q:
        gap = float(np.max(np.abs(np.asarray(fk(q)) - robot.fk(q))))
        if not gap <= FK_CHECK_TOLERANCE:
            raise RuntimeError(f"{name}: its FK differs from ours by {gap:.3g} at q={q.tolist()}")
