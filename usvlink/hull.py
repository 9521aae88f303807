"""Hull rectangle geometry: exact signed clearances between boats and obstacles.

A boat's hull is a rectangle length_m x width_m centred at its position, its
long axis along its heading (radians CCW from +x, local ENU metres). Obstacles
are circles. Shared by the planner (safety filter), the report/metrics and the
emulator (contact log), so that all three agree on what a contact is.

Sign convention: a clearance is the gap in metres; 0 means touching and a
negative value means overlap (for rectangle-rectangle it is minus the
penetration depth; for rectangle-circle it is the signed distance from the
circle's centre to the rectangle minus the radius).

Every function broadcasts numpy arrays; no loops over boats.
"""
from __future__ import annotations

import math

import numpy as np

try:        # numpy >= 2
    from numpy._core.multiarray import c_einsum as einsum
    from numpy._core.umath import clip
except ImportError:     # pragma: no cover (numpy 1.x)
    from numpy.core.multiarray import c_einsum as einsum
    from numpy.core.umath import clip

__all__ = [
    "planar_norm",
    "planar_stack",
    "clip",
    "einsum",
    "hull_circumradius",
    "hull_corners",
    "point_hull_signed_distance",
    "rect_circle_clearance",
    "rect_rect_clearance",
    "rect_rect_clearance_few",
    "hull_obstacle_clearance",
    "hull_hull_clearance",
]


def planar_norm(v) -> np.ndarray:
    """Lengths of planar vectors (..., 2): np.linalg.norm(v, axis=-1) bit for bit, at half its cost
    (the planner takes thousands of small ones a step)."""
    v = np.asarray(v, dtype=float)
    x, y = v[..., 0], v[..., 1]
    return np.sqrt(x * x + y * y)


# ``clip``: np.clip's own ufunc (np.clip reaches it through three Python calls; the same values)
# ``einsum``: np.einsum's C function, which np.einsum calls as it is without ``optimize`` (the same values,
# without its Python wrapper and dispatcher)


def planar_stack(x, y) -> np.ndarray:
    """np.stack([x, y], axis=-1), the same values, at a third of its cost for two arrays of one shape
    (planar vectors from their components; the planner builds hundreds of small ones a step)."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if x.shape != y.shape:
        return np.stack([x, y], axis=-1)
    out = np.empty(x.shape + (2,))
    out[..., 0] = x
    out[..., 1] = y
    return out


def hull_circumradius(length_m: float, width_m: float) -> float:
    """Radius of the smallest circle about the hull centre that holds the hull.
    Any point of the hull moves at most this times the turn angle when the hull turns."""
    return 0.5 * math.hypot(length_m, width_m)


def _axes(headings: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors along (u) and across (n, port) the hull; shape (..., 2)."""
    c, s = np.cos(headings), np.sin(headings)
    return np.stack([c, s], axis=-1), np.stack([-s, c], axis=-1)


def hull_corners(positions, headings, length_m: float, width_m: float) -> np.ndarray:
    """Corners (..., 4, 2) in order bow-port, bow-starboard, stern-starboard, stern-port."""
    p = np.asarray(positions, dtype=float)
    u, n = _axes(np.asarray(headings, dtype=float))
    a, b = 0.5 * length_m, 0.5 * width_m
    signs = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, -1.0], [-1.0, 1.0]])
    return (p[..., None, :]
            + signs[:, 0, None] * a * u[..., None, :]
            + signs[:, 1, None] * b * n[..., None, :])


def _box_signed_distance(x: np.ndarray, y: np.ndarray, a: float, b: float) -> np.ndarray:
    """Signed distance of local points (x, y) to the box [-a, a] x [-b, b]."""
    dx = np.abs(x) - a
    dy = np.abs(y) - b
    outside = np.hypot(np.maximum(dx, 0.0), np.maximum(dy, 0.0))
    inside = np.minimum(np.maximum(dx, dy), 0.0)
    return outside + inside


def point_hull_signed_distance(points, positions, headings, length_m: float, width_m: float) -> np.ndarray:
    """Signed distance from points (..., 2) to hulls (..., 2)/(...): > 0 outside, < 0 inside."""
    q = np.asarray(points, dtype=float) - np.asarray(positions, dtype=float)
    h = np.asarray(headings, dtype=float)
    c, s = np.cos(h), np.sin(h)
    qx, qy = q[..., 0], q[..., 1]
    return _box_signed_distance(qx * c + qy * s, qx * -s + qy * c, 0.5 * length_m, 0.5 * width_m)


def rect_circle_clearance(positions, headings, length_m: float, width_m: float, centres, radii) -> np.ndarray:
    """Elementwise (broadcast) gap between hulls and circles' edges; negative = overlap."""
    return point_hull_signed_distance(centres, positions, headings, length_m, width_m) - np.asarray(radii, dtype=float)


def rect_rect_clearance(pos_a, head_a, pos_b, head_b, length_m: float, width_m: float) -> np.ndarray:
    """Elementwise (broadcast) gap between two equal hulls; minus the penetration depth when they overlap.

    Separated (by the separating-axis test on the four edge normals): the
    distance between two disjoint convex polygons is attained at a vertex of
    one of them, so it is the smallest corner-to-other-hull distance.
    Overlapping: the smallest overlap of the projections on those axes
    (the exact penetration depth for 2-D convex polygons), negated.
    (Written out in x and y components: it is the planner's innermost loop.)
    """
    pa = np.asarray(pos_a, dtype=float)
    pb = np.asarray(pos_b, dtype=float)
    ha = np.asarray(head_a, dtype=float)
    hb = np.asarray(head_b, dtype=float)
    a, b = 0.5 * length_m, 0.5 * width_m
    uax, uay = np.cos(ha), np.sin(ha)          # along hull a; across (port) is (-uay, uax)
    ubx, uby = np.cos(hb), np.sin(hb)
    dx = pb[..., 0] - pa[..., 0]
    dy = pb[..., 1] - pa[..., 1]
    # separating-axis test on the edge normals ua, na, ub, nb: the projections of the other hull's
    # axes on each (|cos|, |sin| of the heading difference) and of the centre offset
    cab = np.abs(uax * ubx + uay * uby)          # |ua . ub| = |na . nb|
    sab = np.abs(uax * -uby + uay * ubx)         # |ua . nb| = |na . ub|
    r_cross = a * cab + b * sab                  # b's half-extent on ua (and a's on ub)
    r_side = a * sab + b * cab                   # b's half-extent on na (and a's on nb)
    min_overlap = np.minimum(
        np.minimum(a + r_cross - np.abs(dx * uax + dy * uay), b + r_side - np.abs(dx * -uay + dy * uax)),
        np.minimum(r_cross + a - np.abs(dx * ubx + dy * uby), r_side + b - np.abs(dx * -uby + dy * ubx)))
    # corner-to-hull distances, both ways (exact gap when separated): the four corners of b in a's frame,
    # and of a in b's, along a last axis (one pass over all four instead of four passes over small arrays)
    ca = np.array([a, a, -a, -a])              # corner offsets along the hull (sa * a) ...
    cb = np.array([b, -b, -b, b])              # ... and across it (sb * b): bow-port, bow-starboard, ...
    dx, dy = dx[..., None], dy[..., None]
    uax, uay, ubx, uby = uax[..., None], uay[..., None], ubx[..., None], uby[..., None]
    qx = dx + ca * ubx - cb * uby
    qy = dy + ca * uby + cb * ubx
    gap_b = _box_signed_distance(qx * uax + qy * uay, qx * -uay + qy * uax, a, b).min(axis=-1)
    qx = -dx + ca * uax - cb * uay
    qy = -dy + ca * uay + cb * uax
    gap_a = _box_signed_distance(qx * ubx + qy * uby, qx * -uby + qy * ubx, a, b).min(axis=-1)
    return np.where(min_overlap < 0.0, np.maximum(np.minimum(gap_b, gap_a), 0.0), -min_overlap)


def rect_rect_clearance_few(pos_a: np.ndarray, head_a: np.ndarray, pos_b: np.ndarray, head_b: np.ndarray,
                            length_m: float, width_m: float) -> np.ndarray:
    """rect_rect_clearance of k pairs of hulls, (k, 2), (k,), (k, 2), (k,) (finite), bit for bit (tested so):
    its operations in its order on plain floats, with numpy's cos, sin and hypot (one call each for all pairs).
    For a few pairs it costs a fraction of the ~60 numpy calls of the vectorised one."""
    a, b = 0.5 * length_m, 0.5 * width_m
    ha, hb = np.asarray(head_a, dtype=float), np.asarray(head_b, dtype=float)
    corners = ((a, b), (a, -b), (-a, -b), (-a, b))
    overlaps, boxes, outs = [], [], []       # per pair: its min_overlap; per corner: its inside part, (x, y) outside
    for (pax, pay), (pbx, pby), uax, uay, ubx, uby in zip(np.asarray(pos_a, dtype=float).tolist(),
                                                         np.asarray(pos_b, dtype=float).tolist(), np.cos(ha).tolist(),
                                                         np.sin(ha).tolist(), np.cos(hb).tolist(), np.sin(hb).tolist()):
        dx, dy = pbx - pax, pby - pay
        cab = abs(uax * ubx + uay * uby)
        sab = abs(uax * -uby + uay * ubx)
        r_cross = a * cab + b * sab
        r_side = a * sab + b * cab
        overlaps.append(min(min(a + r_cross - abs(dx * uax + dy * uay), b + r_side - abs(dx * -uay + dy * uax)),
                            min(r_cross + a - abs(dx * ubx + dy * uby), r_side + b - abs(dx * -uby + dy * ubx))))
        for ox, oy, vx, vy, wx, wy in ((dx, dy, ubx, uby, uax, uay), (-dx, -dy, uax, uay, ubx, uby)):
            for ca, cb in corners:                 # a corner of one hull in the other's frame (_box_signed_distance)
                qx = ox + ca * vx - cb * vy
                qy = oy + ca * vy + cb * vx
                ddx = abs(qx * wx + qy * wy) - a
                ddy = abs(qx * -wy + qy * wx) - b
                boxes.append(min(max(ddx, ddy), 0.0))
                outs.append((max(ddx, 0.0), max(ddy, 0.0)))
    if not overlaps:
        return np.zeros(0)
    ox, oy = zip(*outs)
    box = [o + i for o, i in zip(np.hypot(ox, oy).tolist(), boxes)]
    gaps = []
    for k, overlap in enumerate(overlaps):
        g = box[8 * k:8 * k + 8]
        gaps.append(max(min(min(g[:4]), min(g[4:])), 0.0) if overlap < 0.0 else -overlap)
    return np.array(gaps)


def hull_obstacle_clearance(positions, headings, length_m: float, width_m: float, centres, radii) -> np.ndarray:
    """(N, M) gap between each boat's hull and each circle's edge (m); negative = inside."""
    p = np.asarray(positions, dtype=float).reshape(-1, 2)
    h = np.asarray(headings, dtype=float).reshape(-1)
    c = np.asarray(centres, dtype=float).reshape(-1, 2)
    r = np.asarray(radii, dtype=float).reshape(-1)
    return rect_circle_clearance(p[:, None, :], h[:, None], length_m, width_m, c[None, :, :], r[None, :])


def hull_hull_clearance(positions, headings, length_m: float, width_m: float) -> np.ndarray:
    """(N, N) hull-to-hull gap for every pair (m); <= 0 when touching or overlapping; +inf diagonal."""
    p = np.asarray(positions, dtype=float).reshape(-1, 2)
    h = np.asarray(headings, dtype=float).reshape(-1)
    out = rect_rect_clearance(p[:, None, :], h[:, None], p[None, :, :], h[None, :], length_m, width_m)
    np.fill_diagonal(out, np.inf)
    return out
