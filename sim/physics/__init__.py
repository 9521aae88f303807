"""Boat physics, one model per steering kind, apart from the autopilot's MAVLink behaviour (sim/vehicle.py).

A model owns the hull's true state (a :class:`sim.motion.HullState`, stepped in
place) and turns what the autopilot's mode asks (a :class:`sim.motion.Demand`:
a speed and a heading or a turn rate; None for motors off) into motion:

kinematic.py  the default: turns on the spot, follows its demand within accel and turn-rate limits
"""
from __future__ import annotations

from usvlink.config import EmulatorConfig

from sim.motion import HullState
from sim.physics.kinematic import KinematicHull


def make_hull_model(state: HullState, emu: EmulatorConfig, params):
    """The physics model ``emu`` selects, stepping ``state``; ``params`` is the boat's live parameter table."""
    return KinematicHull(state, emu, params)
