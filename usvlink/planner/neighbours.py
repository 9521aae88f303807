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
        if n == 0 or self.m == 0:
            return _no_pairs()
        reach = np.broadcast_to(np.asarray(reach, float), (n,))
        s = self.cell_m
        c0 = np.floor((q - reach[:, None]) / s).astype(np.int64)
        c1 = np.floor((q + reach[:, None]) / s).astype(np.int64)
        x0, x1 = np.maximum(c0[:, 0], self.lo[0]), np.minimum(c1[:, 0], self.hi[0])
        cols = np.maximum(x1 - x0 + 1, 0)
        owner = np.repeat(np.arange(n, dtype=np.int64), cols)
        cx = x0[owner] + (np.arange(len(owner), dtype=np.int64) - np.repeat(np.cumsum(cols) - cols, cols))
        return self._in_columns(owner, cx, c0[owner, 1], c1[owner, 1], ordered)

    def along(self, a: np.ndarray, b: np.ndarray, reach) -> tuple[np.ndarray, np.ndarray]:
        """Candidate pairs (i, j), unordered: every point j within reach[i] of the segment a[i] -> b[i]. Each
        segment looks in each column of cells it comes within reach of, in the rows the segment (grown by
        reach) spans over that column."""
        a = np.asarray(a, float).reshape(-1, 2)
        b = np.asarray(b, float).reshape(-1, 2)
        n = len(a)
        if n == 0 or self.m == 0:
            return _no_pairs()
        reach = np.broadcast_to(np.asarray(reach, float), (n,))
        s = self.cell_m
        lo_x, hi_x = np.minimum(a[:, 0], b[:, 0]), np.maximum(a[:, 0], b[:, 0])
        x0 = np.maximum(np.floor((lo_x - reach) / s).astype(np.int64), self.lo[0])
        x1 = np.minimum(np.floor((hi_x + reach) / s).astype(np.int64), self.hi[0])
        cols = np.maximum(x1 - x0 + 1, 0)
        owner = np.repeat(np.arange(n, dtype=np.int64), cols)
        cx = x0[owner] + (np.arange(len(owner), dtype=np.int64) - np.repeat(np.cumsum(cols) - cols, cols))
        r = reach[owner]
        # the part of the segment over the column's x range (grown by reach), and its y range
        xa = np.maximum(cx * s - r, lo_x[owner])
        xb = np.minimum((cx + 1) * s + r, hi_x[owner])
        ax, ay, bx, by = a[owner, 0], a[owner, 1], b[owner, 0], b[owner, 1]
        dx = bx - ax
        steep = np.abs(dx) <= 1e-12 * (1.0 + np.abs(ax) + np.abs(bx))
        slope = np.divide(by - ay, dx, out=np.zeros_like(dx), where=~steep)
        ya = np.where(steep, ay, ay + (xa - ax) * slope)
        yb = np.where(steep, by, ay + (xb - ax) * slope)
        pad = r + 1e-9 * (1.0 + np.abs(ya) + np.abs(yb))
        y0 = np.floor((np.minimum(ya, yb) - pad) / s).astype(np.int64)
        y1 = np.floor((np.maximum(ya, yb) + pad) / s).astype(np.int64)
        return self._in_columns(owner, cx, y0, y1, False)

    def _in_columns(self, owner, cx, y0, y1, ordered: bool) -> tuple[np.ndarray, np.ndarray]:
        """The pairs (owner[k], j) for the points j in column cx[k], rows y0[k]..y1[k] (consecutive keys: one
        range of the sorted points per column)."""
        y0, y1 = np.maximum(y0, self.lo[1]), np.minimum(y1, self.hi[1])
        ok = y0 <= y1
        owner, cx, y0, y1 = owner[ok], cx[ok], y0[ok], y1[ok]
        key0 = (cx - self.lo[0]) * self.width + (y0 - self.lo[1])
        key1 = key0 + (y1 - y0)
        if self.first is not None:
            start, end = self.first[key0], self.first[key1 + 1]
        else:
            start = np.searchsorted(self.keys, key0, side="left")
            end = np.searchsorted(self.keys, key1, side="right")
        count = end - start
        hits = int(count.sum())
        if hits == 0:
            return _no_pairs()
        pi = np.repeat(owner, count)
        pj = self.order[np.repeat(start - (np.cumsum(count) - count), count) + np.arange(hits, dtype=np.int64)]
        if not ordered:
            return pi, pj
        # a point sits in one cell, and each query visits each cell once: no pair comes twice
        rank = np.argsort(pi * self.m + pj, kind="stable")
        return pi[rank], pj[rank]


def _no_pairs() -> tuple[np.ndarray, np.ndarray]:
    return np.zeros(0, np.int64), np.zeros(0, np.int64)
