"""Pure planners: state in, commands out; no clock, no I/O, no globals.

``step(name, params, state, goal, obstacles, slot_ids=None)`` runs one step of the
planner called ``name``: "paper" (the paper's method, usvlink.planner.paper) or
"safe" (the production planner, usvlink.planner.safe, imported when first asked for).
"""
from __future__ import annotations

import importlib

import numpy as np

from usvlink.planner.formation import world_slots
from usvlink.planner.model import FleetState, Obstacles, PlannerParams, StepResult

PLANNERS = {"paper": "usvlink.planner.paper", "safe": "usvlink.planner.safe"}

__all__ = ["FleetState", "Obstacles", "PlannerParams", "StepResult", "PLANNERS", "planner_step",
           "step", "initial_state"]


def planner_step(name: str):
    """The step function of a named planner (imported lazily)."""
    try:
        module = PLANNERS[name]
    except KeyError:
        raise ValueError(f"unknown planner {name!r} (known: {', '.join(PLANNERS)})") from None
    return importlib.import_module(module).step


def step(name: str, params: PlannerParams, state: FleetState, goal: np.ndarray, obstacles: Obstacles,
         slot_ids: np.ndarray | None = None, stations: np.ndarray | None = None) -> StepResult:
    """One step of planner ``name``. ``stations``: fixed stations at the goal (safe planner only; the
    paper's method has no station keeping: its followers keep their slots round the leader)."""
    if stations is not None and name == "safe":
        return planner_step(name)(params, state, goal, obstacles, slot_ids, stations)
    return planner_step(name)(params, state, goal, obstacles, slot_ids)


def initial_state(params: PlannerParams, x: float, y: float, heading: float,
                  slot_ids: np.ndarray | None = None) -> FleetState:
    """The leader at (x, y) with ``heading``, every follower in its slot with the same heading."""
    ids = np.arange(len(params.slot_offsets)) if slot_ids is None else np.asarray(slot_ids, dtype=np.int64)
    leader = np.array([x, y], float)
    positions = np.vstack([leader[None, :], world_slots(leader, heading, params.slot_offsets[ids])])
    n = len(positions)
    return FleetState(positions, np.full(n, float(heading)), np.zeros(n), float(heading))
