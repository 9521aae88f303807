"""Optimal assignment (the Hungarian method): boats to slots with the least total cost.

Pure and small: for the re-slotting after a leader change (usvlink/leadership.py), at most a few
dozen boats, O(n^2 m) in numpy-free Python. Kuhn-Munkres with potentials (the shortest
augmenting path form), rectangular: every row gets a distinct column, some columns stay free.
"""
from __future__ import annotations

import math
from typing import Sequence


def min_cost_assignment(cost: Sequence[Sequence[float]]) -> list[int]:
    """The column of each row (rows <= columns) minimising the sum of ``cost[row][column]``.

    Raises ValueError on more rows than columns or a non-finite cost."""
    n = len(cost)
    if n == 0:
        return []
    m = len(cost[0])
    if m < n:
        raise ValueError(f"{n} rows for {m} columns")
    for row in cost:
        if len(row) != m or not all(math.isfinite(c) for c in row):
            raise ValueError("the cost matrix must be rectangular and finite")
    inf = math.inf
    u = [0.0] * (n + 1)         # row potentials (1-based, 0 a sentinel)
    v = [0.0] * (m + 1)         # column potentials
    owner = [0] * (m + 1)       # owner[j]: the row holding column j (0: free)
    way = [0] * (m + 1)
    for i in range(1, n + 1):
        owner[0] = i
        j0 = 0
        reduced = [inf] * (m + 1)
        used = [False] * (m + 1)
        while True:
            used[j0] = True
            i0, delta, j1 = owner[j0], inf, 0
            for j in range(1, m + 1):
                if not used[j]:
                    c = cost[i0 - 1][j - 1] - u[i0] - v[j]
                    if c < reduced[j]:
                        reduced[j], way[j] = c, j0
                    if reduced[j] < delta:
                        delta, j1 = reduced[j], j
            for j in range(m + 1):
                if used[j]:
                    u[owner[j]] += delta
                    v[j] -= delta
                else:
                    reduced[j] -= delta
            j0 = j1
            if owner[j0] == 0:
                break
        while j0:  # flip the augmenting path
            j1 = way[j0]
            owner[j0] = owner[j1]
            j0 = j1
    out = [0] * n
    for j in range(1, m + 1):
        if owner[j]:
            out[owner[j] - 1] = j - 1
    return out
