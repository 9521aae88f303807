"""A numpy-only uniform-grid neighbour query, so a planner step costs ~O(N + M)
instead of O(N x M) when there are many boats or obstacles."""
from __future__ import annotations

import numpy as np

_OFFSETS = np.array([(dx, dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1)], dtype=np.int64)


def pairs_within(points: np.ndarray, centres: np.ndarray, reach: float) -> tuple[np.ndarray, np.ndarray]:
    """Candidate pairs (i, j) with ||points[i] - centres[j]|| possibly <= reach.

    Every pair closer than ``reach`` is returned (more may be: callers test the
    distance). Centres are binned in square cells of side ``reach``; each point
    looks in its own cell and the eight around it.
    """
    n, m = len(points), len(centres)
    if n == 0 or m == 0 or not reach > 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    pc = np.floor(points / reach).astype(np.int64)
    cc = np.floor(centres / reach).astype(np.int64)
    lo = np.minimum(pc.min(axis=0), cc.min(axis=0)) - 1
    hi = np.maximum(pc.max(axis=0), cc.max(axis=0)) + 1
    width = hi[1] - lo[1] + 1
    ckey = (cc[:, 0] - lo[0]) * width + (cc[:, 1] - lo[1])
    order = np.argsort(ckey, kind="stable")
    skeys = ckey[order]
    cells = pc[:, None, :] + _OFFSETS[None, :, :]                      # (n, 9, 2)
    qkey = ((cells[..., 0] - lo[0]) * width + (cells[..., 1] - lo[1])).ravel()
    start = np.searchsorted(skeys, qkey, side="left")
    count = np.searchsorted(skeys, qkey, side="right") - start
    total = int(count.sum())
    if total == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    qi = np.repeat(np.repeat(np.arange(n, dtype=np.int64), 9), count)
    first = np.repeat(start - (np.cumsum(count) - count), count)
    cj = order[first + np.arange(total, dtype=np.int64)]
    return qi, cj


# Above this many (query x point) pairs the planner's pairwise tests take their candidates from a CellIndex
# (below it every pair is tested: a grid costs more than it saves). Tests set it to 0 (grids everywhere) or
# to a huge value (brute force everywhere) and compare.
GRID_MIN_PAIRS = 4096


def use_grid(n_queries: int, n_points: int) -> bool:
    """Whether n_queries x n_points pairs are many enough for a CellIndex (GRID_MIN_PAIRS)."""
    return n_queries * n_points >= GRID_MIN_PAIRS


class CellIndex:
    """Points binned in square cells of side ``cell_m`` (a uniform spatial hash), for queries of any reach.

    ``near(q, reach)`` gives every pair (i, j) with ||q[i] - points[j]|| <= reach[i] (more may come: callers
    test the distance), sorted by i, then j: the order in which np.nonzero lists a dense (n, m) table's
    true entries, so a caller's sparse pairs are its dense pairs in the same order."""

    def __init__(self, points: np.ndarray, cell_m: float):
        self.points = np.asarray(points, float).reshape(-1, 2)
        self.cell_m = float(cell_m)
        self.m = len(self.points)
        if self.m == 0:
            return
        c = np.floor(self.points / self.cell_m).astype(np.int64)
        self.lo = c.min(axis=0)
        self.hi = c.max(axis=0)
        self.width = int(self.hi[1] - self.lo[1]) + 1
        key = (c[:, 0] - self.lo[0]) * self.width + (c[:, 1] - self.lo[1])
        self.order = np.argsort(key, kind="stable")
        self.keys = key[self.order]
        # where each cell's points start in the sorted order, for every cell of the points' box (when the box
        # is not much larger than the points: else each query cell is looked up in the sorted keys)
        cells = int(self.hi[0] - self.lo[0] + 1) * self.width
        self.first = (np.searchsorted(self.keys, np.arange(cells + 1, dtype=np.int64))
                      if cells <= 16 * self.m + 4096 else None)

    def near(self, q: np.ndarray, reach, ordered: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """The candidate pairs (``ordered``: sorted by i, then j; else in no particular order)."""
        q = np.asarray(q, float).reshape(-1, 2)
        n = len(q)
        empty = np.zeros(0, np.int64)
        if n == 0 or self.m == 0:
            return empty, empty
        reach = np.broadcast_to(np.asarray(reach, float), (n,))
        s = self.cell_m
        c0 = np.maximum(np.floor((q - reach[:, None]) / s).astype(np.int64), self.lo)
        c1 = np.minimum(np.floor((q + reach[:, None]) / s).astype(np.int64), self.hi)
        span = np.maximum(c1 - c0 + 1, 0)                          # cells per axis (0: off the points' box)
        per = span[:, 0] * span[:, 1]
        total = int(per.sum())
        if total == 0:
            return empty, empty
        qi = np.repeat(np.arange(n, dtype=np.int64), per)
        local = np.arange(total, dtype=np.int64) - np.repeat(np.cumsum(per) - per, per)
        ny = span[qi, 1]
        cx = c0[qi, 0] + local // ny
        cy = c0[qi, 1] + local % ny
        key = (cx - self.lo[0]) * self.width + (cy - self.lo[1])
        if self.first is not None:
            start = self.first[key]
            count = self.first[key + 1] - start
        else:
            start = np.searchsorted(self.keys, key, side="left")
            count = np.searchsorted(self.keys, key, side="right") - start
        hits = int(count.sum())
        if hits == 0:
            return empty, empty
        pi = np.repeat(qi, count)
        first = np.repeat(start - (np.cumsum(count) - count), count)
        pj = self.order[first + np.arange(hits, dtype=np.int64)]
        # a point sits in one cell, and each query visits each cell once: no pair comes twice
        if not ordered:
            return pi, pj
        rank = np.argsort(pi * self.m + pj, kind="stable")
        return pi[rank], pj[rank]
