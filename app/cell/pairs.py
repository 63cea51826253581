"""Every checked pair closer than a bound, each with its closest points and normal (compiled).

Why beside `closest_of_ends`: the teleop avoidance limits each near pair's approach on its own
(two links can near two obstacles at once), so it needs every pair inside the slow band, not
only the closest one. The same cheap bounds skip the pairs that surely lie beyond the bound.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from app.cell.kernels import capsule_ends, scan_pairs
from app.dh_kernels import JIT


@njit(**JIT)
def pairs_within(q, model, caps, obstacles, bound, rows):
    """Every checked pair closer than `bound` for joints q, one `out` row each (the kernels'
    OUT_SIZE layout) into rows (capacity: every pair); returns how many."""
    ends = np.empty((caps.shape[0], 6))
    capsule_ends(q, model, caps, ends)
    return scan_pairs(ends, caps, obstacles, bound, rows, True)
