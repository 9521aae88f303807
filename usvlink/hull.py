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

__all__ = [
    "hull_circumradius",
    "hull_corners",
    "point_hull_signed_distance",
    "rect_circle_clearance",
    "rect_rect_clearance",
    "hull_obstacle_clearance",
    "hull_hull_clearance",
]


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
    u, n = _axes(np.asarray(headings, dtype=float))
    x = np.sum(q * u, axis=-1)
    y = np.sum(q * n, axis=-1)
    return _box_signed_distance(x, y, 0.5 * length_m, 0.5 * width_m)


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
    """
    pa = np.asarray(pos_a, dtype=float)
    pb = np.asarray(pos_b, dtype=float)
    ha = np.asarray(head_a, dtype=float)
    hb = np.asarray(head_b, dtype=float)
    pa, pb = np.broadcast_arrays(pa, pb)
    ha, hb = np.broadcast_arrays(ha, hb)
    a, b = 0.5 * length_m, 0.5 * width_m
    ua, na = _axes(ha)
    ub, nb = _axes(hb)
    d = pb - pa
    # separating-axis test: overlap of the projections on each edge normal
    overlaps = []
    for axis in (ua, na, ub, nb):
        ra = a * np.abs(np.sum(ua * axis, -1)) + b * np.abs(np.sum(na * axis, -1))
        rb = a * np.abs(np.sum(ub * axis, -1)) + b * np.abs(np.sum(nb * axis, -1))
        overlaps.append(ra + rb - np.abs(np.sum(d * axis, -1)))
    min_overlap = np.min(np.stack(overlaps, axis=-1), axis=-1)
    # corner-to-hull distances, both ways (exact gap when separated)
    corners_a = hull_corners(pa, ha, length_m, width_m)
    corners_b = hull_corners(pb, hb, length_m, width_m)
    d_b_in_a = point_hull_signed_distance(corners_b, pa[..., None, :], ha[..., None], length_m, width_m)
    d_a_in_b = point_hull_signed_distance(corners_a, pb[..., None, :], hb[..., None], length_m, width_m)
    gap = np.minimum(d_b_in_a.min(axis=-1), d_a_in_b.min(axis=-1))
    return np.where(min_overlap < 0.0, np.maximum(gap, 0.0), -min_overlap)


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
