"""Scheduled and injected faults, evaluated per boat at a sim time.

Kinds (FaultConfig.kind): link-drop (nothing in or out), packet-loss (each
packet in or out lost with a probability), latency (each packet in and out
delayed), gps-jump (the reported and navigated position is offset: the
autopilot believes it, so position control drives the true hull the other
way), dead-autopilot (silent, motors off), takeover (the operator switches
the boat to MANUAL or HOLD once, at at_s), rc-loss (the safety pilot's RC
link is lost: Rover's radio failsafe, FS_THR_ENABLE), battery-low (the
battery monitor reads voltage_v: Rover's battery failsafe once it is below
BATT_LOW_VOLT for BATT_LOW_TIMER), ekf-fail (the EKF's variances read
variance: over FS_EKF_THRESH, Rover's EKF failsafe about 1 s later). What the
boat does about the last three is in sim/vehicle.py.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from usvlink.config import ConfigError, FaultConfig, load_dataclass


@dataclass(frozen=True)
class ActiveFaults:
    link_down: bool = False
    loss_probability: float = 0.0
    latency_s: float = 0.0
    gps_offset_ne: tuple[float, float] = (0.0, 0.0)
    dead: bool = False
    rc_lost: bool = False
    battery_v: float | None = None  # None: the healthy pack
    ekf_variance: float = 0.0  # the EKF's compass, velocity and position variances (0: a perfect estimate)


NO_FAULTS = ActiveFaults()


@dataclass
class Fault:
    cfg: FaultConfig
    start_s: float
    end_s: float
    vessels: frozenset[str]
    applied_to: set[str] = field(default_factory=set)  # takeover: done once per vessel

    def hits(self, vessel_id: str, now: float) -> bool:
        return (not self.vessels or vessel_id in self.vessels) and self.start_s <= now < self.end_s


class FaultSchedule:
    def __init__(self, faults: tuple[FaultConfig, ...], vessel_ids: list[str], path: str = "emulator.faults"):
        self.vessel_ids = set(vessel_ids)
        self.faults: list[Fault] = []
        for i, f in enumerate(faults):
            self._add(f, f.at_s, f"{path}[{i}]")

    def _add(self, f: FaultConfig, start: float, path: str) -> Fault:
        for j, v in enumerate(f.vessels):
            if v not in self.vessel_ids:
                raise ConfigError(f"{path}.vessels[{j}]", f"no vessel {v!r} (known: {', '.join(sorted(self.vessel_ids))})")
        end = math.inf if f.duration_s is None else start + f.duration_s
        if f.kind == "takeover":
            end = math.inf  # a one-shot event: applied once when its time comes
        fault = Fault(f, start, end, frozenset(f.vessels))
        self.faults.append(fault)
        return fault

    def inject(self, data: dict, now: float) -> Fault:
        """A fault given at runtime as a FaultConfig mapping; without at_s it starts now."""
        if not isinstance(data, dict):
            raise ConfigError("fault", "expected a mapping")
        cfg = load_dataclass(FaultConfig, data, "fault")
        return self._add(cfg, cfg.at_s if "at_s" in data else now, "fault")

    def active(self, vessel_id: str, now: float) -> ActiveFaults:
        hit = [f for f in self.faults if f.cfg.kind != "takeover" and f.hits(vessel_id, now)]
        if not hit:
            return NO_FAULTS
        loss = 0.0
        latency = 0.0
        north = east = 0.0
        link_down = dead = rc_lost = False
        battery_v = None
        ekf_variance = 0.0
        for f in hit:
            k = f.cfg.kind
            if k == "link-drop":
                link_down = True
            elif k == "packet-loss":
                loss = 1.0 - (1.0 - loss) * (1.0 - f.cfg.probability)
            elif k == "latency":
                latency += f.cfg.latency_s
            elif k == "gps-jump":
                north += f.cfg.north_m
                east += f.cfg.east_m
            elif k == "dead-autopilot":
                dead = True
            elif k == "rc-loss":
                rc_lost = True
            elif k == "battery-low":
                battery_v = f.cfg.voltage_v if battery_v is None else min(battery_v, f.cfg.voltage_v)
            elif k == "ekf-fail":
                ekf_variance = max(ekf_variance, f.cfg.variance)
        return ActiveFaults(link_down, loss, latency, (north, east), dead, rc_lost, battery_v, ekf_variance)

    def due_takeovers(self, vessel_id: str, now: float) -> list[str]:
        """Modes the operator switches this boat to now (each takeover fires once per boat)."""
        out = []
        for f in self.faults:
            if f.cfg.kind == "takeover" and f.hits(vessel_id, now) and vessel_id not in f.applied_to:
                f.applied_to.add(vessel_id)
                out.append(f.cfg.mode)
        return out

    def describe(self) -> list[dict]:
        return [{"kind": f.cfg.kind, "start_s": f.start_s, "end_s": None if math.isinf(f.end_s) else f.end_s,
                 "vessels": sorted(f.vessels)} for f in self.faults]
