# Section 5.1 of the paper: the six-boat triangle with no obstacles. The leader
# turns from +x towards the goal; the followers settle into their slots.
name: paper Section 5.1, no obstacles
planner: paper
dt_s: 1.0
formation: {shape: paper-triangle, spacing_m: 3.0}
limits: {leader_speed_mps: 0.1, follower_max_speed_mps: 0.2, max_turn_rate_dps: 15}
gains: {goal: 5.0, slot: 5.0, repulsive: 5.0, influence_m: 1.0, cap_weight: 1.0}
boat: {length_m: 1.0, width_m: 0.8}
start: {x_m: 0.0, y_m: 0.0, heading_deg: 0.0}
goal: {x_m: 48.1, y_m: 38.1}
obstacles: []
max_iterations: 3000
