# Example for a real boat's companion computer (Raspberry Pi / Jetson next to the autopilot).
# Every boat carries the same fleet file; each companion drives only its own boat:
#   usvlink fleet --config companion.yaml --vessels usv1
# and learns the others (the leader's state, the planned formation, obstacles) over Zenoh.
# Links of vessels driven elsewhere are never opened by this process.
fleet: harbour
origin: null                 # the leader's first GPS fix; the leader's process publishes it on the bus
control_rate_hz: 10
planner: safe
formation: {shape: wedge, spacing_m: 6.0}
limits: {leader_speed_mps: 1.5, follower_max_speed_mps: 2.0, max_turn_rate_dps: 45}
boat: {length_m: 1.2, width_m: 1.0}   # BlueBoat-class hull
safety:
  brake_decel_mps2: 1.0     # the filter keeps each boat's braking run-out clear (ATC_DECEL_MAX is about 1 m/s/s)
  prediction_horizon_s: 30  # a moving vessel's sweep 30 s ahead repels (120 s suits only slow scenario boats)
vessels:
  - {id: usv0, link: "/dev/ttyAMA0,921600", sysid: 1}      # autopilot on the Pi's UART (TELEM2, SERIAL2_BAUD 921)
  - {id: usv1, link: "/dev/ttyAMA0,921600", sysid: 2}
  # or: the autopilot (or mavlink-router) sends UDP here, from the one address heard and answered
  - {id: usv2, link: "udpin:0.0.0.0:14550", sysid: 3, autopilot_address: "192.168.2.13:14555"}
mission:
  waypoints:                 # lat/lon, visited goal by goal; local metres (x_m, y_m) work too
    - {lat_deg: -35.362900, lon_deg: 149.165600}
    - {lat_deg: -35.362500, lon_deg: 149.166100}
  arrival_radius_m: 3.0
  station_keeping: loiter    # at the last waypoint every boat goes to LOITER (position, or hold, also possible)
obstacles:
  - {lat_deg: -35.362700, lon_deg: 149.165850, radius_m: 4.0}   # a moored pontoon
mavlink:
  sysid: 255                 # = SYSID_MYGCS (MAV_GCS_SYSID) on the autopilots, so our heartbeat feeds FS_GCS
  compid: 191
  # MAVLink 2 signing: `usvlink keygen /etc/usvlink/mavlink.key`, and the same key on every autopilot
  # (SETUP_SIGNING, e.g. MAVProxy's `signing setup`); unsigned, anyone on the boat network can command them
  signing_key_file: /etc/usvlink/mavlink.key
  telemetry_timeout_s: 1.5
startup: {arm: true, force_arm: false, wait_timeout_s: 120}
zenoh:
  enabled: true
  mode: peer                 # or client, through `usvlink router` (connect: [its endpoint])
  listen: ["tls/0.0.0.0:7447"]                     # the boat network; never the peer default (every interface)
  connect: ["tls/192.168.2.10:7447", "tls/192.168.2.12:7447"]   # the other boats' companions
  multicast_scouting: false
  # the secured bus: mutual TLS and access control (docs/security.md). `usvlink certs --config companion.yaml DIR`
  # makes the CA and the certificates; each companion gets ca.pem and only its own usvN.pem/.key
  tls:
    certs_dir: /etc/usvlink/certs
    obstacle_sources: [cli, radar]    # who may publish obstacles (each only its own)
