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
