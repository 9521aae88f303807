# The demo fleet: the paper's six boats (Table 1 with ERRATA 8) and obstacles (Table 4)
# at real-boat speeds, served by `usvlink emulate --config configs/fleet.yaml` and driven by
# `usvlink fleet --config configs/fleet.yaml`. Local metres are east/north of `origin`.
fleet: demo
origin: {lat_deg: -35.363261, lon_deg: 149.165230}   # ArduPilot SITL home
control_rate_hz: 10
planner: safe             # the production planner (hull clearances, safety filter); "paper" for the method as published
formation: {shape: paper-triangle, spacing_m: 6.0}   # side 12 m: room for real hulls at 1.5 m/s
limits:
  leader_speed_mps: 1.5          # formation speed
  follower_max_speed_mps: 2.0    # = ArduRover WP_SPEED default, the cap of a velocity target
  max_turn_rate_dps: 75
gains: {goal: 5.0, slot: 5.0, repulsive: 5.0, influence_m: 4.0, cap_weight: 1.0}
boat: {length_m: 1.0, width_m: 0.8}
safety:
  brake_decel_mps2: 1.0     # real boats cannot stop at once (ArduRover ATC_DECEL_MAX is about 1 m/s/s)
  prediction_horizon_s: 30  # how far ahead a moving obstacle's sweep repels (120 s suits 0.1 m/s scenario boats)
vessels:                  # leader first; the service sends first (udpout), each boat answers every client
  - {id: usv0, link: "udpout:127.0.0.1:14551", sysid: 1}
  - {id: usv1, link: "udpout:127.0.0.1:14552", sysid: 2}
  - {id: usv2, link: "udpout:127.0.0.1:14553", sysid: 3}
  - {id: usv3, link: "udpout:127.0.0.1:14554", sysid: 4}
  - {id: usv4, link: "udpout:127.0.0.1:14555", sysid: 5}
  - {id: usv5, link: "udpout:127.0.0.1:14556", sysid: 6}
mission:
  goal: {x_m: 48.1, y_m: 38.1}
  arrival_radius_m: 2.0
  station_keeping: position
obstacles:
  - {x_m: 15.0, y_m: 20.0, radius_m: 3.0}
  - {x_m: 25.0, y_m: 10.0, radius_m: 4.0}
  - {x_m: 45.0, y_m: 24.0, radius_m: 1.5}
mavlink: {sysid: 255, compid: 191, heartbeat_hz: 1.0, telemetry_timeout_s: 1.5}
startup: {arm: true, force_arm: false, wait_timeout_s: 60}
zenoh:
  enabled: true
  mode: peer
  listen: ["tcp/127.0.0.1:7447"]
  connect: []
  multicast_scouting: false
emulator:
  speedup: 1.0
