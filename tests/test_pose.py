import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from app.pose import (
    PoseError,
    Target,
    geodesic_angle,
    matrix_to_quaternion,
    matrix_to_rpy,
    pose_dict,
    quaternion_to_matrix,
    rotation_exp,
    rotation_log,
    rpy_to_matrix,
)


def test_rpy_is_intrinsic_xyz(rng):
    for rpy in rng.uniform(-3, 3, size=(200, 3)):
        expected = Rotation.from_euler("XYZ", rpy).as_matrix()
        assert np.allclose(rpy_to_matrix(rpy), expected, atol=1e-12)


def test_rpy_round_trip_including_gimbal_lock(rng):
    samples = list(rng.uniform(-3, 3, size=(200, 3)))
    samples += [np.array([1.57, np.pi / 2, 0.0]), np.array([0.3, -np.pi / 2, 0.7])]
    for rpy in samples:
        R = rpy_to_matrix(rpy)
        back = matrix_to_rpy(R)
        assert np.allclose(rpy_to_matrix(back), R, atol=1e-9)


def test_quaternion_matches_scipy(rng):
    for R in Rotation.random(200, random_state=3).as_matrix():
        q = matrix_to_quaternion(R)
        x, y, z, w = Rotation.from_matrix(R).as_quat()
        expected = np.array([w, x, y, z]) * (1 if w >= 0 else -1)
        assert np.allclose(q, expected, atol=1e-9)
        assert np.allclose(quaternion_to_matrix(q), R, atol=1e-12)


def test_geodesic_angle_matches_scipy_near_zero_and_pi(rng):
    for angle in (1e-9, 1e-4, 0.5, 3.0, np.pi - 1e-7):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        A = Rotation.random(random_state=5).as_matrix()
        B = A @ Rotation.from_rotvec(axis * angle).as_matrix()
        assert geodesic_angle(A, B) == pytest.approx(angle, rel=1e-6, abs=1e-12)


@pytest.mark.parametrize("kwargs, field", [
    ({"position": [1, 2]}, "position"),
    ({"position": [1, 2, float("nan")]}, "position"),
    ({"position": [1, 2, float("inf")]}, "position"),
    ({"position": [1, 2, 3], "rpy": [1, 2]}, "rpy"),
    ({"position": [1, 2, 3], "quaternion": [0, 0, 0, 0]}, "quaternion"),
    ({"position": [1, 2, 3], "rpy": [0, 0, 0], "quaternion": [1, 0, 0, 0]}, "not both"),
    ({"position": "abc"}, "position"),
])
def test_bad_targets_name_the_field(kwargs, field):
    with pytest.raises(PoseError, match=field):
        Target.build(**kwargs)


def test_rotation_exp_log_match_scipy(rng):
    for angle in (0.0, 1e-8, 0.3, 2.0, np.pi - 1e-6):
        axis = rng.normal(size=3)
        v = axis / np.linalg.norm(axis) * angle
        R = Rotation.from_rotvec(v).as_matrix()
        assert np.allclose(rotation_exp(v), R, atol=1e-12)
        assert np.allclose(rotation_exp(rotation_log(R)), R, atol=1e-9)


def test_target_toward_is_a_straight_geodesic_step(rng):
    A = Target(np.zeros(3), Rotation.random(random_state=1).as_matrix())
    B = Target(np.array([1.0, 2.0, -3.0]), Rotation.random(random_state=2).as_matrix())
    mid = A.toward(B, 0.25)
    assert np.allclose(mid.position, [0.25, 0.5, -0.75])
    total = geodesic_angle(A.rotation, B.rotation)
    assert geodesic_angle(A.rotation, mid.rotation) == pytest.approx(0.25 * total, rel=1e-9)
    assert geodesic_angle(mid.rotation, B.rotation) == pytest.approx(0.75 * total, rel=1e-9)


def test_rpy_rebuilds_the_matrix_next_to_gimbal_lock():
    """pitch = +-pi/2 +- up to 1e-4: the angles must rebuild R to rounding (scipy the oracle)."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(3)
    for offset in (0.0, 1e-12, 1e-9, 1e-7, 1e-4):
        for sign in (-1, 1):
            rpy = np.array([rng.uniform(-3, 3), sign * (np.pi / 2 - offset), rng.uniform(-3, 3)])
            R = Rotation.from_euler("XYZ", rpy).as_matrix()
            back = Rotation.from_euler("XYZ", matrix_to_rpy(R)).as_matrix()
            np.testing.assert_allclose(back, R, atol=1e-12)


def test_a_targets_goal_is_its_homogeneous_pose_built_once():
    """The kernels' (4, 4) goal: the rotation and position in place, identity rotation for a
    position-only target, a proper last row; one array per target (cached by hand)."""
    rng = np.random.default_rng(5)
    R = rotation_exp(rng.normal(size=3))
    p = rng.normal(size=3)
    full, point = Target(p, R), Target(p)
    expected = np.block([[R, p[:, None]], [np.zeros((1, 3)), np.ones((1, 1))]])
    np.testing.assert_array_equal(full.goal, expected)
    expected[:3, :3] = np.eye(3)
    np.testing.assert_array_equal(point.goal, expected)
    assert full.goal is full.goal and point.goal is point.goal
    assert repr(full) == repr(Target(p, R))


def test_the_wire_form_of_a_pose_is_its_position_and_rotation_checked_by_scipy(rng):
    """pose_dict (every answer and state) against scipy: the position, the rpy as intrinsic
    X-Y-Z Euler angles and the quaternion (w >= 0) of the same rotation, gimbal lock included;
    plain floats, and the same as the full pose's Target would say."""
    rotations = list(Rotation.random(100, random_state=5).as_matrix())
    rotations += [rpy_to_matrix(np.array([0.4, np.pi / 2, 0.0])),
                  rpy_to_matrix(np.array([0.4, -np.pi / 2 + 1e-9, 0.2]))]
    for R in rotations:
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, rng.uniform(-2, 2, 3)
        wire = pose_dict(T)
        assert all(type(v) is float for key in wire for v in wire[key])
        assert wire["position"] == T[:3, 3].tolist()
        assert np.allclose(Rotation.from_euler("XYZ", wire["rpy"]).as_matrix(), R, atol=1e-9)
        x, y, z, w = Rotation.from_matrix(R).as_quat()
        assert np.allclose(wire["quaternion"], np.array([w, x, y, z]) * (1 if w >= 0 else -1),
                           atol=1e-9)
        assert wire == Target.of_pose(T).as_dict()
