"""Physical config (m/s, deg/s) -> per-step PlannerParams for a given dt."""
from __future__ import annotations

import math

from usvlink.config import (BoatConfig, FleetConfig, FormationConfig, GainsConfig, LimitsConfig,
                            PaperReadingsConfig, SafetyConfig, ScenarioConfig)
from usvlink.planner.formation import formation_offsets
from usvlink.planner.model import PlannerParams

# The stall detector gives up after the leader has driven this far without
# getting one step closer to the goal: long enough to go round a large obstacle.
STALL_PATH_M = 40.0


def build_params(*, dt_s: float, limits: LimitsConfig, gains: GainsConfig, boat: BoatConfig,
                 formation: FormationConfig, n_boats: int,
                 readings: PaperReadingsConfig | None = None,
                 safety: SafetyConfig | None = None) -> PlannerParams:
    readings = readings or PaperReadingsConfig()
    offsets = formation_offsets(formation, n_boats, readings.slot_bearing)
    step_m = limits.leader_speed_mps * dt_s
    turn_rad = math.radians(limits.max_turn_rate_dps) * dt_s
    # at least two full turns' worth of steps, or STALL_PATH_M of travel
    window = max(int(math.ceil(STALL_PATH_M / step_m)), int(math.ceil(4 * math.pi / turn_rad)))
    return PlannerParams(
        dt_s=dt_s,
        leader_speed_mps=limits.leader_speed_mps,
        follower_max_speed_mps=limits.follower_max_speed_mps,
        max_turn_rate_rad_s=math.radians(limits.max_turn_rate_dps),
        k_goal=gains.goal, k_slot=gains.slot, k_rep=gains.repulsive,
        influence_m=gains.influence_m, cap_weight=gains.cap_weight,
        slot_offsets=offsets,
        boat_length_m=boat.length_m, boat_width_m=boat.width_m,
        readings=readings,
        safety=safety or SafetyConfig(),
        stall_window_steps=window,
        turn_radius_m=boat.turn_radius_m if boat.steering == "rudder" else 0.0,
        steerage_speed_mps=boat.steerage_speed_mps if boat.steering == "rudder" else 0.0,
    )


def scenario_boats(cfg: ScenarioConfig) -> int:
    """Number of boats in a scenario: formation.boats, or len(slots) + 1, or 6 for the paper triangle."""
    return cfg.n_boats()


def params_from_scenario(cfg: ScenarioConfig) -> PlannerParams:
    return build_params(dt_s=cfg.dt_s, limits=cfg.limits, gains=cfg.gains, boat=cfg.boat,
                        formation=cfg.formation, n_boats=scenario_boats(cfg), readings=cfg.readings,
                        safety=cfg.safety)


def params_from_fleet(cfg: FleetConfig, dt_s: float) -> PlannerParams:
    """The fleet service's params: one slot per follower vessel, paper readings at their defaults."""
    return build_params(dt_s=dt_s, limits=cfg.limits, gains=cfg.gains, boat=cfg.boat,
                        formation=cfg.formation, n_boats=len(cfg.vessels), safety=cfg.safety)
