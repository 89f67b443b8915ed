"""A deliberately simple plant for emulator tests: six valve-driven integrators with the Plant interface.

Selected with [boards.emulator] plant = "integrator"; the physical plant is sim_backend.plant.Plant.
Cylinder speed is proportional to valve voltage (a different gain per direction), the stroke ends stop
the rod, and the LVDT reading is quantised by the ADC calibration.
"""
from __future__ import annotations

import numpy as np

from hal.backend import N_BOARDS, DioIn
from rig.calibration import Calibration
from rig.config import RigConfig

SPEED_PER_VOLT_EXPAND = 0.02  # m/s per V
SPEED_PER_VOLT_RETRACT = 0.015


class IntegratorPlant:
    """Plant(cfg, seed) stand-in: set_dac_counts, advance, adc_counts, dio_in, t_s."""

    def __init__(self, cfg: RigConfig, seed: int = 0):
        self.cal = Calibration(cfg.cylinders)
        self.stroke_m = cfg.cylinders.stroke_m
        rng = np.random.default_rng(seed)
        self.position_m = 0.5 * self.stroke_m + rng.uniform(-0.005, 0.005, 6)
        self.volts = np.zeros(6)
        self.t_s = 0.0
        self.estop = False

    def set_dac_counts(self, counts) -> None:
        self.volts = self.cal.counts_to_volts(np.asarray(counts))

    def advance(self, seconds: float) -> None:
        gain = np.where(self.volts >= 0, SPEED_PER_VOLT_EXPAND, SPEED_PER_VOLT_RETRACT)
        self.position_m = np.clip(self.position_m + gain * self.volts * seconds, 0.0, self.stroke_m)
        self.t_s += seconds

    def adc_counts(self) -> np.ndarray:
        return self.cal.m_to_counts(self.position_m)

    def dio_in(self) -> np.ndarray:
        at_end = (self.position_m <= 0.0) | (self.position_m >= self.stroke_m)
        out = np.full(N_BOARDS, int(DioIn.VALVE_POWER_OK), dtype=np.uint8)
        for board in range(N_BOARDS):
            if at_end[2 * board] or at_end[2 * board + 1]:
                out[board] |= DioIn.LIMIT_SWITCH
            if self.estop:
                out[board] |= DioIn.ESTOP
        return out
