"""Local minima and oscillation of the potential field: detection, escape, and the stall report.

Detection: a boat is expected to get ``progress_m`` closer to where it must end
(the leader: the goal; a follower: its slot) within a window of steps. A boat
that does not is in an APF local minimum (it barely moved) or oscillates (it
moved but got nowhere). Either way it escapes: a coarse occupancy-grid path
search (A*, 8-connected) from the boat to its target, around the obstacles
grown by the hull and the safety margin, gives a path; the boat's attractor
becomes the furthest point of that path it can see (sub-goal). When the search
finds no path, or the boat still makes no progress for ``give_up`` steps, the
planner reports ``stalled`` with the reason.

Obstacles are capsules here: a moving obstacle occupies the segment from where
it is to where it will be after the prediction horizon.
"""
from __future__ import annotations

import functools
import heapq
import math
from dataclasses import dataclass

import numpy as np

from usvlink.hull import clip, einsum, planar_norm
from usvlink.planner.neighbours import CellIndex, use_grid

# The grid is at most this many cells a side; the cell grows for large areas.
MAX_GRID_CELLS = 240
SQRT2 = math.sqrt(2.0)


@dataclass(frozen=True)
class Capsules:
    """Obstacles as capsules: the segment a -> b swept by a circle of radius r."""

    a: np.ndarray   # (M, 2)
    b: np.ndarray   # (M, 2)
    r: np.ndarray   # (M,)

    @classmethod
    def predicted(cls, centres: np.ndarray, radii: np.ndarray, velocities: np.ndarray, horizon_s: float) -> "Capsules":
        c = np.asarray(centres, float).reshape(-1, 2)
        return cls(c, c + np.asarray(velocities, float).reshape(-1, 2) * horizon_s, np.asarray(radii, float).reshape(-1))

    def __len__(self) -> int:
        return len(self.r)

    # derived once per capsule set (the obstacles' capsules are shared between steps)
    @functools.cached_property
    def mid(self) -> np.ndarray:
        """(M, 2) the segments' middles."""
        return 0.5 * (self.a + self.b)

    @functools.cached_property
    def half(self) -> np.ndarray:
        """(M,) half the segments' lengths: every point of a capsule's segment is within this of its middle."""
        return 0.5 * planar_norm(self.b - self.a)

    @functools.cached_property
    def static(self) -> bool:
        """Every segment has length 0 (a == b; closest points on them are their ends)."""
        return not (self.half > 0).any()

    @functools.cached_property
    def index(self) -> CellIndex:
        """The segments' middles in a cell index (cells of twice the largest reach, at least 1 m)."""
        return CellIndex(self.mid, max(1.0, 2.0 * self.reach))

    @functools.cached_property
    def reach(self) -> float:
        """The largest distance from a capsule's middle to its edge (-inf: no capsules)."""
        return float((self.r + self.half).max(initial=-math.inf))


def closest_on_segments(q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Closest points to q (..., 2) on segments a -> b (..., 2), broadcast."""
    ab = b - a
    den = einsum("...i,...i->...", ab, ab)
    num = einsum("...i,...i->...", q - a, ab)        # its shape is q's, a's and b's broadcast (den's within it)
    t = np.divide(num, den, out=np.zeros(num.shape), where=den > 0)
    return a + clip(t, 0.0, 1.0)[..., None] * ab


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def segment_distance(p: np.ndarray, q: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance between segments p -> q and a -> b (broadcast): 0 where they cross."""
    d = np.minimum(
        np.minimum(planar_norm(p - closest_on_segments(p, a, b)),
                   planar_norm(q - closest_on_segments(q, a, b))),
        np.minimum(planar_norm(a - closest_on_segments(a, p, q)),
                   planar_norm(b - closest_on_segments(b, p, q))))
    d1, d2 = _cross(q - p, a - p), _cross(q - p, b - p)
    d3, d4 = _cross(b - a, p - a), _cross(b - a, q - a)
    crossing = (d1 * d2 < 0) & (d3 * d4 < 0)
    return np.where(crossing, 0.0, d)


def _point_segment_distance_1(px: float, py: float, ax: float, ay: float, bx: float, by: float) -> float:
    """planar_norm(p - closest_on_segments(p, a, b)) for one point and segment, on plain floats: the
    same operations in the same order (np.clip keeps -0.0, and so does this), so the same value."""
    abx, aby = bx - ax, by - ay
    den = abx * abx + aby * aby
    t = ((px - ax) * abx + (py - ay) * aby) / den if den > 0 else 0.0
    t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
    dx, dy = px - (ax + t * abx), py - (ay + t * aby)
    return math.sqrt(dx * dx + dy * dy)


def segment_distance_1(p, q, a, b) -> float:
    """segment_distance for one pair of segments given as (x, y) pairs of floats, bit for bit (tested so):
    for a few pairs plain floats cost a tenth of the numpy calls."""
    (px, py), (qx, qy), (ax, ay), (bx, by) = p, q, a, b
    d1 = (qx - px) * (ay - py) - (qy - py) * (ax - px)
    d2 = (qx - px) * (by - py) - (qy - py) * (bx - px)
    d3 = (bx - ax) * (py - ay) - (by - ay) * (px - ax)
    d4 = (bx - ax) * (qy - ay) - (by - ay) * (qx - ax)
    if d1 * d2 < 0 and d3 * d4 < 0:
        return 0.0
    return min(min(_point_segment_distance_1(px, py, ax, ay, bx, by), _point_segment_distance_1(qx, qy, ax, ay, bx, by)),
               min(_point_segment_distance_1(ax, ay, px, py, qx, qy), _point_segment_distance_1(bx, by, px, py, qx, qy)))


# line_of_sight takes the exact distances of up to this many (sight line, capsule) pairs on plain floats, and
# push_out its exact loop for up to this many (point, capsule) pairs (up to ~24 pairs the floats cost less
# than the vectorised calls)
SCALAR_PAIRS = 24


def _sight_lines(p: np.ndarray, targets: np.ndarray, caps: Capsules, inflate_m: float):
    """line_of_sight's set-up: the targets (K, 2), the start(s), whether there is one start, the clearance each
    capsule needs (M,), and the (sight line, capsule) pairs (ki, mj) a lower bound leaves for the exact test,
    in row-major order. With many pairs (neighbours.use_grid) the pairs come from the capsules' cell index:
    only capsules whose segment may come within their clearance of a sight line (a pair left out is clear,
    as the exact test would find it)."""
    targets = np.asarray(targets, float).reshape(-1, 2)
    p = np.asarray(p, float)
    if p.ndim != 1 and p.shape != targets.shape:
        p = np.broadcast_to(p, targets.shape)
    one = p.ndim == 1                    # one start for every target: broadcast where it is used (same values)
    need = caps.r + inflate_m
    # every point of a segment is within half its length of its middle: capsules farther than that
    # from a sight line cannot block it, and only the others need the exact segment distance
    if not use_grid(len(targets), len(caps)):
        lower = (planar_norm(0.5 * (p + targets)[:, None, :] - caps.mid[None])
                 - 0.5 * planar_norm(targets - p)[:, None] - caps.half[None])
        ki, mj = np.nonzero(lower <= need[None, :])
        return targets, p, one, need, ki, mj
    ki, mj = _sight_candidates(p, targets, caps, inflate_m)
    pk = p if one else p[ki]
    lower = (planar_norm(0.5 * (pk + targets[ki]) - caps.mid[mj])
             - 0.5 * planar_norm(targets[ki] - pk) - caps.half[mj])
    keep = lower <= need[mj]
    return targets, p, one, need, ki[keep], mj[keep]


def _sight_candidates(p: np.ndarray, targets: np.ndarray, caps: Capsules, inflate_m: float):
    """(ki, mj), row-major: every sight line p -> targets[k] and capsule j whose segment may come within
    r_j + inflate_m of it (its middle within r + half + inflate_m of the sight line), from the index."""
    index = caps.index
    starts = np.broadcast_to(p, targets.shape)
    length = planar_norm(targets - starts)
    qi, cj = index.along(starts, targets, caps.reach + inflate_m + 1e-6 * (1.0 + length))
    keys = np.sort(qi * len(caps) + cj)
    return keys // len(caps), keys % len(caps)


def line_of_sight(p: np.ndarray, targets: np.ndarray, caps: Capsules, inflate_m: float) -> np.ndarray:
    """(K,) bool: the straight segment p -> targets[k] keeps inflate_m from every capsule.
    p is one point (2,) or one per target (K, 2)."""
    if len(caps) == 0:
        return np.ones(len(np.asarray(targets, float).reshape(-1, 2)), bool)
    return _in_sight(caps, *_sight_lines(p, targets, caps, inflate_m))


def _in_sight(caps: Capsules, targets: np.ndarray, p: np.ndarray, one: bool, need: np.ndarray,
              ki: np.ndarray, mj: np.ndarray) -> np.ndarray:
    """line_of_sight's answer from its set-up (_sight_lines): the exact test of the pairs left near."""
    clear = np.ones(len(targets), bool)
    if not len(ki):                      # no capsule near any sight line (the common case): all clear
        return clear
    if len(ki) <= SCALAR_PAIRS:
        starts = [p.tolist()] * len(ki) if one else p[ki].tolist()
        ok = np.array([segment_distance_1(*pair) > r for *pair, r in
                       zip(starts, targets[ki].tolist(), caps.a[mj].tolist(), caps.b[mj].tolist(),
                           need[mj].tolist())])
    else:
        pk = np.broadcast_to(p, (len(ki), 2)) if one else p[ki]
        ok = segment_distance(pk, targets[ki], caps.a[mj], caps.b[mj]) > need[mj]
    clear[ki[~ok]] = False
    return clear


def line_of_sight_each(starts: np.ndarray, targets: np.ndarray, caps: Capsules, inflate_m: float,
                       skip: np.ndarray | None = None) -> np.ndarray:
    """(K,) bool: line_of_sight(starts[k], targets[k][None], caps, inflate_m)[0] for every k at once, each
    sight line leaving out capsule skip[k] (-1: none; a boat's own circle among the others'): the same
    pairs tested, so the same answers."""
    targets = np.asarray(targets, float).reshape(-1, 2)
    starts = np.asarray(starts, float).reshape(-1, 2)
    if len(caps) == 0 or len(targets) == 0:
        return np.ones(len(targets), bool)
    targets, p, one, need, ki, mj = _sight_lines(starts, targets, caps, inflate_m)
    if skip is not None:
        keep = mj != np.asarray(skip)[ki]
        ki, mj = ki[keep], mj[keep]
    return _in_sight(caps, targets, p, one, need, ki, mj)


def lookahead_points(starts: np.ndarray, paths: list, caps: Capsules, inflate_m: float,
                     skip: np.ndarray | None = None) -> list:
    """lookahead_point(starts[k], paths[k], caps less capsule skip[k], inflate_m) for every k, the sight lines
    of all of them tested at once."""
    sizes = [len(path) for path in paths]
    owner = np.repeat(np.arange(len(paths)), sizes)
    pts = np.concatenate(paths) if paths else np.zeros((0, 2))
    seen = line_of_sight_each(np.asarray(starts, float)[owner], pts, caps, inflate_m,
                              None if skip is None else np.asarray(skip)[owner])
    if not paths:
        return []
    # _lookahead_from for every path at once: the nearest point (the first on a tie, as np.argmin takes it)
    # and the furthest in sight
    sizes = np.array(sizes)
    first = np.cumsum(sizes) - sizes
    local = np.arange(len(pts)) - first[owner]
    dist = planar_norm(pts - np.asarray(starts, float)[owner])
    at_min = np.flatnonzero(dist == np.minimum.reduceat(dist, first)[owner])
    nearest = local[at_min[np.searchsorted(owner[at_min], np.arange(len(paths)))]]
    k = np.maximum.reduceat(np.where(seen, local, -1), first)
    k = np.where(k <= nearest, np.minimum(nearest + 1, sizes - 1), k)
    return [(path[j], j) for path, j in zip(paths, k.tolist())]


def first_in_sight(p: np.ndarray, targets: np.ndarray, caps: Capsules, inflate_m: float) -> int | None:
    """The index of the first target in sight from p (one point), or None: what the first True of
    line_of_sight(p, targets, caps, inflate_m) says (tested so). The targets are looked at in order and the
    exact test stops at the first one in sight (on plain floats, up to SCALAR_PAIRS pairs), where
    line_of_sight tests every pair."""
    if len(targets) == 0:
        return None
    if len(caps) == 0:
        return 0
    sight = _sight_lines(p, targets, caps, inflate_m)
    targets, p, one, need, ki, mj = sight
    if not one or len(ki) > SCALAR_PAIRS:
        seen = _in_sight(caps, *sight)
        return int(np.argmax(seen)) if seen.any() else None
    start, ends = p.tolist(), targets.tolist()
    a, b, need_l = caps.a[mj].tolist(), caps.b[mj].tolist(), need[mj].tolist()
    pairs = [[] for _ in ends]           # each target's near pairs
    for q, k in enumerate(ki.tolist()):
        pairs[k].append(q)
    for k, (end, qs) in enumerate(zip(ends, pairs)):
        if all(segment_distance_1(start, end, a[q], b[q]) > need_l[q] for q in qs):
            return k
    return None


def push_out(points: np.ndarray, caps: Capsules, inflate_m: float, iterations: int = 3, quick: bool = True) -> np.ndarray:
    """Move points that lie within inflate_m of a capsule radially out of it (a slot inside an obstacle).
    ``quick`` (a shortcut that gives the same, tested so): points clearly outside every capsule are left
    without the exact test."""
    pts = np.asarray(points, float).reshape(-1, 2).copy()
    if len(caps) == 0:
        return pts
    # every point of a capsule's segment is within half its length of its middle: points farther than that
    # (with room for rounding) from every capsule are outside them all, as the exact test below would find
    if quick:
        if use_grid(len(pts), len(caps)):
            # (the pairs the cell index leaves out are farther still)
            qi, cj = caps.index.near(pts, caps.reach + inflate_m + 1e-3)
            close = ~(planar_norm(pts[qi] - caps.mid[cj]) - caps.half[cj] > caps.r[cj] + inflate_m + 1e-6)
            rows = np.unique(qi[close])
        else:
            far = (planar_norm(pts[:, None, :] - caps.mid[None]) - caps.half[None] > caps.r[None, :] + inflate_m + 1e-6)
            rows = np.nonzero(~far.all(axis=1))[0]
        if not len(rows):
            return pts
        # a point pushed out of one capsule moves on its own: the others keep their places, the exact loop
        # below leaves them alone (it is run on the rest only); for a few points it runs on plain floats
        if len(rows) * len(caps) <= SCALAR_PAIRS:
            pts[rows] = _push_out_1(pts[rows].tolist(), caps.a.tolist(), caps.b.tolist(),
                                    (caps.r + inflate_m).tolist(), iterations)
            return pts
        if use_grid(len(rows), len(caps)):
            pts[rows] = _push_out_near(pts[rows], caps, inflate_m, iterations)
            return pts
        if len(rows) < len(pts):
            pts[rows] = push_out(pts[rows], caps, inflate_m, iterations, quick=False)
            return pts
    for _ in range(iterations):
        near = closest_on_segments(pts[:, None, :], caps.a[None], caps.b[None])   # (K, M, 2)
        diff = pts[:, None, :] - near
        d = planar_norm(diff)
        need = caps.r[None, :] + inflate_m
        inside = d < need
        if not inside.any():
            break
        # the deepest violation per point
        depth = np.where(inside, need - d, -np.inf)
        jj = np.argmax(depth, axis=1)
        rows = np.nonzero(inside.any(axis=1))[0]
        for row in rows:
            m = jj[row]
            dd = d[row, m]
            u = diff[row, m] / dd if dd > 1e-9 else np.array([1.0, 0.0])
            pts[row] = near[row, m] + u * (need[0, m] + 1e-3)
    return pts


def _push_out_near(pts: np.ndarray, caps: Capsules, inflate_m: float, iterations: int) -> np.ndarray:
    """push_out's exact loop on the (point, capsule) pairs of the capsules' cell index: each pass looks at the
    points the last one moved (the others stay outside everything), a point's deepest capsule the first
    deepest in capsule order as np.argmax takes it. The same points, bit for bit, as the loop over every pair."""
    pts = pts.copy()
    moving = np.arange(len(pts))
    for _ in range(iterations):
        qi, cj = caps.index.near(pts[moving], caps.reach + inflate_m + 1e-3)
        pq = pts[moving][qi]
        near = closest_on_segments(pq, caps.a[cj], caps.b[cj])
        diff = pq - near
        d = planar_norm(diff)
        need = caps.r[cj] + inflate_m
        inside = np.nonzero(d < need)[0]
        if not len(inside):
            break
        depth = need[inside] - d[inside]
        pick = inside[np.lexsort((cj[inside], -depth, qi[inside]))]
        first = np.concatenate([[True], qi[pick][1:] != qi[pick][:-1]])
        pick = pick[first]                                   # the deepest pair of each point inside
        dd = d[pick]
        u = np.divide(diff[pick], dd[:, None], out=np.tile([1.0, 0.0], (len(pick), 1)), where=dd[:, None] > 1e-9)
        moving = moving[qi[pick]]
        pts[moving] = near[pick] + u * (need[pick] + 1e-3)[:, None]
    return pts


def _push_out_1(pts: list, a: list, b: list, need: list, iterations: int) -> list:
    """push_out's exact loop for a few points (x, y) against capsules a -> b with need = r + inflate, on plain
    floats, point by point: bit for bit what the vectorised loop gives (tested so). closest_on_segments'
    operations in its order (np.einsum's two-term sums are 0.0 + x0 y0 + x1 y1; np.clip keeps -0.0, and so
    does this); np.argmax takes the first deepest. A point the loop finds inside nothing it leaves where it is
    from then on, as the vectorised loop does (which stops when no point is inside)."""
    out = []
    for px, py in pts:
        for _ in range(iterations):
            best = -math.inf
            hit = None
            for (ax, ay), (bx, by), nd in zip(a, b, need):
                abx, aby = bx - ax, by - ay
                den = 0.0 + abx * abx + aby * aby
                t = (0.0 + (px - ax) * abx + (py - ay) * aby) / den if den > 0 else 0.0
                t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
                nx, ny = ax + t * abx, ay + t * aby
                dx, dy = px - nx, py - ny
                d = math.sqrt(dx * dx + dy * dy)
                if d < nd and nd - d > best:
                    best, hit = nd - d, (nx, ny, dx, dy, d, nd)
            if hit is None:
                break
            nx, ny, dx, dy, d, nd = hit
            ux, uy = (dx / d, dy / d) if d > 1e-9 else (1.0, 0.0)
            px, py = nx + ux * (nd + 1e-3), ny + uy * (nd + 1e-3)
        out.append((px, py))
    return out


def grid_path(start: np.ndarray, target: np.ndarray, caps: Capsules, inflate_m: float, cell_m: float,
              pad_m: float | None = None, tight_inflate_m: float | None = None,
              tight_cost: float = 10.0, partial: bool = False, tight_radius_m: float = 1.5,
              complete: bool = False) -> np.ndarray | None:
    """A* on an occupancy grid from start to target around capsules grown by inflate_m.

    With ``tight_inflate_m`` (< inflate_m), cells between the two growths and
    within ``tight_radius_m`` of a start inside the full growth are not blocked but cost
    ``tight_cost`` times more: a boat squeezed into a tight spot can still find
    its way out; everywhere else the path keeps the full growth.
    Returns the path (P, 2) from start to target, shortened by line of sight
    (at the full growth, so it never cuts through a gap the search kept closed), or None when none exists; with ``partial``, the path
    to the reachable cell nearest the target instead (None only if that is the start).
    The start and target cells count as free (a boat may start inside the grown band).
    With ``complete``, a cell is blocked only if its centre is within inflate_m minus half a cell
    diagonal of a capsule (cells in that slack band cost ``tight_cost`` times more): then every
    continuous path that keeps inflate_m passes only through free cells, 4-connected, so the search
    never reports "no path" where a boat could go (a gap a little wider than two growths can
    otherwise fall between the cell centres). Without it (the campaign generator) the grid is sound
    instead: a path it finds keeps about inflate_m everywhere.
    """
    start = np.asarray(start, float)
    target = np.asarray(target, float)
    if pad_m is None:
        # room to go round the largest obstacle on either side of the start-target box; if that is
        # not enough, once more with twice the room before saying there is no way
        pad_m = 10.0 + 2.0 * float(caps.r.max(initial=0.0)) + 2.0 * inflate_m
        path = grid_path(start, target, caps, inflate_m, cell_m, pad_m, tight_inflate_m, tight_cost, False,
                         tight_radius_m, complete)
        if path is None:
            path = grid_path(start, target, caps, inflate_m, cell_m, 2 * pad_m, tight_inflate_m, tight_cost,
                             partial, tight_radius_m, complete)
        return path
    lo = np.minimum(start, target) - pad_m
    hi = np.maximum(start, target) + pad_m
    cell = max(cell_m, float(np.max(hi - lo)) / MAX_GRID_CELLS)
    nx = int(math.ceil((hi[0] - lo[0]) / cell)) + 1
    ny = int(math.ceil((hi[1] - lo[1]) / cell)) + 1
    xs = lo[0] + cell * np.arange(nx)
    ys = lo[1] + cell * np.arange(ny)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    centres = np.stack([gx, gy], axis=-1)                                          # (nx, ny, 2)
    block = inflate_m - (0.5 * SQRT2 * cell if complete else 0.0)
    tight = block if tight_inflate_m is None else min(tight_inflate_m, block)
    occupied = np.zeros((nx, ny), bool)
    narrow = np.zeros((nx, ny), bool)
    # the tight growth only helps a boat that is squeezed now (its start is inside the full growth,
    # or so near it that the cells round it are)
    squeezed = len(caps) > 0 and bool(np.min(planar_norm(
        start - closest_on_segments(start[None], caps.a, caps.b)) - caps.r) <= inflate_m + SQRT2 * cell)
    near_start = (planar_norm(centres - start) <= tight_radius_m) & squeezed
    # a capsule marks only cells within r + inflate_m of its segment (tight <= block <= inflate_m): each is
    # tested on the cells of its bounding box grown by that, one cell more each side for rounding, and
    # capsules whose box misses the grid not at all (the same cells as testing every cell against every one),
    # all the (cell, capsule) pairs at once
    if len(caps):
        grow = caps.r + inflate_m
        box_lo = (np.minimum(caps.a, caps.b) - grow[:, None] - lo) / cell
        box_hi = (np.maximum(caps.a, caps.b) + grow[:, None] - lo) / cell
        i0 = np.maximum(np.floor(box_lo).astype(np.int64) - 1, 0)
        i1 = np.minimum(np.ceil(box_hi).astype(np.int64) + 1, [nx - 1, ny - 1])
        hit = np.nonzero((i0 <= i1).all(axis=1))[0]
        if len(hit):
            # every (cell, capsule) pair of the windows at once
            x0, y0 = i0[hit, 0], i0[hit, 1]
            wy = i1[hit, 1] - y0 + 1
            per = (i1[hit, 0] - x0 + 1) * wy
            j = np.repeat(hit, per)
            local = np.arange(int(per.sum()), dtype=np.int64) - np.repeat(np.cumsum(per) - per, per)
            k = np.repeat(np.arange(len(hit)), per)
            flat = (x0[k] + local // wy[k]) * ny + (y0[k] + local % wy[k])
            cw = centres.reshape(-1, 2)[flat]
            d = planar_norm(cw - closest_on_segments(cw, caps.a[j], caps.b[j])) - caps.r[j]
            occupied.ravel()[flat[d <= np.where(near_start.ravel()[flat], tight, block)]] = True
            narrow.ravel()[flat[d <= inflate_m]] = True
    cost = np.where(narrow & ~occupied, tight_cost, 1.0)

    def cell_of(p):
        return (int(round((p[0] - lo[0]) / cell)), int(round((p[1] - lo[1]) / cell)))

    s, t = cell_of(start), cell_of(target)
    occupied[s] = False
    occupied[t] = False
    found, cells = _a_star(~occupied, cost, s, t)
    if not found:
        if not partial or cells[-1] == s:
            return None
        t = cells[-1]
        target = np.array([lo[0] + cell * t[0], lo[1] + cell * t[1]])
    pts = np.array([[lo[0] + cell * cx, lo[1] + cell * cy] for cx, cy in cells])
    pts[0], pts[-1] = start, target
    return _shorten(pts, caps, inflate_m)


def _a_star(free: np.ndarray, cost: np.ndarray, s: tuple[int, int], t: tuple[int, int]):
    """A* on the (nx, ny) grid from cell s to cell t: 8-connected, no corner cutting, each move costing its
    length times the mean cost of its two cells, octile heuristic. Returns (found, the cells from s to t),
    or (False, the cells from s to the cell expanded nearest t by the heuristic).
    (On flat Python lists with a blocked border, cells as flat indices: heap entries (f, g, index) order as
    (f, g, (x, y)) do, so the search expands the cells in the same order as with (x, y) pairs on numpy arrays,
    at a fraction of the cost.)"""
    nx, ny = free.shape
    width = ny + 2
    free_l = [False] * ((nx + 2) * width)
    cost_l = [1.0] * ((nx + 2) * width)
    flat_free, flat_cost = free.tolist(), cost.tolist()
    for x in range(nx):
        at = (x + 1) * width + 1
        free_l[at:at + ny] = flat_free[x]
        cost_l[at:at + ny] = flat_cost[x]
    g = [math.inf] * len(free_l)
    parent = [-1] * len(free_l)
    tx, ty = t[0] + 1, t[1] + 1
    sk, tk = (s[0] + 1) * width + s[1] + 1, tx * width + ty
    g[sk] = 0.0
    c2 = SQRT2 - 2

    def h(x, y):
        dx, dy = abs(x - tx), abs(y - ty)
        return (dx + dy) + c2 * min(dx, dy)

    heap = [(h(s[0] + 1, s[1] + 1), 0.0, sk)]
    moves = [(dx, dy, w * 0.5, dx * width + dy, dx and dy) for dx, dy, w in
             ((1, 0, 1.0), (-1, 0, 1.0), (0, 1, 1.0), (0, -1, 1.0),
              (1, 1, SQRT2), (1, -1, SQRT2), (-1, 1, SQRT2), (-1, -1, SQRT2))]
    best, best_h = sk, heap[0][0]
    pop, push = heapq.heappop, heapq.heappush
    found = False
    while heap:
        _, gc, c = pop(heap)
        if c == tk:
            found = True
            break
        cx, cy = divmod(c, width)
        dx, dy = abs(cx - tx), abs(cy - ty)
        hc = (dx + dy) + c2 * min(dx, dy)
        if hc < best_h:
            best, best_h = c, hc
        if gc > g[c]:
            continue
        cc = cost_l[c]
        for mx, my, half_w, off, diagonal in moves:
            k = c + off
            if not free_l[k]:
                continue
            if diagonal and not (free_l[k - my] and free_l[k - mx * width]):
                continue
            ng = gc + half_w * (cc + cost_l[k])
            if ng < g[k]:
                g[k] = ng
                parent[k] = c
                dx, dy = abs(cx + mx - tx), abs(cy + my - ty)
                push(heap, (ng + ((dx + dy) + c2 * min(dx, dy)), ng, k))
    k = tk if found else best
    cells = []
    while k != -1:
        x, y = divmod(k, width)
        cells.append((x - 1, y - 1))
        k = parent[k] if k != sk else -1
    cells.reverse()
    return found, cells


def _shorten(pts: np.ndarray, caps: Capsules, inflate_m: float) -> np.ndarray:
    """String pulling: keep a point only where the next ones cannot be seen past it."""
    out = [pts[0]]
    i = 0
    while i < len(pts) - 1:
        seen = line_of_sight(pts[i], pts[i + 1:], caps, inflate_m)
        # the furthest visible point (the next one is always kept if nothing is visible)
        vis = np.nonzero(seen)[0]
        j = i + 1 + (int(vis.max()) if len(vis) else 0)
        out.append(pts[j])
        i = j
    return np.array(out)


def lookahead_point(p: np.ndarray, path: np.ndarray, caps: Capsules, inflate_m: float) -> tuple[np.ndarray, int]:
    """The furthest point of the path visible from p (the sub-goal) and its index."""
    return _lookahead_from(p, path, line_of_sight(p, path, caps, inflate_m))


def _lookahead_from(p: np.ndarray, path: np.ndarray, seen: np.ndarray) -> tuple[np.ndarray, int]:
    """lookahead_point's choice, given which points of the path are in sight from p."""
    vis = np.nonzero(seen)[0]
    nearest = int(np.argmin(planar_norm(path - p)))
    k = int(vis.max()) if len(vis) else -1
    if k <= nearest:
        # nothing visible beyond the nearest point (squeezed, or pushed off the path): the point after
        # it (the nearest may be where the boat already is, which would hold it there turning on the spot)
        k = min(nearest + 1, len(path) - 1)
    return path[k], k


def path_to_go(p: np.ndarray, path: np.ndarray, k: int, target: np.ndarray) -> float:
    """How far p still has to go along the path through its point k, then on to target."""
    rest = float(planar_norm(path[k + 1:] - path[k:-1]).sum()) if k < len(path) - 1 else 0.0
    return float(np.hypot(*(path[k] - p))) + rest + float(np.hypot(*(target - path[-1])))


@dataclass(frozen=True)
class Progress:
    """One boat's progress towards where it must end."""

    best_m: float = math.inf       # smallest distance reached so far (reset when an escape starts)
    steps: int = 0                 # steps since best_m last improved by progress_m
    travelled_m: float = 0.0       # distance driven since then (tells a local minimum from oscillation)


def update_progress(prog: Progress, distance_m: float, moved_m: float, progress_m: float) -> Progress:
    """Progress is getting progress_m closer than ever before, or halving the distance left."""
    if not math.isfinite(prog.best_m) or distance_m < prog.best_m - min(progress_m, 0.5 * prog.best_m):
        return Progress(distance_m, 0, 0.0)
    return Progress(prog.best_m, prog.steps + 1, prog.travelled_m + moved_m)


def stall_kind(prog: Progress, progress_m: float) -> str:
    """'oscillating' when the boat drove a lot but got nowhere, else 'stuck' (APF local minimum)."""
    return "oscillating" if prog.travelled_m > 3 * progress_m else "stuck in an APF local minimum"
