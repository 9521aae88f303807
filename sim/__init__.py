"""The bundled MAVLink boat emulator behind `usvlink emulate`: ArduRover-like boats on loopback.

vehicle.py   one boat's autopilot: modes, arming, GUIDED targets, failsafe, parameters, telemetry (pure, sim time)
physics/     its hull, one model per emulator.model: kinematic (motion.py), rudder and skid (SITL's motor boats)
motion.py    the kinematic hull: surge and yaw-rate dynamics, drift, steering to a point, loiter (pure)
rover_control.py ArduRover's steering and speed controllers, for the rudder and skid hulls (pure)
params.py    the parameters it honours, old and new names
streams.py   when a boat sends its streamed telemetry: ArduPilot's buckets on the boat's own loop ticks (pure)
faults.py    scheduled and injected faults
mavlink_io.py one boat's endpoint: UDP/TCP sockets, per-datagram parsing, signing, link faults
runner.py    all boats in one event loop on one sim clock; contacts; control port; summary
cli.py       `usvlink emulate` arguments -> Emulator

It imports only usvlink.geo, usvlink.hull, usvlink.mavlink.wire and usvlink.config, never the planner.
"""
