# Section 5.2 of the paper (configs/paper-obstacles.yaml) with `planner: safe`:
# the same boats, limits, gains, obstacles, start and goal; hull-aware distances,
# the safety margin and the last-line filter (safety: defaults, spelled out below).
name: paper Section 5.2, with obstacles, planner safe
planner: safe            # the production planner (usvlink/planner/safe.py)
dt_s: 1.0                 # one iteration = 1 s
formation: {shape: paper-triangle, spacing_m: 3.0}   # equilateral, side 6 m
limits: {leader_speed_mps: 0.1, follower_max_speed_mps: 0.2, max_turn_rate_dps: 15}   # Table 2
gains: {goal: 5.0, slot: 5.0, repulsive: 5.0, influence_m: 1.0, cap_weight: 1.0}      # Table 3
boat: {length_m: 1.0, width_m: 0.8}
start: {x_m: 0.0, y_m: 0.0, heading_deg: 0.0}
goal: {x_m: 48.1, y_m: 38.1}
obstacles:                # Table 4
  - {x_m: 15.0, y_m: 20.0, radius_m: 3.0}
  - {x_m: 25.0, y_m: 10.0, radius_m: 4.0}
  - {x_m: 45.0, y_m: 24.0, radius_m: 1.5}
max_iterations: 3000
readings:                 # ERRATA.md readings (the defaults, spelled out)
  cap: when-repelled
  heading: atan2
  turn_limit: wrapped
  slot_bearing: astern
  obstacle_distance: edge
  repelled_by: obstacles
  follower_update: simultaneous
  speed: per-dt
  slot_reached_m: 0.01
safety:                   # planner: safe only (usvlink/config.py SafetyConfig)
  margin_m: 0.3
  hard_margin_m: 0.05
  influence_m: null       # derived: v_m / omega_m + 2 v_m dt
