"""What Foxglove draws in 3D from a recording: the channels app/recording.py writes beside its
JSON ones, in the schemas of the foxglove-sdk package (protobuf), never hand-copied ones.

  /tf                 foxglove.FrameTransforms, one per state: world -> base_link -> each joint's
                      link -> tool0, the URDF's link names (so its URDF layer and /tf agree)
  /target             foxglove.SceneUpdate, one per state: the target (a sphere, with its axes
                      when it has an orientation)
  /cell               foxglove.SceneUpdate, once: the cell's obstacles (a plane: a large thin cube)
  /robot_description  the URDF as std_msgs/String ({"data": "<robot ...>"}, JSON), once: the
                      topic Foxglove's URDF layer loads a robot from

The once-only ones are written at the session's first instant and their entities never expire
(lifetime 0, frame-locked): Foxglove's player backfills, on every seek, the last message of each
topic at or before the cursor, and no cursor is before a recording's first message. `world` is
the station's base frame (the cell's and the targets' frame); world -> base_link is the identity.
Stamps are the states' log times (the recording's clock; a state's `time` is the station's
monotonic one).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np
from foxglove.messages import (
    ArrowPrimitive,
    Color,
    CubePrimitive,
    CylinderPrimitive,
    Duration,
    FrameTransform,
    FrameTransforms,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    Timestamp,
    Vector3,
)

from app.cell import Box, Cell, Cylinder, Plane, Sphere
from app.pose import matrix_to_quaternion, z_onto
from app.robot import Robot
from app.urdf import BASE_LINK, TOOL_LINK, link_name

TF, TARGET, CELL, ROBOT_DESCRIPTION = "/tf", "/target", "/cell", "/robot_description"
WORLD = "world"
STRING_SCHEMA = {"type": "object", "properties": {"data": {"type": "string"}},
                 "required": ["data"]}  # std_msgs/String, as Foxglove's URDF layer reads it
OBSTACLE = Color(r=0.47, g=0.51, b=0.59, a=0.45)  # the viser scene's obstacle grey
TARGET_COLOUR = Color(r=0.92, g=0.2, b=0.18, a=1.0)  # and its target red
AXES = (Color(r=0.9, g=0.1, b=0.1, a=1.0), Color(r=0.1, g=0.8, b=0.1, a=1.0),
        Color(r=0.1, g=0.3, b=0.95, a=1.0))
TARGET_RADIUS, AXIS_LENGTH = 0.06, 0.4  # m
PLANE_THICKNESS = 0.01  # m: a plane is drawn as a cube this thin, its top face on the plane
IDENTITY = (1.0, 0.0, 0.0, 0.0)
# made once and shared by every message that holds them
ORIGIN, UNTURNED = Vector3(x=0.0, y=0.0, z=0.0), Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
FOREVER = Duration(sec=0, nsec=0)  # an entity's lifetime: until it is replaced
TARGET_SIZE = Vector3(x=2 * TARGET_RADIUS, y=2 * TARGET_RADIUS, z=2 * TARGET_RADIUS)
# arrows along x, y, z: an arrow points along its +x
ARROW_TURNS = (IDENTITY, (math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)),
               (math.sqrt(0.5), 0.0, -math.sqrt(0.5), 0.0))


def schemas() -> dict[str, tuple[str, str, bytes]]:
    """topic -> (schema name, schema encoding, schema data) of every channel here."""
    tf, scene = FrameTransforms.get_schema(), SceneUpdate.get_schema()
    return {TF: (tf.name, tf.encoding, tf.data), TARGET: (scene.name, scene.encoding, scene.data),
            CELL: (scene.name, scene.encoding, scene.data),
            ROBOT_DESCRIPTION: ("std_msgs/String", "jsonschema",
                                json.dumps(STRING_SCHEMA).encode())}


def message_encoding(topic: str) -> str:
    return "json" if topic == ROBOT_DESCRIPTION else "protobuf"


def robot_description(urdf: str) -> bytes:
    return json.dumps({"data": urdf}).encode()


def _stamp(ns: int) -> Timestamp:
    return Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def _quaternion(wxyz: tuple[float, ...] | np.ndarray) -> Quaternion:
    w, x, y, z = (float(v) for v in wxyz)
    return Quaternion(x=x, y=y, z=z, w=w)


def _pose(position: object, wxyz: tuple[float, ...] | np.ndarray = IDENTITY) -> Pose:
    x, y, z = (float(v) for v in position)  # type: ignore[attr-defined]
    return Pose(position=Vector3(x=x, y=y, z=z), orientation=_quaternion(wxyz))


@dataclass(frozen=True)
class _JointOrigin:
    """Where a URDF joint sits in its parent link (the previous DH row's constant part), and
    how its variable moves the child: about the origin's z (revolute) or along it."""

    parent: str
    child: str
    translation: tuple[float, float, float]
    rotation: tuple[float, float, float, float]  # w, x, y, z
    z_axis: tuple[float, float, float]
    prismatic: bool
    sign: float


class ArmFrames:
    """The /tf of one robot: every link's transform from its parent, at any joint vector, in
    closed form (a quaternion product per revolute joint: no matrix per state)."""

    def __init__(self, robot: Robot) -> None:
        self.robot = robot
        frames = robot.frames(np.zeros(robot.dof))  # each row's constant part: its DH at q = 0
        constants = [np.linalg.inv(frames[i]) @ frames[i + 1] for i in range(robot.dof)]
        origins, parent, before = [], BASE_LINK, np.eye(4)
        for j, constant in zip(robot.joints, constants, strict=True):
            origins.append(_JointOrigin(parent, link_name(j), tuple(before[:3, 3].tolist()),
                                        tuple(matrix_to_quaternion(before[:3, :3]).tolist()),
                                        tuple(before[:3, 2].tolist()), j.kind == "prismatic",
                                        -1.0 if j.flip else 1.0))
            parent, before = link_name(j), constant
        self.origins = origins
        # the last link -> tool0: the last row's constant part
        self.tool = (parent, Vector3(x=float(before[0, 3]), y=float(before[1, 3]),
                                     z=float(before[2, 3])),
                     _quaternion(matrix_to_quaternion(before[:3, :3])))

    def transforms(self, joints: list[float], at: int) -> bytes:
        """The encoded FrameTransforms at `joints`, stamped `at` (ns since the epoch)."""
        if len(joints) != len(self.origins):
            raise ValueError(f"a state has {len(joints)} joints, the robot {len(self.origins)}")
        stamp = _stamp(at)
        out = [FrameTransform(timestamp=stamp, parent_frame_id=WORLD, child_frame_id=BASE_LINK,
                              translation=ORIGIN, rotation=UNTURNED)]
        for o, q in zip(self.origins, joints, strict=True):
            (tx, ty, tz), (w, x, y, z) = o.translation, o.rotation
            move = o.sign * q
            if o.prismatic:
                zx, zy, zz = o.z_axis
                tx, ty, tz = tx + move * zx, ty + move * zy, tz + move * zz
            else:  # the origin's rotation, then Rz(move): a product with (cos, 0, 0, sin)
                c, s = math.cos(move / 2), math.sin(move / 2)
                w, x, y, z = w * c - z * s, x * c + y * s, y * c - x * s, z * c + w * s
            out.append(FrameTransform(timestamp=stamp, parent_frame_id=o.parent,
                                      child_frame_id=o.child,
                                      translation=Vector3(x=tx, y=ty, z=tz),
                                      rotation=Quaternion(x=x, y=y, z=z, w=w)))
        parent, translation, rotation = self.tool
        out.append(FrameTransform(timestamp=stamp, parent_frame_id=parent,
                                  child_frame_id=TOOL_LINK, translation=translation,
                                  rotation=rotation))
        return FrameTransforms(transforms=out).encode()


def _product(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, float, float, float]:
    """The quaternion product a b (w first): rotate by b, then by a."""
    (w1, x1, y1, z1), (w2, x2, y2, z2) = a, b
    return (w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2)


def target_update(target: dict, at: int) -> bytes:
    """The encoded SceneUpdate of a state's `target` (its PoseOut form): a sphere at its
    position, and its x, y, z axes as arrows when it has an orientation (`quaternion`, w
    first)."""
    position, wxyz = target["position"], target.get("quaternion")
    arrows = [] if wxyz is None else [
        ArrowPrimitive(pose=_pose(position, _product(tuple(wxyz), turn)),
                       shaft_length=AXIS_LENGTH * 0.8, shaft_diameter=0.02,
                       head_length=AXIS_LENGTH * 0.2, head_diameter=0.05, color=colour)
        for turn, colour in zip(ARROW_TURNS, AXES, strict=True)]
    entity = SceneEntity(timestamp=_stamp(at), frame_id=WORLD, id="target",
                         lifetime=FOREVER, frame_locked=False,
                         spheres=[SpherePrimitive(pose=_pose(position),
                                                  size=TARGET_SIZE,
                                                  color=TARGET_COLOUR)],
                         arrows=arrows)
    return SceneUpdate(entities=[entity]).encode()


def _size(x: float, y: float, z: float) -> Vector3:
    return Vector3(x=float(x), y=float(y), z=float(z))


def obstacle_entity(o: Box | Sphere | Cylinder | Plane, at: int, plane_size: float) -> SceneEntity:
    """One obstacle as a SceneEntity named after it, in the world frame, never expiring."""
    shapes: dict[str, list] = {}
    if isinstance(o, Box):
        shapes["cubes"] = [CubePrimitive(pose=_pose(o.center, matrix_to_quaternion(o.rotation)),
                                         size=_size(*o.size), color=OBSTACLE)]
    elif isinstance(o, Sphere):
        shapes["spheres"] = [SpherePrimitive(pose=_pose(o.center),
                                             size=_size(*(3 * (2 * o.radius,))),
                                             color=OBSTACLE)]
    elif isinstance(o, Cylinder):
        shapes["cylinders"] = [CylinderPrimitive(
            pose=_pose(o.center, matrix_to_quaternion(o.rotation)),
            size=_size(2 * o.radius, 2 * o.radius, o.length), bottom_scale=1.0, top_scale=1.0,
            color=OBSTACLE)]
    else:  # centred under the base; the solid side is below: the cube's top face lies on it
        normal = np.array(o.normal, dtype=float) / np.linalg.norm(o.normal)
        centre = (normal @ np.array(o.point, dtype=float) - PLANE_THICKNESS / 2) * normal
        shapes["cubes"] = [CubePrimitive(pose=_pose(centre, z_onto(normal)),
                                         size=_size(plane_size, plane_size, PLANE_THICKNESS),
                                         color=OBSTACLE)]
    return SceneEntity(timestamp=_stamp(at), frame_id=WORLD, id=o.name,
                       lifetime=FOREVER, frame_locked=True, **shapes)


def cell_update(cell: Cell, at: int, plane_size: float) -> bytes:
    """The encoded SceneUpdate of every obstacle of `cell` (a plane: `plane_size` m square)."""
    return SceneUpdate(entities=[obstacle_entity(o, at, plane_size)
                                 for o in cell.obstacles]).encode()
