# The demo fleet as docker/compose.yaml runs it: one agent container per boat, the emulator's
# boats each on their own link across the compose network, the bus through the router container,
# secured (mutual TLS and access control). Certificates first, from the repository root:
#   usvlink certs --config docker/fleet.yaml docker/certs
#   sudo chown 10001:10001 docker/certs/*.key     # the image's user reads its key (mode 0600)
# Local metres are east/north of `origin`.
fleet: demo
origin: {lat_deg: -35.363261, lon_deg: 149.165230}   # ArduPilot SITL home
control_rate_hz: 10
planner: safe
formation: {shape: paper-triangle, spacing_m: 6.0}
limits: {leader_speed_mps: 1.5, follower_max_speed_mps: 2.0, max_turn_rate_dps: 75}
gains: {goal: 5.0, slot: 5.0, repulsive: 5.0, influence_m: 4.0, cap_weight: 1.0}
boat: {length_m: 1.0, width_m: 0.8}
safety: {brake_decel_mps2: 1.0, prediction_horizon_s: 30}
vessels:                  # the emulator container serves each boat where its link points
  - {id: usv0, link: "udpout:emulator:14551", sysid: 1}
  - {id: usv1, link: "udpout:emulator:14552", sysid: 2}
  - {id: usv2, link: "udpout:emulator:14553", sysid: 3}
  - {id: usv3, link: "udpout:emulator:14554", sysid: 4}
  - {id: usv4, link: "udpout:emulator:14555", sysid: 5}
  - {id: usv5, link: "udpout:emulator:14556", sysid: 6}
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
  mode: client                        # through the router container (`usvlink router`)
  listen: []
  connect: ["tls/router:7447"]
  multicast_scouting: false
  tls:
    certs_dir: /certs                 # each container mounts ca.pem and only its own pair here
    obstacle_sources: [cli]
