"""The planner's data: fleet state, obstacles, per-step parameters, one step's result.

Everything is numpy float64 in the local ENU frame (metres, x east, y north),
angles in radians counter-clockwise from +x (the paper's convention). Row 0 of
every per-boat array is the leader.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from usvlink.config import ObstacleConfig, PaperReadingsConfig, SafetyConfig


@dataclass(frozen=True)
class Obstacles:
    """M circular obstacles."""

    centres: np.ndarray     # (M, 2)
    radii: np.ndarray       # (M,)
    velocities: np.ndarray  # (M, 2) m/s, zeros when static

    def __post_init__(self) -> None:
        c = np.asarray(self.centres, dtype=float).reshape(-1, 2)
        r = np.asarray(self.radii, dtype=float).reshape(-1)
        v = np.asarray(self.velocities, dtype=float).reshape(-1, 2)
        if not (len(c) == len(r) == len(v)):
            raise ValueError(f"obstacles: {len(c)} centres, {len(r)} radii, {len(v)} velocities")
        object.__setattr__(self, "centres", c)
        object.__setattr__(self, "radii", r)
        object.__setattr__(self, "velocities", v)

    def __len__(self) -> int:
        return len(self.radii)

    @classmethod
    def empty(cls) -> "Obstacles":
        return cls(np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2)))

    @classmethod
    def from_config(cls, obstacles: tuple[ObstacleConfig, ...]) -> "Obstacles":
        if not obstacles:
            return cls.empty()
        return cls(np.array([[o.x_m, o.y_m] for o in obstacles]),
                   np.array([o.radius_m for o in obstacles]),
                   np.array([[o.vx_mps, o.vy_mps] for o in obstacles]))

    def concat(self, other: "Obstacles") -> "Obstacles":
        return Obstacles(np.concatenate([self.centres, other.centres]),
                         np.concatenate([self.radii, other.radii]),
                         np.concatenate([self.velocities, other.velocities]))

    def moved(self, dt_s: float) -> "Obstacles":
        """The obstacles dt_s later, each moving at its constant velocity."""
        return Obstacles(self.centres + self.velocities * dt_s, self.radii, self.velocities)


@dataclass(frozen=True)
class FleetState:
    """N boats, row 0 = the leader."""

    positions: np.ndarray     # (N, 2) actual positions p_A
    headings: np.ndarray      # (N,)
    speeds: np.ndarray        # (N,)
    formation_heading: float  # theta_yaw: slot geometry uses this, never a noisy compass
    memory: object = None     # planner-private (stall detector etc.); opaque to callers, carry it over

    def __post_init__(self) -> None:
        object.__setattr__(self, "positions", np.asarray(self.positions, dtype=float).reshape(-1, 2))
        object.__setattr__(self, "headings", np.asarray(self.headings, dtype=float).reshape(-1))
        object.__setattr__(self, "speeds", np.asarray(self.speeds, dtype=float).reshape(-1))
        object.__setattr__(self, "formation_heading", float(self.formation_heading))

    @property
    def n_boats(self) -> int:
        return len(self.positions)


@dataclass(frozen=True)
class PlannerParams:
    """Per-step limits derived from the physical ones and dt (see params.py)."""

    dt_s: float
    leader_speed_mps: float        # v_f
    follower_max_speed_mps: float  # v_m
    max_turn_rate_rad_s: float     # omega_m per second
    k_goal: float                  # goal attractive gain
    k_slot: float                  # ideal-position attractive gain
    k_rep: float                   # repulsive gain (obstacles and boats, ERRATA 11)
    influence_m: float             # rho_0
    cap_weight: float              # a (Eq 8, 17)
    slot_offsets: np.ndarray       # (K, 2) follower slots in the leader body frame (x ahead, y to port)
    boat_length_m: float = 1.0
    boat_width_m: float = 0.8
    readings: PaperReadingsConfig = field(default_factory=PaperReadingsConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)  # planner 'safe' only (usvlink/planner/safe.py)
    stall_window_steps: int = 400  # no progress for this many steps = stalled (see params.py)
    # a rudder boat's smallest turning radius (m): it turns at most v dt / r per step, not at all
    # without way on; 0 = a boat that turns on the spot (skid steering, the paper's model)
    turn_radius_m: float = 0.0
    steerage_speed_mps: float = 0.0  # rudder: the least speed a boat that must turn keeps
    grid_min_pairs: int = 4096     # use the neighbour grid above this many boat x (obstacle + boat) pairs

    def __post_init__(self) -> None:
        object.__setattr__(self, "slot_offsets", np.asarray(self.slot_offsets, dtype=float).reshape(-1, 2))

    @property
    def leader_step_m(self) -> float:
        """v_f * dt: how far the leader moves in one step."""
        return self.leader_speed_mps * self.dt_s

    @property
    def follower_max_step_m(self) -> float:
        return self.follower_max_speed_mps * self.dt_s

    @property
    def max_turn_rad(self) -> float:
        """omega_m * dt: the largest heading change in one step."""
        return self.max_turn_rate_rad_s * self.dt_s

    @property
    def leader_goal_tolerance_m(self) -> float:
        """ERRATA 13: the leader is at the goal within one step."""
        return self.leader_step_m

    @property
    def rudder(self) -> bool:
        return self.turn_radius_m > 0

    @property
    def slot_tolerance_m(self) -> float:
        return self.readings.slot_reached_m


@dataclass(frozen=True)
class StepResult:
    state: FleetState        # after the step
    slots: np.ndarray        # (N, 2) ideal positions p_I (row 0 = the leader's)
    velocities: np.ndarray   # (N, 2) m/s: (new position - old position) / dt, what a boat is commanded
    leader_at_goal: bool
    in_slot: np.ndarray      # (N,) bool, row 0 = leader_at_goal
    repelled: np.ndarray     # (N,) bool
    reference: np.ndarray    # (N,) str: "goal" or "slot" (which attractor each boat used)
    forces: dict             # "attraction", "repulsion", "total": (N, 2) arrays
    stalled: bool
    stall_reason: str | None
    # (N,) where each boat is turning to: the heading of its total force (Eqs 10-11, 19-20), which the
    # turn limit lets it reach over this and later steps; its planned heading where it holds still or
    # where the safety filter chose another motion. A vessel's autopilot may be led towards it.
    wanted_headings: np.ndarray

    @classmethod
    def of_step(cls, before: FleetState, after: FleetState, dt_s: float, *, slots: np.ndarray,
                in_slot: np.ndarray, repelled: np.ndarray, reference: np.ndarray, attraction: np.ndarray,
                repulsion: np.ndarray, stall_reason: str | None, wanted_headings: np.ndarray) -> "StepResult":
        """The result of one step from ``before`` to ``after``, with what follows from them derived once."""
        return cls(state=after, slots=slots, velocities=(after.positions - before.positions) / dt_s,
                   leader_at_goal=bool(in_slot[0]), in_slot=in_slot, repelled=repelled, reference=reference,
                   forces={"attraction": attraction, "repulsion": repulsion, "total": attraction + repulsion},
                   stalled=stall_reason is not None, stall_reason=stall_reason, wanted_headings=wanted_headings)


def in_slot_flags(params: PlannerParams, slots: np.ndarray, positions: np.ndarray, leader_at_goal: bool) -> np.ndarray:
    """(N,) bool: row 0 the leader at the goal, the others each follower within tolerance of its slot."""
    flags = np.empty(len(positions), bool)
    flags[0] = leader_at_goal
    gap = slots[1:] - positions[1:]
    flags[1:] = np.hypot(gap[:, 0], gap[:, 1]) <= params.slot_tolerance_m
    return flags
