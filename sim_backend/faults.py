"""Fault injection for the sim backend ([[sim.faults]]): e-stop press, LVDT wire break, frozen LVDT reading."""
from __future__ import annotations

import numpy as np
import structlog

from rig.cfg_sim import FaultEntry

log = structlog.get_logger("sim_backend")

WIRE_BREAK_COUNTS = 0  # an open LVDT secondary drives the ADC to its lower rail


class FaultSchedule:
    """Which faults are active at sim time t, and what they do to the sensor readings."""

    def __init__(self, entries):
        self.entries = [e if isinstance(e, FaultEntry) else FaultEntry(**e) for e in entries]
        self.active = [False] * len(self.entries)
        self.frozen_counts: dict[int, int] = {}
        self.estop_pressed = False

    def _is_on(self, entry: FaultEntry, t: float) -> bool:
        return t >= entry.at_s - 1e-9 and (entry.duration_s == 0 or t < entry.at_s + entry.duration_s - 1e-9)

    def update(self, t: float, backend) -> None:
        for k, entry in enumerate(self.entries):
            on = self._is_on(entry, t)
            if on != self.active[k]:
                log.info("sim_backend.fault", kind=entry.kind, cylinder=entry.cylinder, on=on, t_s=round(t, 4))
                if on and entry.kind == "frozen_sensor":
                    self.frozen_counts[k] = int(backend.plant.adc_counts()[entry.cylinder - 1])
            self.active[k] = on
        self.estop_pressed = any(a and e.kind == "estop" for a, e in zip(self.active, self.entries))

    def sensor_counts(self, adc: np.ndarray, backend) -> np.ndarray:
        for k, entry in enumerate(self.entries):
            if not self.active[k]:
                continue
            if entry.kind == "wire_break":
                adc[entry.cylinder - 1] = WIRE_BREAK_COUNTS
            elif entry.kind == "frozen_sensor":
                adc[entry.cylinder - 1] = self.frozen_counts[k]
        return adc
