"""Compiled (numba) clearance of the arm's link capsules against the cell and against each other.

Why compiled and closed form: the clearance runs on every control step, ~120 pairs for the
paper's arm in a 30-obstacle cell; a Python call into a collision library costs more than the
distance itself (coal's capsule-capsule is ~50 ns in C++), so one call does it all here.

The capsules are `ends` (n, 6): segment a then b, built from the DH frames by `capsule_ends`
(`caps` rows: JOINT, PART (PART_D along z_{i-1} by d_i, PART_A along x_i by a_i), RADIUS).
An obstacle is one row of `obstacles` (n, OBSTACLE_COLUMNS): its kind, centre (a plane's point),
rotation (world from local, row-major), shape parameters, and bounds that hold it.

Sphere, plane and capsule pairs are closed form. A segment against a box or a cylinder minimises
the solid's signed distance along the segment: it is convex in the segment's parameter t, so the
root of its slope is bracketed and found in a few regula falsi steps. A pair is measured only
when cheap lower bounds say it could be the closest: the gap between axis-aligned boxes, then for
a solid its bounding sphere, the gap along its own axes and its bounding capsule. A distance
<= 0 is a penetration: against a solid, minus the depth of the segment's deepest point, less the
radius; between capsules, minus their exact overlap.

`out` (OUT_SIZE): distance, the link's capsule, the other (a capsule or an obstacle), whether
the other is a capsule, the closest point on the link, on the other, and the unit normal from
the link towards the other (the direction of approach).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from app.dh_kernels import IS_PRISMATIC, JIT, SIGN, chain
from app.dh_kernels import D as DH_D

BOX, SPHERE, CYLINDER, PLANE = 0, 1, 2, 3
# Obstacle row: kind, centre, rotation (9), parameters (box half sizes | sphere radius |
# cylinder radius, half length | plane normal), bounding segment (a, b) and radius, the radius
# of a sphere about the centre that holds it, its axis-aligned box (low corner, high corner).
KIND, CENTRE, ROTATION, PARAMS, BOUND_A, BOUND_B, BOUND_RADIUS, SPHERE_RADIUS, LOW, HIGH = (
    0, 1, 4, 13, 16, 19, 22, 23, 24, 27)
OBSTACLE_COLUMNS = 30
JOINT, PART, RADIUS = 0, 1, 2
PART_D, PART_A = 0.0, 1.0
DISTANCE, LINK, OTHER, OTHER_IS_LINK, LINK_POINT, OTHER_POINT, NORMAL = 0, 1, 2, 3, 4, 7, 10
OUT_SIZE = 13
ROOT_STEPS = 100
ROOT_WIDTH = 1e-12
SLOPE_TOLERANCE = 1e-12  # m per unit t: the distance is then within ~1e-12 m of its lowest
SWEEP_TOLERANCE = 1e-4  # m: the swept check stops within this of the margin (no endless creep)
TINY = 1e-300


@njit(**JIT)
def capsule_ends(q, model, caps, ends):
    """Each capsule's segment (a, b) in world coordinates for joints q, into ends (n, 6)."""
    dof = q.shape[0]
    fz = np.empty((dof, 3))
    fo = np.empty((dof, 3))
    c = chain(q, model, fz, fo)
    for k in range(caps.shape[0]):
        j = int(caps[k, JOINT])
        d = model[DH_D, j] + (model[SIGN, j] * q[j] if model[IS_PRISMATIC, j] > 0.5 else 0.0)
        mx = fo[j, 0] + d * fz[j, 0]
        my = fo[j, 1] + d * fz[j, 1]
        mz = fo[j, 2] + d * fz[j, 2]
        if caps[k, PART] == PART_D:
            ends[k, 0], ends[k, 1], ends[k, 2] = fo[j, 0], fo[j, 1], fo[j, 2]
            ends[k, 3], ends[k, 4], ends[k, 5] = mx, my, mz
        else:
            ends[k, 0], ends[k, 1], ends[k, 2] = mx, my, mz
            if j + 1 < dof:
                ends[k, 3], ends[k, 4], ends[k, 5] = fo[j + 1, 0], fo[j + 1, 1], fo[j + 1, 2]
            else:
                ends[k, 3], ends[k, 4], ends[k, 5] = c[9], c[10], c[11]


@njit(**JIT)
def _clamp01(x):
    return 0.0 if x < 0.0 else (1.0 if x > 1.0 else x)


@njit(**JIT)
def segment_segment(e1, e2):
    """Parameters (s, t) of the closest points of segments e1 = (a, b) and e2 (Ericson's
    closed form, with the parallel and degenerate cases)."""
    d1x, d1y, d1z = e1[3] - e1[0], e1[4] - e1[1], e1[5] - e1[2]
    d2x, d2y, d2z = e2[3] - e2[0], e2[4] - e2[1], e2[5] - e2[2]
    rx, ry, rz = e1[0] - e2[0], e1[1] - e2[1], e1[2] - e2[2]
    a = d1x * d1x + d1y * d1y + d1z * d1z
    e = d2x * d2x + d2y * d2y + d2z * d2z
    f = d2x * rx + d2y * ry + d2z * rz
    if a <= 1e-24 and e <= 1e-24:
        return 0.0, 0.0
    if a <= 1e-24:
        return 0.0, _clamp01(f / e)
    c = d1x * rx + d1y * ry + d1z * rz
    if e <= 1e-24:
        return _clamp01(-c / a), 0.0
    b = d1x * d2x + d1y * d2y + d1z * d2z
    denom = a * e - b * b
    s = _clamp01((b * f - c * e) / denom) if denom > 1e-14 * a * e else 0.0
    t = (b * s + f) / e
    if t < 0.0:
        return _clamp01(-c / a), 0.0
    if t > 1.0:
        return _clamp01((b - c) / a), 1.0
    return s, t


@njit(**JIT)
def _segment_gap(e1, e2):
    """Distance between the segments e1 and e2."""
    s, t = segment_segment(e1, e2)
    dx = e2[0] + t * (e2[3] - e2[0]) - e1[0] - s * (e1[3] - e1[0])
    dy = e2[1] + t * (e2[4] - e2[1]) - e1[1] - s * (e1[4] - e1[1])
    dz = e2[2] + t * (e2[5] - e2[2]) - e1[2] - s * (e1[5] - e1[2])
    return math.sqrt(dx * dx + dy * dy + dz * dz)


@njit(**JIT)
def _box_sdf(x, y, z, hx, hy, hz):
    """Signed distance of a local point to the box of half sizes h, and its outward gradient."""
    qx, qy, qz = abs(x) - hx, abs(y) - hy, abs(z) - hz
    if qx > 0.0 or qy > 0.0 or qz > 0.0:
        ox, oy, oz = max(qx, 0.0), max(qy, 0.0), max(qz, 0.0)
        n = math.sqrt(ox * ox + oy * oy + oz * oz)
        return n, math.copysign(ox / n, x), math.copysign(oy / n, y), math.copysign(oz / n, z)
    if qx >= qy and qx >= qz:
        return qx, math.copysign(1.0, x), 0.0, 0.0
    if qy >= qz:
        return qy, 0.0, math.copysign(1.0, y), 0.0
    return qz, 0.0, 0.0, math.copysign(1.0, z)


@njit(**JIT)
def _cylinder_sdf(x, y, z, radius, half):
    """Signed distance of a local point to the cylinder (axis z), and its outward gradient."""
    rho = math.sqrt(x * x + y * y)
    ux, uy = (x / rho, y / rho) if rho > 1e-15 else (1.0, 0.0)
    side, cap = rho - radius, abs(z) - half
    if side > 0.0 and cap > 0.0:
        n = math.sqrt(side * side + cap * cap)
        return n, ux * side / n, uy * side / n, math.copysign(cap / n, z)
    if side > 0.0 or (cap <= 0.0 and side >= cap):
        return side, ux, uy, 0.0
    return cap, 0.0, 0.0, math.copysign(1.0, z)


@njit(**JIT)
def _solid_sdf(kind, p0, p1, p2, x, y, z):
    if kind == BOX:
        return _box_sdf(x, y, z, p0, p1, p2)
    return _cylinder_sdf(x, y, z, p0, p1)


@njit(**JIT)
def _slope(kind, p0, p1, p2, ax, ay, az, dx, dy, dz, t):
    """d/dt of the solid's signed distance at the segment's point t (its gradient along d)."""
    _, gx, gy, gz = _solid_sdf(kind, p0, p1, p2, ax + t * dx, ay + t * dy, az + t * dz)
    return gx * dx + gy * dy + gz * dz


@njit(**JIT)
def _lowest_along(kind, p0, p1, p2, ax, ay, az, dx, dy, dz):
    """The t in [0, 1] where the solid's signed distance along the segment is lowest: that
    distance is convex in t, so its slope rises; the root of the slope is bracketed and found by
    the Illinois variant of regula falsi (a few steps where the slope is smooth), within
    ROOT_WIDTH of t."""
    lo, glo = 0.0, _slope(kind, p0, p1, p2, ax, ay, az, dx, dy, dz, 0.0)
    if glo >= 0.0:
        return 0.0
    hi, ghi = 1.0, _slope(kind, p0, p1, p2, ax, ay, az, dx, dy, dz, 1.0)
    if ghi <= 0.0:
        return 1.0
    side = 0
    t = 0.5
    for _ in range(ROOT_STEPS):
        t = (lo * ghi - hi * glo) / (ghi - glo)
        if not lo < t < hi:
            t = 0.5 * (lo + hi)
        g = _slope(kind, p0, p1, p2, ax, ay, az, dx, dy, dz, t)
        if abs(g) <= SLOPE_TOLERANCE or hi - lo < ROOT_WIDTH:
            return t
        if g < 0.0:
            lo, glo = t, g
            if side == -1:
                ghi *= 0.5
            side = -1
        else:
            hi, ghi = t, g
            if side == 1:
                glo *= 0.5
            side = 1
    return t


@njit(**JIT)
def segment_solid(e, radius, obstacles, i, out):
    """Capsule (segment e, radius) against a box or cylinder obstacle: writes the distance,
    points and normal to out, returns the distance."""
    kind = int(obstacles[i, KIND])
    p0, p1, p2 = obstacles[i, PARAMS], obstacles[i, PARAMS + 1], obstacles[i, PARAMS + 2]
    R = _rotation(obstacles, i)
    cx, cy, cz = obstacles[i, CENTRE], obstacles[i, CENTRE + 1], obstacles[i, CENTRE + 2]
    wx, wy, wz = e[0] - cx, e[1] - cy, e[2] - cz
    ax = R[0] * wx + R[3] * wy + R[6] * wz
    ay = R[1] * wx + R[4] * wy + R[7] * wz
    az = R[2] * wx + R[5] * wy + R[8] * wz
    vx, vy, vz = e[3] - e[0], e[4] - e[1], e[5] - e[2]
    dx = R[0] * vx + R[3] * vy + R[6] * vz
    dy = R[1] * vx + R[4] * vy + R[7] * vz
    dz = R[2] * vx + R[5] * vy + R[8] * vz
    best_t = _lowest_along(kind, p0, p1, p2, ax, ay, az, dx, dy, dz)
    px, py, pz = ax + best_t * dx, ay + best_t * dy, az + best_t * dz
    sdf, gx, gy, gz = _solid_sdf(kind, p0, p1, p2, px, py, pz)
    # Back to world: the segment's point, the solid's nearest surface point, the normal -grad.
    nx = -(R[0] * gx + R[1] * gy + R[2] * gz)
    ny = -(R[3] * gx + R[4] * gy + R[5] * gz)
    nz = -(R[6] * gx + R[7] * gy + R[8] * gz)
    sx, sy, sz = e[0] + best_t * vx, e[1] + best_t * vy, e[2] + best_t * vz
    _write(out, sdf - radius, sx + radius * nx, sy + radius * ny, sz + radius * nz,
           sx + sdf * nx, sy + sdf * ny, sz + sdf * nz, nx, ny, nz)
    return sdf - radius


@njit(**JIT)
def _write(out, distance, lx, ly, lz, ox, oy, oz, nx, ny, nz):
    out[DISTANCE] = distance
    out[LINK_POINT], out[LINK_POINT + 1], out[LINK_POINT + 2] = lx, ly, lz
    out[OTHER_POINT], out[OTHER_POINT + 1], out[OTHER_POINT + 2] = ox, oy, oz
    out[NORMAL], out[NORMAL + 1], out[NORMAL + 2] = nx, ny, nz


@njit(**JIT)
def _unit_or_x(x, y, z):
    n = math.sqrt(x * x + y * y + z * z)
    return (x / n, y / n, z / n, n) if n > 1e-15 else (1.0, 0.0, 0.0, n)


@njit(**JIT)
def _balls(px, py, pz, rp, qx, qy, qz, rq, out):
    """Ball (p, rp) against ball (q, rq), the closest points of two shapes' cores: writes out,
    returns the distance (both capsule-sphere and capsule-capsule end here)."""
    nx, ny, nz, gap = _unit_or_x(qx - px, qy - py, qz - pz)
    distance = gap - rp - rq
    _write(out, distance, px + rp * nx, py + rp * ny, pz + rp * nz,
           qx - rq * nx, qy - rq * ny, qz - rq * nz, nx, ny, nz)
    return distance


@njit(**JIT)
def segment_sphere(e, radius, cx, cy, cz, sphere_radius, out):
    """Capsule (segment e, radius) against a sphere: writes out, returns the distance."""
    vx, vy, vz = e[3] - e[0], e[4] - e[1], e[5] - e[2]
    vv = vx * vx + vy * vy + vz * vz
    t = _clamp01(((cx - e[0]) * vx + (cy - e[1]) * vy + (cz - e[2]) * vz) / vv) if vv > 1e-24 else 0.0
    return _balls(e[0] + t * vx, e[1] + t * vy, e[2] + t * vz, radius, cx, cy, cz,
                  sphere_radius, out)


@njit(**JIT)
def segment_plane(e, radius, obstacles, i, out):
    """Capsule against a plane's solid side (the normal points to the free side)."""
    nx, ny, nz = obstacles[i, PARAMS], obstacles[i, PARAMS + 1], obstacles[i, PARAMS + 2]
    cx, cy, cz = obstacles[i, CENTRE], obstacles[i, CENTRE + 1], obstacles[i, CENTRE + 2]
    sa = (e[0] - cx) * nx + (e[1] - cy) * ny + (e[2] - cz) * nz
    sb = (e[3] - cx) * nx + (e[4] - cy) * ny + (e[5] - cz) * nz
    o = 0 if sa <= sb else 3
    s = min(sa, sb)
    px, py, pz = e[o], e[o + 1], e[o + 2]
    _write(out, s - radius, px - radius * nx, py - radius * ny, pz - radius * nz,
           px - s * nx, py - s * ny, pz - s * nz, -nx, -ny, -nz)
    return s - radius


@njit(**JIT)
def segment_capsule(e1, r1, e2, r2, out):
    """Capsule against capsule: writes out, returns the distance."""
    s, t = segment_segment(e1, e2)
    px, py, pz = e1[0] + s * (e1[3] - e1[0]), e1[1] + s * (e1[4] - e1[1]), e1[2] + s * (e1[5] - e1[2])
    qx, qy, qz = e2[0] + t * (e2[3] - e2[0]), e2[1] + t * (e2[4] - e2[1]), e2[2] + t * (e2[5] - e2[2])
    return _balls(px, py, pz, r1, qx, qy, qz, r2, out)


@njit(**JIT)
def capsule_obstacle(e, radius, obstacles, i, out):
    """Capsule (segment e, radius) against obstacle i of any kind."""
    kind = int(obstacles[i, KIND])
    if kind == SPHERE:
        return segment_sphere(e, radius, obstacles[i, CENTRE], obstacles[i, CENTRE + 1],
                              obstacles[i, CENTRE + 2], obstacles[i, PARAMS], out)
    if kind == PLANE:
        return segment_plane(e, radius, obstacles, i, out)
    return segment_solid(e, radius, obstacles, i, out)


@njit(**JIT)
def _rotation(obstacles, i):
    return (obstacles[i, ROTATION], obstacles[i, ROTATION + 1], obstacles[i, ROTATION + 2],
            obstacles[i, ROTATION + 3], obstacles[i, ROTATION + 4], obstacles[i, ROTATION + 5],
            obstacles[i, ROTATION + 6], obstacles[i, ROTATION + 7], obstacles[i, ROTATION + 8])


@njit(**JIT)
def segment_of(array, k, start):
    """Six values of row k from column `start` as a tuple (a segment passed by value)."""
    return (array[k, start], array[k, start + 1], array[k, start + 2], array[k, start + 3],
            array[k, start + 4], array[k, start + 5])


@njit(**JIT)
def _aabb(e, radius):
    """The capsule's axis-aligned box: low x, y, z, high x, y, z."""
    return (min(e[0], e[3]) - radius, min(e[1], e[4]) - radius, min(e[2], e[5]) - radius,
            max(e[0], e[3]) + radius, max(e[1], e[4]) + radius, max(e[2], e[5]) + radius)


@njit(inline="always", **JIT)
def _boxes_gap(obstacles, i, box):
    """The gap between obstacle i's axis-aligned box and a capsule's (`box`); a lower bound of
    their distance (inlined: it runs for every pair, and a call costs as much as the test)."""
    return max(obstacles[i, LOW] - box[3], box[0] - obstacles[i, HIGH],
               obstacles[i, LOW + 1] - box[4], box[1] - obstacles[i, HIGH + 1],
               obstacles[i, LOW + 2] - box[5], box[2] - obstacles[i, HIGH + 2])


@njit(**JIT)
def _could_beat(e, radius, obstacles, i, best):
    """False when the capsule is surely no closer than `best` to the box or cylinder i: by its
    bounding sphere, by the gap between their extents along each of the solid's own axes (a
    box's three, a cylinder's z), then by its bounding capsule."""
    kind = obstacles[i, KIND]
    cx, cy, cz = obstacles[i, CENTRE], obstacles[i, CENTRE + 1], obstacles[i, CENTRE + 2]
    vx, vy, vz = e[3] - e[0], e[4] - e[1], e[5] - e[2]
    vv = vx * vx + vy * vy + vz * vz
    t = _clamp01(((cx - e[0]) * vx + (cy - e[1]) * vy + (cz - e[2]) * vz) / vv) if vv > 1e-24 else 0.0
    wx, wy, wz = e[0] + t * vx - cx, e[1] + t * vy - cy, e[2] + t * vz - cz
    if math.sqrt(wx * wx + wy * wy + wz * wz) - obstacles[i, SPHERE_RADIUS] - radius >= best:
        return False
    R = _rotation(obstacles, i)
    box = kind == BOX
    for n in range(3 if box else 1):
        axis = n if box else 2
        ux, uy, uz = R[axis], R[3 + axis], R[6 + axis]
        centre = cx * ux + cy * uy + cz * uz
        pa = e[0] * ux + e[1] * uy + e[2] * uz - centre
        pb = e[3] * ux + e[4] * uy + e[5] * uz - centre
        half = obstacles[i, PARAMS + axis] if box else obstacles[i, PARAMS + 1]
        if max(min(pa, pb) - half, -half - max(pa, pb)) - radius >= best:
            return False
    gap = _segment_gap(e, segment_of(obstacles, i, BOUND_A))
    return gap - obstacles[i, BOUND_RADIUS] - radius < best


@njit(**JIT)
def _keep(out, best, k, other, is_link):
    out[:] = best
    out[LINK], out[OTHER], out[OTHER_IS_LINK] = k, other, is_link


@njit(**JIT)
def closest_of_ends(ends, caps, obstacles, out):
    """Closest pair over every capsule-obstacle pair and the capsule pairs not adjacent along the
    chain (|k - l| >= 2), into out; returns its distance."""
    return closest_within(ends, caps, obstacles, math.inf, out)


@njit(**JIT)
def closest_within(ends, caps, obstacles, bound, out):
    """`closest_of_ends` looking only below `bound`: returns the closest distance under it (the
    pair in out), else `bound` itself (out's pair then unset). An obstacle pair is measured only
    when it could be the closest, so a bound such as the stop distance skips nearly every pair
    (what the IK's fitness asks: is any pair too close, and by how much)."""
    out[DISTANCE] = bound
    scan_pairs(ends, caps, obstacles, bound, out.reshape((1, out.shape[0])), False)
    return out[DISTANCE]


@njit(**JIT)
def _found(rows, count, pair, k, other, is_link, every):
    """Keep a pair found under the bound: the next row (`every`), else row 0 (the closest so
    far); returns the rows now kept."""
    row = count if every else 0
    rows[row, :] = pair
    rows[row, LINK], rows[row, OTHER], rows[row, OTHER_IS_LINK] = k, other, is_link
    return row + 1


@njit(**JIT)
def scan_pairs(ends, caps, obstacles, bound, rows, every):
    """The checked pairs closer than `bound`, each an OUT_SIZE row with its points and normal:
    `every` one of them into rows (capacity: every pair), else only the closest into rows[0]
    (the bound then shrinks to each pair found, so fewer pairs need measuring); returns how
    many rows were written. The cheap bounds skip the obstacle pairs that surely lie beyond."""
    n = ends.shape[0]
    pair = np.empty(rows.shape[1])
    count, limit = 0, bound
    for k in range(n):
        for m in range(k + 2, n):
            d = segment_capsule(segment_of(ends, k, 0), caps[k, RADIUS], segment_of(ends, m, 0),
                                caps[m, RADIUS], pair)
            if d < limit:
                count = _found(rows, count, pair, k, m, 1.0, every)
                limit = limit if every else d
    for k in range(n):
        e = segment_of(ends, k, 0)
        radius = caps[k, RADIUS]
        box = _aabb(e, radius)
        for i in range(obstacles.shape[0]):
            kind = obstacles[i, KIND]
            if kind != PLANE and _boxes_gap(obstacles, i, box) >= limit:
                continue
            if kind in (BOX, CYLINDER) and not _could_beat(e, radius, obstacles, i, limit):
                continue
            d = capsule_obstacle(e, radius, obstacles, i, pair)
            if d < limit:
                count = _found(rows, count, pair, k, i, 0.0, every)
                limit = limit if every else d
    return count


@njit(**JIT)
def clearance(q, model, caps, obstacles, out):
    """The closest pair for joints q (one call per control step); returns its distance."""
    ends = np.empty((caps.shape[0], 6))
    capsule_ends(q, model, caps, ends)
    return closest_of_ends(ends, caps, obstacles, out)


@njit(**JIT)
def _time_to_margin(d, margin, speed):
    """The path fraction a pair at distance d, closing at `speed` per unit of it, surely keeps
    beyond the margin; -1 when it is already within SWEEP_TOLERANCE of it."""
    slack = d - margin
    if slack <= SWEEP_TOLERANCE:
        return -1.0
    return math.inf if speed <= TINY else slack / speed


@njit(**JIT)
def _advance(ends, caps, obstacles, speeds, margin, out):
    """The smallest `_time_to_margin` over the checked pairs, with that pair (and on ties the
    closer one) in out; an obstacle pair is measured only when it could be smaller."""
    n = ends.shape[0]
    pair = np.empty(OUT_SIZE)
    out[DISTANCE] = math.inf
    tau = math.inf
    for k in range(n):
        for m in range(k + 2, n):
            d = segment_capsule(segment_of(ends, k, 0), caps[k, RADIUS], segment_of(ends, m, 0),
                                caps[m, RADIUS], pair)
            tk = _time_to_margin(d, margin, speeds[k] + speeds[m])
            if tk < tau or (tk == tau and d < out[DISTANCE]):
                tau = tk
                _keep(out, pair, k, m, 1.0)
    for k in range(n):
        if tau < 0.0:
            return tau
        e = segment_of(ends, k, 0)
        radius = caps[k, RADIUS]
        box = _aabb(e, radius)
        for i in range(obstacles.shape[0]):
            bound = math.inf if math.isinf(tau) else max(margin + tau * speeds[k],
                                                        margin + SWEEP_TOLERANCE)
            kind = obstacles[i, KIND]
            if kind != PLANE and _boxes_gap(obstacles, i, box) >= bound:
                continue
            if kind in (BOX, CYLINDER) and not _could_beat(e, radius, obstacles, i, bound):
                continue
            d = capsule_obstacle(e, radius, obstacles, i, pair)
            tk = _time_to_margin(d, margin, speeds[k])
            if tk < tau or (tk == tau and d < out[DISTANCE]):
                tau = tk
                _keep(out, pair, k, i, 0.0)
    return tau


@njit(**JIT)
def sweep(q0, q1, model, caps, obstacles, reach, margin, max_steps, out):
    """Conservative advancement along the straight joint path q0 -> q1: returns the fraction of
    it proven to keep every pair at least `margin` apart (1.0: all of it), with out the pair that
    bounded the last advance (on a stop, the pair within the margin).

    No point of capsule k moves faster than B_k = sum_j |dq_j| reach[j, k] per unit of the path
    (reach[j, k]: the farthest capsule k gets from joint j's axis, 1 for a prismatic joint, 0
    for a joint that does not move it), so from a configuration where a pair is d apart, the
    next (d - margin) / B_k of the path keeps it beyond the margin (over B_k + B_m for two
    capsules). It stops at a configuration within SWEEP_TOLERANCE of the margin, or after
    max_steps: a path that runs along an obstacle just beyond the margin takes many small steps,
    so check with a margin below the distance the motion keeps (half the stop distance, say)."""
    dof, n = q0.shape[0], caps.shape[0]
    speeds = np.zeros(n)
    for k in range(n):
        for j in range(dof):
            speeds[k] += abs(q1[j] - q0[j]) * reach[j, k]
    ends = np.empty((n, 6))
    q = np.empty(dof)
    t = 0.0
    for _ in range(max_steps):
        for j in range(dof):
            q[j] = q0[j] + t * (q1[j] - q0[j])
        capsule_ends(q, model, caps, ends)
        tau = _advance(ends, caps, obstacles, speeds, margin, out)
        if tau < 0.0:
            return t
        if t >= 1.0:
            return 1.0
        t = min(1.0, t + tau)
    return t
