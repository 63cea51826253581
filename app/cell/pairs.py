"""Every checked pair closer than a bound, each with its closest points and normal (compiled).

Why beside `closest_of_ends`: the teleop avoidance limits each near pair's approach on its own
(two links can near two obstacles at once), so it needs every pair inside the slow band, not
only the closest one. The same cheap bounds skip the pairs that surely lie beyond the bound.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from app.cell.kernels import (
    BOX,
    CYLINDER,
    KIND,
    LINK,
    OTHER,
    OTHER_IS_LINK,
    PLANE,
    RADIUS,
    _aabb,
    _boxes_gap,
    _could_beat,
    capsule_ends,
    capsule_obstacle,
    segment_capsule,
    segment_of,
)
from app.dh_kernels import JIT


@njit(**JIT)
def _store(rows, count, pair, k, other, is_link):
    rows[count, :] = pair
    rows[count, LINK], rows[count, OTHER], rows[count, OTHER_IS_LINK] = k, other, is_link
    return count + 1


@njit(**JIT)
def pairs_within(q, model, caps, obstacles, bound, rows):
    """Every checked pair closer than `bound` for joints q, one `out` row each (the kernels'
    OUT_SIZE layout) into rows (capacity: every pair); returns how many."""
    n = caps.shape[0]
    ends = np.empty((n, 6))
    capsule_ends(q, model, caps, ends)
    pair = np.empty(rows.shape[1])
    count = 0
    for k in range(n):
        for m in range(k + 2, n):
            d = segment_capsule(segment_of(ends, k, 0), caps[k, RADIUS], segment_of(ends, m, 0),
                                caps[m, RADIUS], pair)
            if d < bound:
                count = _store(rows, count, pair, k, m, 1.0)
    for k in range(n):
        e = segment_of(ends, k, 0)
        radius = caps[k, RADIUS]
        box = _aabb(e, radius)
        for i in range(obstacles.shape[0]):
            kind = obstacles[i, KIND]
            if kind != PLANE and _boxes_gap(obstacles, i, box) >= bound:
                continue
            if kind in (BOX, CYLINDER) and not _could_beat(e, radius, obstacles, i, bound):
                continue
            if capsule_obstacle(e, radius, obstacles, i, pair) < bound:
                count = _store(rows, count, pair, k, i, 0.0)
    return count
