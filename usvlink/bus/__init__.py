"""The fleet bus over Eclipse Zenoh: key space (keys), messages (schema), the pure view, FleetBus."""
from usvlink.bus.fleet_bus import FleetBus
from usvlink.bus.schema import (EventLog, Formation, Obstacle, SchemaError, VesselState, VesselStatus, decode,
                                encode)
from usvlink.bus.view import ActiveObstacle, BusSnapshot, BusView, PeerState

__all__ = ["FleetBus", "EventLog", "Formation", "Obstacle", "SchemaError", "VesselState", "VesselStatus", "decode",
           "encode",
           "ActiveObstacle", "BusSnapshot", "BusView", "PeerState"]
