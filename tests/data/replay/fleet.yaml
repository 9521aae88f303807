# the config tests/data/replay/run.jsonl.gz was recorded with (usvlink emulate + usvlink fleet --exit-at-goal, --speedup 5)
fleet: replay
origin:
  lat_deg: -35.363261
  lon_deg: 149.16523
control_rate_hz: 10
planner: safe
formation:
  shape: wedge
  spacing_m: 6.0
limits:
  leader_speed_mps: 1.5
  follower_max_speed_mps: 2.0
  max_turn_rate_dps: 75
gains:
  goal: 5.0
  slot: 5.0
  repulsive: 5.0
  influence_m: 4.0
  cap_weight: 1.0
boat:
  length_m: 1.0
  width_m: 0.8
safety:
  brake_decel_mps2: 1.0
  prediction_horizon_s: 30
vessels:
- id: usv0
  link: udpout:127.0.0.1:58590
  sysid: 1
  start:
    x_m: 0
    y_m: 0
    heading_deg: 45.0
- id: usv1
  link: udpout:127.0.0.1:34754
  sysid: 2
  start:
    x_m: -4.2
    y_m: -4.2
    heading_deg: 45.0
- id: usv2
  link: udpout:127.0.0.1:43967
  sysid: 3
  start:
    x_m: 4.2
    y_m: -4.2
    heading_deg: 45.0
mission:
  goal:
    x_m: 14.0
    y_m: 16.0
  arrival_radius_m: 2.0
  station_keeping: position
obstacles:
- x_m: 6.0
  y_m: 8.0
  radius_m: 2.0
mavlink:
  sysid: 255
  compid: 191
  heartbeat_hz: 1.0
  telemetry_timeout_s: 1.5
startup:
  arm: true
  force_arm: false
  wait_timeout_s: 60
zenoh:
  enabled: false
emulator:
  speedup: 1.0
