"""Boat physics, one model per steering kind, apart from the autopilot's MAVLink behaviour (sim/vehicle.py).

A model owns the hull's true state (a :class:`usvlink_sim.motion.HullState`, stepped in
place) and turns what the autopilot's mode asks (a :class:`usvlink_sim.motion.Demand`:
a speed and a heading or a turn rate; None for motors off) into motion:

kinematic.py  the default: turns on the spot, follows its demand within accel and turn-rate limits
motorboat.py  SITL's motor boat (SIM_Sailboat's hull) under ArduRover's controllers (sim/rover_control.py),
              steered by rudder.py (``rudder``: SITL motorboat) or skid.py (``skid``: SITL motorboat-skid)
"""
from __future__ import annotations

from usvlink.config import EmulatorConfig

from usvlink_sim.motion import HullState
from usvlink_sim.physics.kinematic import KinematicHull
from usvlink_sim.physics.motorboat import WEATHER, MotorBoatHull


def make_hull_model(state: HullState, emu: EmulatorConfig, params, armed=lambda: True):
    """The physics model ``emu.model`` selects, stepping ``state``; ``params`` is the boat's live
    parameter table; ``armed()`` tells whether its autopilot is armed (SITL's waves need it)."""
    if emu.model == "kinematic":
        return KinematicHull(state, emu, params)
    return MotorBoatHull(state, emu.model, params, WEATHER[emu.weather], armed)
