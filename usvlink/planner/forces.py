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


def _repulsion_terms(diff: np.ndarray, radii: np.ndarray, k_rep: float, influence_m: float,
                     distance: DistanceReading) -> tuple[np.ndarray, np.ndarray]:
    """Eq 4 for each (point, obstacle) pair given diff = p - p_O (..., 2): force (..., 2), near (...)."""
    d = np.sqrt(diff[..., 0] ** 2 + diff[..., 1] ** 2)
    rho = d - radii if distance == "edge" else d
    near = rho <= influence_m
    rho_c = np.maximum(rho, RHO_MIN_M)
    # k (1/rho - 1/rho0) / rho^2 times grad rho = (p - p_O) / ||p - p_O||
    mag = np.where(near, k_rep * (1.0 / rho_c - 1.0 / influence_m) / (rho_c * rho_c), 0.0)
    scale = np.divide(mag, d, out=np.zeros_like(d), where=d > 0)
    return diff * scale[..., None], near


def repulsion(p: np.ndarray, centres: np.ndarray, radii: np.ndarray, k_rep: float, influence_m: float,
              distance: DistanceReading = "edge", self_index: np.ndarray | None = None,
              grid_min_pairs: int = 4096) -> tuple[np.ndarray, np.ndarray]:
    """Eqs 4-5 (and 7, 16 with radius 0): the sum of the repulsions on each point.

    Returns (force (n, 2), near (n,) bool: some circle within rho_0). ``self_index[i]``
    names the circle that is point i itself (boat-boat repulsion), or -1.
    Above ``grid_min_pairs`` pairs only neighbours found by a uniform grid are visited.
    """
    p = np.asarray(p, float)
    n, m = len(p), len(radii)
    force = np.zeros((n, 2))
    if n == 0 or m == 0:
        return force, np.zeros(n, bool)
    if n * m < grid_min_pairs:
        diff = p[:, None, :] - centres[None, :, :]
        f, near = _repulsion_terms(diff, radii[None, :], k_rep, influence_m, distance)
        if self_index is not None:
            own = self_index >= 0
            rows = np.nonzero(own)[0]
            f[rows, self_index[own]] = 0.0
            near[rows, self_index[own]] = False
        return f.sum(axis=1), near.any(axis=1)
    reach = influence_m + (float(radii.max()) if distance == "edge" else 0.0)
    qi, cj = pairs_within(p, centres, reach)
    if self_index is not None:
        keep = self_index[qi] != cj
        qi, cj = qi[keep], cj[keep]
    f, near = _repulsion_terms(p[qi] - centres[cj], radii[cj], k_rep, influence_m, distance)
    force[:, 0] = np.bincount(qi, weights=f[:, 0], minlength=n)
    force[:, 1] = np.bincount(qi, weights=f[:, 1], minlength=n)
    near_any = np.bincount(qi, weights=near, minlength=n) > 0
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
    na = np.linalg.norm(f_att, axis=-1)
    nr = np.linalg.norm(f_rep, axis=-1)
    cap = na > nr
    if reading == "when-repelled":
        cap &= nr > 0
    elif reading != "literal":
        raise ValueError(f"unknown cap reading {reading!r}")
    scale = np.divide(cap_weight * nr, na, out=np.ones_like(na), where=cap & (na > 0))
    return f_att * scale[..., None]
