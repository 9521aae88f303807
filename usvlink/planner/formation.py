"""Formation slots: (bearing, distance) pairs in the paper's convention (Eq 6),
named shapes for any number of boats, slots in the world frame (Eq 15), and
whether a formation fits its hulls (tightest_slot_pair).

The paper's convention (ERRATA 7): a follower's bearing alpha is measured so
that alpha = 270 deg is dead astern, 240 port-astern, 300 starboard-astern,
180 abeam to port, 0 abeam to starboard, 90 ahead. Its effective bearing in the
leader's body frame (x ahead, y to port) is alpha - 90 deg. The literal reading
uses alpha itself, which puts the paper's followers beside the leader.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Sequence

import numpy as np

from usvlink.config import ConfigError, FormationConfig
from usvlink.hull import hull_circumradius, planar_norm, rect_rect_clearance

SlotBearingReading = Literal["astern", "literal"]
SHAPES = ("paper-triangle", "line-abreast", "column", "wedge", "diamond")


def slot_offsets_from_pairs(bearings_deg: Sequence[float], distances_m: Sequence[float],
                            reading: SlotBearingReading = "astern") -> np.ndarray:
    """Eq 6: x_i = l_i cos(alpha_i), y_i = l_i sin(alpha_i) in the leader body frame,
    with alpha_i - 90 deg under the 'astern' reading (ERRATA 7). Returns (K, 2)."""
    a = np.radians(np.asarray(bearings_deg, dtype=float))
    if reading == "astern":
        a = a - math.pi / 2
    elif reading != "literal":
        raise ValueError(f"unknown slot_bearing reading {reading!r}")
    l = np.asarray(distances_m, dtype=float)
    return np.stack([l * np.cos(a), l * np.sin(a)], axis=-1).reshape(-1, 2)


def world_slots(leader_position: np.ndarray, formation_heading: float, offsets: np.ndarray) -> np.ndarray:
    """Eq 15: p_Ii = p_I0 + R(theta_yaw) (x_i, y_i). Returns (K, 2)."""
    c, s = math.cos(formation_heading), math.sin(formation_heading)
    ox, oy = offsets[:, 0], offsets[:, 1]
    out = np.empty_like(offsets)
    out[:, 0] = leader_position[0] + c * ox - s * oy
    out[:, 1] = leader_position[1] + s * ox + c * oy
    return out


def _pair(x: float, y: float) -> tuple[float, float]:
    """A paper-convention (bearing_deg, distance_m) from a vector in the paper's frame."""
    return math.degrees(math.atan2(y, x)) % 360.0, math.hypot(x, y)


def shape_pairs(shape: str, n_boats: int, spacing_m: float = 3.0) -> list[tuple[float, float]]:
    """The followers' (bearing_deg, distance_m) pairs of a named shape for n_boats (leader included).

    paper-triangle: Table 1 with ERRATA 8 (six boats, side 2 x spacing);
    line-abreast: alternately port and starboard; column: in line astern;
    wedge: a V opening astern at +-45 deg; diamond: a square lattice turned 45 deg, leader at the front.
    """
    if n_boats < 1:
        raise ValueError("a formation needs at least the leader")
    k = n_boats - 1
    s = spacing_m
    if shape == "paper-triangle":
        if n_boats != 6:
            raise ValueError(f"paper-triangle has 6 boats, not {n_boats}")
        return [(240.0, s), (300.0, s), (240.0, 2 * s), (270.0, math.sqrt(3) * s), (300.0, 2 * s)]
    if shape == "line-abreast":
        return [(180.0 if i % 2 else 0.0, s * math.ceil(i / 2)) for i in range(1, k + 1)]
    if shape == "column":
        return [(270.0, s * i) for i in range(1, k + 1)]
    if shape == "wedge":
        return [(225.0 if i % 2 else 315.0, s * math.ceil(i / 2)) for i in range(1, k + 1)]
    if shape == "diamond":
        n = max(2, math.ceil(math.sqrt(n_boats)))
        u = (math.cos(math.radians(225)), math.sin(math.radians(225)))
        v = (math.cos(math.radians(315)), math.sin(math.radians(315)))
        pts = sorted(((a, b) for a in range(n) for b in range(n) if (a, b) != (0, 0)),
                     key=lambda ab: (ab[0] + ab[1], abs(ab[0] - ab[1]), -ab[0]))
        return [_pair(s * (a * u[0] + b * v[0]), s * (a * u[1] + b * v[1])) for a, b in pts[:k]]
    raise ValueError(f"unknown formation shape {shape!r} (known: {', '.join(SHAPES)})")


def formation_pairs(cfg: FormationConfig, n_boats: int) -> list[tuple[float, float]]:
    """The followers' (bearing_deg, distance_m) pairs a formation config asks for."""
    if cfg.slots is not None:
        return [(sl.bearing_deg, sl.distance_m) for sl in cfg.slots]
    try:
        return shape_pairs(cfg.shape, n_boats, cfg.spacing_m)
    except ValueError as e:
        raise ConfigError("formation", str(e)) from None


def formation_offsets(cfg: FormationConfig, n_boats: int, reading: SlotBearingReading = "astern") -> np.ndarray:
    """(K, 2) follower slot offsets in the leader body frame for a formation config."""
    pairs = formation_pairs(cfg, n_boats)
    if not pairs:
        return np.zeros((0, 2))
    b, d = zip(*pairs)
    return slot_offsets_from_pairs(b, d, reading)


# ---------------------------------------------------------------- does the formation fit?

@dataclass(frozen=True)
class SlotPair:
    """Two boats of a formation at their slots: indices 0 (the leader) .. K (follower k at slot k)."""

    a: int
    b: int
    distance_m: float       # centre to centre
    clearance_m: float      # hull to hull (rect_rect_clearance): negative when the hulls overlap


def tightest_slot_pair(offsets: np.ndarray, length_m: float, width_m: float) -> SlotPair | None:
    """The pair of boats whose hulls are closest with every boat at its slot and at the formation heading
    (the leader at the origin, followers at ``offsets`` (K, 2) in its body frame); None for one boat.

    Clearances between hulls of one heading do not depend on that heading, so the body frame serves."""
    pos = np.vstack([np.zeros((1, 2)), np.asarray(offsets, dtype=float).reshape(-1, 2)])
    n = len(pos)
    if n < 2:
        return None
    centre = planar_norm(pos[:, None, :] - pos[None, :, :])
    i, j = np.triu_indices(n, 1)
    # the tightest pair is among the nearest centres: hulls further apart than the closest centres plus
    # both circumradii cannot have a smaller gap (a fleet of hundreds costs its near pairs, not N^2 SATs)
    d = centre[i, j]
    near = d <= d.min() + 2 * hull_circumradius(length_m, width_m) + 1e-9
    i, j = i[near], j[near]
    gaps = rect_rect_clearance(pos[i], np.zeros(len(i)), pos[j], np.zeros(len(j)), length_m, width_m)
    k = int(np.argmin(gaps))
    return SlotPair(int(i[k]), int(j[k]), float(centre[i[k], j[k]]), float(gaps[k]))


# ---------------------------------------------------------------- stations at the goal

@dataclass(frozen=True)
class Stations:
    """Where each boat holds at the goal: row 0 the leader's, then follower k's at row k."""

    points: np.ndarray   # (K+1, 2) local m
    spread: float        # how much the formation was grown about the goal to keep the stations apart
    kept: bool           # every spacing and clearance kept (False: the water round the goal is too tight)


def resolve_stations(goal: np.ndarray, formation_heading: float, offsets: np.ndarray, *, spacing_m: float,
                     obstacle_centres: np.ndarray, obstacle_radii: np.ndarray, clearance_m: float,
                     search_rings: int = 16, ring_points: int = 48, moved_spacing_m: float | None = None,
                     search_step_m: float | None = None) -> Stations:
    """The stations at the goal: the slots round it at the formation heading (Eq 15), then spread so
    that any two are at least ``spacing_m`` apart and each is at least ``clearance_m`` from every
    obstacle's edge.

    A boat held at a station wanders inside a disc round it (ArduRover's loiter dead band and its
    coasting), so the slots, which fit hulls standing exactly on them, are not enough: the caller asks
    for room for two such discs plus the margin. First the whole formation is grown about the goal
    until its nearest stations are far enough apart (its shape kept); then, leader first, a station
    too near an obstacle or a station already placed moves to the nearest point that is not, searched
    on rings round it (``search_rings`` of them, ``search_step_m`` apart, by default spacing_m / 8: at most
    twice the spacing away, so that a station does not leap over an obstacle out of a pocket). Where none is
    found the station stays and ``kept`` says so.

    ``moved_spacing_m`` (default spacing_m): how far a moved station keeps from every other. A formation's
    slots fit its hulls at the formation heading only; a station moved off its slot may sit in any
    direction from its neighbours, so it keeps room for hulls at any heading, while the unmoved slots keep
    the formation's own spacing (the planner's stations: spacing_m the formation's nearest slots, so that
    a tight formation is not spread)."""
    goal = np.asarray(goal, float)
    pts = np.vstack([goal[None], world_slots(goal, formation_heading, np.asarray(offsets, float).reshape(-1, 2))])
    n = len(pts)
    centres = np.asarray(obstacle_centres, float).reshape(-1, 2)
    keep_out = np.asarray(obstacle_radii, float).reshape(-1) + clearance_m
    spread = 1.0
    if n > 1:
        nearest = float(planar_norm(pts[:, None, :] - pts[None, :, :])[np.triu_indices(n, 1)].min())
        if 0.0 < nearest < spacing_m:
            spread = spacing_m / nearest
            pts = goal + (pts - goal) * spread

    moved_spacing = spacing_m if moved_spacing_m is None else moved_spacing_m
    moved = np.zeros(n, bool)

    def free(q: np.ndarray, k: int, moving: bool) -> np.ndarray:
        ok = np.ones(len(q), bool)
        if len(centres):
            ok &= (planar_norm(q[:, None, :] - centres[None]) >= keep_out[None] - 1e-9).all(axis=1)
        if k:
            need = np.where(moved[:k] | moving, moved_spacing, spacing_m)
            ok &= (planar_norm(q[:, None, :] - pts[None, :k]) >= need[None] - 1e-9).all(axis=1)
        return ok

    step_m = spacing_m / 8.0 if search_step_m is None else search_step_m
    angles = formation_heading + np.linspace(0.0, 2.0 * math.pi, ring_points, endpoint=False)
    ring = np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    kept = True
    for k in range(n):
        if free(pts[k:k + 1], k, False)[0]:
            continue
        for j in range(1, search_rings + 1):
            q = pts[k] + ring * (j * step_m)
            ok = free(q, k, True)
            if ok.any():
                pts[k] = q[int(np.argmax(ok))]
                moved[k] = True
                break
        else:
            kept = False
    return Stations(pts, spread, kept)
