"""Artificial potential field: one function per potential and force (Eqs 1-5, 7, 16)
and the capped attraction (Eqs 8, 17). Vectorised over boats and obstacles; no
state, so the paper planner and the safe planner share them.

Forces are returned as (n, 2) arrays for n query points. Obstacles are circles
(centres (m, 2), radii (m,)); another boat is a circle of radius 0 (ERRATA 11).
"""
from __future__ import annotations

from typing import Literal

import numpy as np

from usvlink.planner.neighbours import pairs_within

DistanceReading = Literal["edge", "centre"]
CapReading = Literal["when-repelled", "literal"]

# Inside an obstacle the edge distance is <= 0 and Eq 4 would point inwards:
# clamp it so the force stays huge and points away from the centre.
RHO_MIN_M = 1e-3


def attraction_potential(p: np.ndarray, target: np.ndarray, k_att: float) -> np.ndarray:
    """Eq 1: U_att = 1/2 k_att ||p - p_G||^2, per row of p."""
    d = np.asarray(p, float) - target
    return 0.5 * k_att * np.einsum("...i,...i->...", d, d)


def attraction(p: np.ndarray, target: np.ndarray, k_att: float | np.ndarray) -> np.ndarray:
    """Eq 2: F_att = -grad U_att = k_att (p_G - p). k_att may be per row."""
    k = np.asarray(k_att, float)
    if k.ndim == 1:
        k = k[:, None]
    return k * (np.asarray(target, float) - p)


def obstacle_distance(p: np.ndarray, centres: np.ndarray, radii: np.ndarray,
                      distance: DistanceReading = "edge") -> np.ndarray:
    """rho(p, obstacle), (n, m): to the edge (ERRATA 9) or, literally, to the centre."""
    d = np.linalg.norm(np.asarray(p, float)[:, None, :] - centres[None, :, :], axis=-1)
    return d - radii[None, :] if distance == "edge" else d


def repulsion_potential(p: np.ndarray, centres: np.ndarray, radii: np.ndarray, k_rep: float,
                        influence_m: float, distance: DistanceReading = "edge") -> np.ndarray:
    """Eq 3 summed over obstacles: 1/2 k_rep (1/rho - 1/rho_0)^2 for rho <= rho_0, else 0. (n,)"""
    rho = np.maximum(obstacle_distance(p, centres, radii, distance), RHO_MIN_M)
    u = 0.5 * k_rep * (1.0 / rho - 1.0 / influence_m) ** 2
    return np.where(rho <= influence_m, u, 0.0).sum(axis=-1)


def _pair_forces(dx: np.ndarray, dy: np.ndarray, d: np.ndarray, rho: np.ndarray, k_rep: float,
                 influence_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Eq 4 for pairs within rho_0: k (1/rho - 1/rho0) / rho^2 times grad rho = (p - p_O) / ||p - p_O||."""
    rho_c = np.maximum(rho, RHO_MIN_M)
    mag = k_rep * (1.0 / rho_c - 1.0 / influence_m) / (rho_c * rho_c)
    scale = np.divide(mag, d, out=np.zeros_like(d), where=d > 0)
    return dx * scale, dy * scale


def repulsion(p: np.ndarray, centres: np.ndarray, radii: np.ndarray, k_rep: float, influence_m: float,
              distance: DistanceReading = "edge", self_index: np.ndarray | None = None,
              grid_min_pairs: int = 4096) -> tuple[np.ndarray, np.ndarray]:
    """Eqs 4-5 (and 7, 16 with radius 0): the sum of the repulsions on each point.

    Returns (force (n, 2), near (n,) bool: some circle within rho_0). ``self_index[i]``
    names the circle that is point i itself (boat-boat repulsion), or -1.
    Below ``grid_min_pairs`` pairs all pairs are tested; above, only the neighbours
    a uniform grid finds (the same pairs within rho_0, in O(n + m)).
    """
    n, m = len(p), len(radii)
    force = np.zeros((n, 2))
    if n == 0 or m == 0:
        return force, np.zeros(n, bool)
    edge = distance == "edge"
    if n * m < grid_min_pairs:
        dx = p[:, 0, None] - centres[None, :, 0]
        dy = p[:, 1, None] - centres[None, :, 1]
        d = np.sqrt(dx * dx + dy * dy)
        rho = d - radii if edge else d
        if self_index is not None:
            own = self_index >= 0
            if own.all():
                rho[np.arange(n), self_index] = np.inf
            else:
                rho[own, self_index[own]] = np.inf
        near = rho <= influence_m
        if not near.any():
            return force, np.zeros(n, bool)
        qi, cj = np.nonzero(near)
        fx, fy = _pair_forces(dx[qi, cj], dy[qi, cj], d[qi, cj], rho[qi, cj], k_rep, influence_m)
        near_any = near.any(axis=1)
    else:
        reach = influence_m + (float(radii.max()) if edge else 0.0)
        qi, cj = pairs_within(p, centres, reach)
        if self_index is not None:
            keep = self_index[qi] != cj
            qi, cj = qi[keep], cj[keep]
        dx = p[qi, 0] - centres[cj, 0]
        dy = p[qi, 1] - centres[cj, 1]
        d = np.sqrt(dx * dx + dy * dy)
        rho = d - radii[cj] if edge else d
        near = rho <= influence_m
        qi = qi[near]
        if len(qi) == 0:
            return force, np.zeros(n, bool)
        fx, fy = _pair_forces(dx[near], dy[near], d[near], rho[near], k_rep, influence_m)
        near_any = np.bincount(qi, minlength=n) > 0
    force[:, 0] = np.bincount(qi, weights=fx, minlength=n)
    force[:, 1] = np.bincount(qi, weights=fy, minlength=n)
    return force, near_any


def boat_repulsion(p: np.ndarray, boats: np.ndarray, k_rep: float, influence_m: float,
                   self_index: np.ndarray | None = None, grid_min_pairs: int = 4096) -> tuple[np.ndarray, np.ndarray]:
    """Eqs 7, 16: repulsion from the other boats, point to point, same law as obstacles (ERRATA 11)."""
    return repulsion(p, boats, np.zeros(len(boats)), k_rep, influence_m, "edge", self_index, grid_min_pairs)


def capped_attraction(f_att: np.ndarray, f_rep: np.ndarray, cap_weight: float,
                      reading: CapReading = "when-repelled") -> np.ndarray:
    """Eqs 8, 17 with ERRATA 1-2: while ||F_att|| > ||sum F_rep||, scale F_att to a ||sum F_rep||.

    'when-repelled' caps only while ||sum F_rep|| > 0; 'literal' caps always, so with no
    repulsion the attraction becomes zero and the boat has no direction (ERRATA 1).
    """
    if reading == "when-repelled" and not f_rep.any():
        return f_att
    na = np.hypot(f_att[..., 0], f_att[..., 1])
    nr = np.hypot(f_rep[..., 0], f_rep[..., 1])
    cap = na > nr
    if reading == "when-repelled":
        cap &= nr > 0
    elif reading != "literal":
        raise ValueError(f"unknown cap reading {reading!r}")
    scale = np.divide(cap_weight * nr, na, out=np.ones_like(na), where=cap & (na > 0))
    return f_att * scale[..., None]
