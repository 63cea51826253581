"""Independent forward kinematics for the tests: one textbook DH transform per joint multiplied
one by one, sharing no code with app.robot / app.dh_kernels."""

import numpy as np


def _dh(theta, d, a, alpha):
    """Rz(theta) Tz(d) Tx(a) Rx(alpha), the textbook product written out (Craig's standard form)."""
    ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    return np.array([[ct, -st * ca, st * sa, a * ct],
                     [st, ct * ca, -ct * sa, a * st],
                     [0.0, sa, ca, d],
                     [0.0, 0.0, 0.0, 1.0]])


def oracle_fk(robot, q):
    """T = prod Rz(theta) Tz(d) Tx(a) Rx(alpha) with the joint variable added per DESIGN.md."""
    T = np.eye(4)
    for joint, qj in zip(robot.joints, q, strict=True):
        sign = -1.0 if joint.flip else 1.0
        theta = joint.theta + (sign * qj if joint.kind == "revolute" else 0.0)
        d = joint.d + (sign * qj if joint.kind == "prismatic" else 0.0)
        T = T @ _dh(theta, d, joint.a, joint.alpha)
    return T


def oracle_errors(robot, q, position, rotation=None):
    """(position error, geodesic orientation error) of joints q, via the oracle FK and scipy."""
    from scipy.spatial.transform import Rotation

    T = oracle_fk(robot, q)
    pos = float(np.linalg.norm(T[:3, 3] - np.asarray(position)))
    if rotation is None:
        return pos, 0.0
    ori = Rotation.from_matrix(np.asarray(rotation).T @ T[:3, :3]).magnitude()
    return pos, float(ori)


def oracle_singular_values(robot, q, eps=1e-7):
    """Singular values of the geometric Jacobian, by central differences of the oracle FK
    (linear rows: position; angular rows: rotation vector of dR R^T) and numpy's SVD."""
    from scipy.spatial.transform import Rotation

    q = np.asarray(q, dtype=float)
    J = np.empty((6, len(q)))
    for j in range(len(q)):
        dq = np.zeros(len(q))
        dq[j] = eps
        Tp, Tm = oracle_fk(robot, q + dq), oracle_fk(robot, q - dq)
        J[:3, j] = (Tp[:3, 3] - Tm[:3, 3]) / (2 * eps)
        J[3:, j] = Rotation.from_matrix(Tp[:3, :3] @ Tm[:3, :3].T).as_rotvec() / (2 * eps)
    return np.linalg.svd(J, compute_uv=False)


def oracle_local_solve(robot, seed, position, rotation):
    """Exact local least squares from the seed: scipy's bounded trust region on the oracle FK
    (position and rotation-vector residuals), run to convergence."""
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    def residual(q):
        T = oracle_fk(robot, q)
        rotvec = Rotation.from_matrix(np.asarray(rotation) @ T[:3, :3].T).as_rotvec()
        return np.r_[T[:3, 3] - np.asarray(position), rotvec]

    return least_squares(residual, np.asarray(seed, dtype=float), bounds=(robot.lower, robot.upper),
                         xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=2000).x


def oracle_closest_orientation(robot, target, starts, tolerance):
    """The smallest geodesic angle to the target's orientation with the position held: scipy
    SLSQP on the oracle FK (finite-difference gradients), the squared angle subject to
    p(q) = p* and the joint limits, best of the starts within `tolerance` (m) of the position."""
    from scipy.optimize import minimize
    from scipy.spatial.transform import Rotation

    def angle2(q):
        T = oracle_fk(robot, q)
        return Rotation.from_matrix(target.rotation.T @ T[:3, :3]).magnitude() ** 2

    constraint = {"type": "eq", "fun": lambda q: oracle_fk(robot, q)[:3, 3] - target.position}
    best = np.inf
    for start in starts:
        res = minimize(angle2, start, method="SLSQP", constraints=[constraint],
                       bounds=list(zip(robot.lower, robot.upper, strict=True)),
                       options={"maxiter": 200, "ftol": 1e-12})
        q = np.clip(res.x, robot.lower, robot.upper)
        pos, ori = oracle_errors(robot, q, target.position, target.rotation)
        if pos <= tolerance:
            best = min(best, ori)
    return best
