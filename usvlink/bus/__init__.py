"""The fleet bus over Eclipse Zenoh: key space (keys), messages (schema), the pure view, FleetBus."""
from usvlink.bus.fleet_bus import FleetBus
from usvlink.bus.schema import Formation, Obstacle, SchemaError, VesselState, decode, encode
from usvlink.bus.view import ActiveObstacle, BusSnapshot, BusView, PeerState

__all__ = ["FleetBus", "Formation", "Obstacle", "SchemaError", "VesselState", "decode", "encode",
           "ActiveObstacle", "BusSnapshot", "BusView", "PeerState"]
