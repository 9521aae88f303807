"""The paper's method: one step of Algorithm 1 for N boats and M obstacles.

Leader: Eqs 7-14 (force, capped attraction, heading, turn limit, constant speed v_f).
Followers: Eqs 15-26 (slot, force, heading, turn limit, speed from the distance to
the goal or the slot, position update). Each ambiguity of the text is a reading
in ``params.readings`` (shared/paper/ERRATA.md); the defaults reproduce the paper.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from usvlink.geo import wrap_pi
from usvlink.planner.forces import attraction, boat_repulsion, capped_attraction, repulsion
from usvlink.planner.formation import world_slots
from usvlink.planner.model import FleetState, Obstacles, PlannerParams, StepResult, in_slot_flags

TWO_PI = 2.0 * math.pi


def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    """Wrap angles into (-pi, pi] (vectorised; geo.wrap_pi is the scalar one)."""
    w = np.mod(np.asarray(a, float) + math.pi, TWO_PI) - math.pi
    if w.ndim == 0:
        return np.float64(math.pi) if w == -math.pi else w
    w[w == -math.pi] = math.pi
    return w


def wrap_angle1(a: float) -> float:
    """wrap_angle of one angle, on plain floats (bit for bit: Python's float % is numpy's mod); a tenth of its cost."""
    w = (a + math.pi) % TWO_PI - math.pi
    return math.pi if w == -math.pi else w


def desired_heading(force: np.ndarray, current: np.ndarray | float, reading: str = "atan2") -> np.ndarray | float:
    """Eqs 10-11, 19-20: the heading of the combined force; ERRATA 4 atan2, literal arctan(Im/Re).
    A zero force keeps the current heading (ERRATA 14)."""
    if isinstance(current, float):  # one boat (the leader): the same formulas on Python floats
        fx, fy = float(force[0]), float(force[1])
        if fx == 0 and fy == 0:
            return current
        if reading == "atan2":
            return math.atan2(fy, fx)
        if reading == "arctan":
            return math.atan(fy / fx) if fx != 0 else math.copysign(math.pi / 2, fy)
        raise ValueError(f"unknown heading reading {reading!r}")
    fx, fy = force[..., 0], force[..., 1]
    zero = (fx == 0) & (fy == 0)
    if reading == "atan2":
        h = np.arctan2(fy, fx)
    elif reading == "arctan":
        with np.errstate(divide="ignore", invalid="ignore"):
            h = np.where(fx != 0, np.arctan(fy / np.where(fx != 0, fx, 1.0)), np.copysign(math.pi / 2, fy))
    else:
        raise ValueError(f"unknown heading reading {reading!r}")
    return np.where(zero, current, h)


def limit_turn(current: np.ndarray | float, desired: np.ndarray | float, max_turn_rad: float,
               reading: str = "wrapped") -> np.ndarray | float:
    """Eqs 12-13, 21-22: turn towards ``desired`` by at most omega_m.

    'wrapped' (ERRATA 5): delta = wrap(desired - current), new = current + clamp(delta, +-omega_m),
    wrapped into (-pi, pi]. 'literal': if |current - desired| <= omega_m take desired, else
    always turn +omega_m (no sign, no wrap), which makes followers orbit.
    """
    if isinstance(current, float):  # one boat (the leader): the same formulas on Python floats
        if reading == "wrapped":
            delta = wrap_pi(desired - current)
            return wrap_pi(current + min(max(delta, -max_turn_rad), max_turn_rad))
        if reading == "literal":
            return desired if abs(current - desired) <= max_turn_rad else current + max_turn_rad
        raise ValueError(f"unknown turn_limit reading {reading!r}")
    current = np.asarray(current, float)
    desired = np.asarray(desired, float)
    if reading == "wrapped":
        delta = wrap_angle(desired - current)
        return wrap_angle(current + np.minimum(np.maximum(delta, -max_turn_rad), max_turn_rad))
    if reading == "literal":
        delta = current - desired  # Eq 12 as printed
        return np.where(np.abs(delta) <= max_turn_rad, desired, current + max_turn_rad)
    raise ValueError(f"unknown turn_limit reading {reading!r}")


def follower_speed(distance_m: np.ndarray, max_speed_mps: float, dt_s: float, reading: str = "per-dt") -> np.ndarray:
    """Eq 25: v = v_m if far, else slow down so as to land on the reference.
    ERRATA 15 'per-dt': min(v_m, d / dt); 'literal': min(v_m, d)."""
    d = np.asarray(distance_m, float)
    if reading == "per-dt":
        return np.minimum(max_speed_mps, d / dt_s)
    if reading == "literal":
        return np.minimum(max_speed_mps, d)
    raise ValueError(f"unknown speed reading {reading!r}")


def advance(positions: np.ndarray, headings: np.ndarray, speeds: np.ndarray, dt_s: float) -> np.ndarray:
    """Eqs 14, 26 (ERRATA 6): p_A <- p_A + v (cos beta, sin beta) dt."""
    out = np.empty(np.shape(positions))
    dist = speeds * dt_s
    out[..., 0] = positions[..., 0] + dist * np.cos(headings)
    out[..., 1] = positions[..., 1] + dist * np.sin(headings)
    return out


@dataclass(frozen=True)
class PaperMemory:
    """The stall detector's state (the paper has none; it only reports, never acts)."""

    best_goal_distance_m: float = math.inf
    steps_without_progress: int = 0
    steps_since_arrival: int = 0


def _stall(params: PlannerParams, mem: PaperMemory, dist_goal: float, arrived: bool,
           all_in_slot: bool) -> tuple[PaperMemory, str | None]:
    if arrived:
        n = mem.steps_since_arrival + 1 if not all_in_slot else 0
        new = PaperMemory(mem.best_goal_distance_m, 0, n)
        if n >= params.stall_window_steps:
            return new, f"followers not in their slots {n} steps after the leader reached the goal"
        return new, None
    if dist_goal < mem.best_goal_distance_m - params.leader_step_m:
        return PaperMemory(dist_goal, 0, 0), None
    n = mem.steps_without_progress + 1
    new = PaperMemory(mem.best_goal_distance_m, n, 0)
    if n >= params.stall_window_steps:
        return new, f"leader got no closer to the goal in {n} steps (APF local minimum)"
    return new, None


def step(params: PlannerParams, state: FleetState, goal: np.ndarray, obstacles: Obstacles,
         slot_ids: np.ndarray | None = None) -> StepResult:
    """One iteration of Algorithm 1."""
    rd = params.readings
    goal = np.asarray(goal, float)
    pos = state.positions
    n = len(pos)
    offsets = params.slot_offsets[:n - 1] if slot_ids is None else params.slot_offsets[np.asarray(slot_ids, np.int64)]
    mem = state.memory if isinstance(state.memory, PaperMemory) else PaperMemory()
    dt = params.dt_s
    centres, radii = obstacles.centres, obstacles.radii
    kw = dict(k_rep=params.k_rep, influence_m=params.influence_m, grid_min_pairs=params.grid_min_pairs)

    f_att = np.zeros((n, 2))
    f_rep = np.zeros((n, 2))
    repelled = np.zeros(n, bool)
    new_pos = pos.copy()
    new_head = state.headings.copy()
    wanted = state.headings.copy()
    speeds = np.zeros(n)

    # obstacle repulsion on every boat where it stands (Eqs 7, 16, first sums)
    r_obs_all, near_obs_all = repulsion(pos, centres, radii, distance=rd.obstacle_distance, **kw)

    # ---- leader (Eqs 7-14): moves first, at constant speed v_f, until it is at the goal
    theta = state.formation_heading
    p0 = pos[0]
    tol = params.leader_goal_tolerance_m
    if math.hypot(goal[0] - p0[0], goal[1] - p0[1]) > tol:
        lead = pos[:1]
        r_boat, _ = boat_repulsion(lead, pos[1:], **kw)
        f_rep[0] = r_obs_all[0] + r_boat[0]                              # Eq 7
        repelled[0] = near_obs_all[0]
        f_att[:1] = capped_attraction(attraction(lead, goal, params.k_goal), f_rep[:1],
                                      params.cap_weight, rd.cap)         # Eq 8
        total0 = f_att[:1] + f_rep[:1]                                   # Eq 9
        want = desired_heading(total0[0], theta, rd.heading)             # Eqs 10-11
        theta = limit_turn(theta, want, params.max_turn_rad, rd.turn_limit)  # Eqs 12-13
        speeds[0] = params.leader_speed_mps
        step_m = params.leader_speed_mps * dt
        new_pos[0] = (p0[0] + step_m * math.cos(theta), p0[1] + step_m * math.sin(theta))  # Eq 14
        new_head[0] = theta
        wanted[0] = want
    p0 = new_pos[0]
    dist_goal = math.hypot(goal[0] - p0[0], goal[1] - p0[1])
    leader_at_goal = dist_goal <= tol

    # ---- followers (Eqs 15-26)
    slots = np.empty((n, 2))
    slots[0] = p0
    slots[1:] = world_slots(p0, theta, offsets)                          # Eq 15
    reference = np.full(n, "slot", dtype=object)
    reference[0] = "goal"
    if n > 1:
        if rd.follower_update == "simultaneous":
            groups = [slice(1, n)]
        else:
            groups = [slice(i, i + 1) for i in range(1, n)]
        for r in groups:
            # ERRATA 12: the leader's new pose; the other followers' positions as they stand
            # (previous ones when simultaneous, already-updated ones before i when sequential)
            pf = pos[r]
            head = state.headings[r]
            r_boat, near_boat = boat_repulsion(pf, new_pos, self_index=np.arange(r.start, r.stop), **kw)
            rep = r_obs_all[r] + r_boat                                  # Eq 16
            near_obs = near_obs_all[r]
            rep_flag = near_obs | near_boat if rd.repelled_by == "obstacles-and-boats" else near_obs
            if rep_flag.any():  # p_T: the goal while repelled (ERRATA 10), else the slot
                target = np.where(rep_flag[:, None], goal[None, :], slots[r])
                k = np.where(rep_flag, params.k_goal, params.k_slot)
            else:
                target, k = slots[r], params.k_slot
            att = capped_attraction(attraction(pf, target, k), rep, params.cap_weight, rd.cap)  # Eq 17
            total = att + rep                                            # Eq 18
            want = desired_heading(total, head, rd.heading)              # Eqs 19-20
            turned = limit_turn(head, want, params.max_turn_rad, rd.turn_limit)  # Eqs 21-22
            to_ref = target - pf
            d_ref = np.hypot(to_ref[:, 0], to_ref[:, 1])                 # Eqs 23-24
            v = follower_speed(d_ref, params.follower_max_speed_mps, dt, rd.speed)  # Eq 25
            to_slot = slots[r] - pf
            settled = np.hypot(to_slot[:, 0], to_slot[:, 1]) <= params.slot_tolerance_m  # Algorithm 1 line 9
            if settled.any():
                v = np.where(settled, 0.0, v)
                turned = np.where(settled, head, turned)
            new_pos[r] = advance(pf, turned, v, dt)                      # Eq 26 (ERRATA 6)
            new_head[r] = turned
            wanted[r] = np.where(settled, head, want)
            speeds[r] = v
            f_att[r], f_rep[r] = att, rep
            repelled[r] = rep_flag
            if rep_flag.any():
                reference[r] = np.where(rep_flag, "goal", "slot")

    in_slot = in_slot_flags(params, slots, new_pos, bool(leader_at_goal))
    mem, reason = _stall(params, mem, dist_goal, leader_at_goal, bool(in_slot[1:].all()))
    return StepResult.of_step(state, FleetState(new_pos, new_head, speeds, theta, mem), dt, slots=slots,
                              in_slot=in_slot, repelled=repelled, reference=reference,
                              attraction=f_att, repulsion=f_rep, stall_reason=reason, wanted_headings=wanted)
