"""Fast (numba) counts <-> SI conversions for the plants' per-tick I/O, identical to rig.calibration.Calibration."""
from __future__ import annotations

import numpy as np

from sim_backend.jit import njit


class FastIO:
    """Calibration constants of one rig, with compiled DAC->volts and stroke->ADC conversions."""

    def __init__(self, cal, valve_limit_v: float):
        self.v_at_zero, self.v_per_count, self.limit = float(cal.v_at_zero), float(cal.v_per_count), float(valve_limit_v)
        self.m_at_zero, self.m_per_count, self.adc_full = float(cal.m_at_zero), float(cal.m_per_count), int(cal.adc_full_scale)

    def volts(self, counts, out: np.ndarray) -> None:
        dac_to_volts(np.asarray(counts, dtype=np.int64).reshape(6), self.v_at_zero, self.v_per_count, self.limit, out)

    def warm_up(self) -> None:
        """Compile (or load from the cache) both conversions now, not in the first control tick."""
        self.volts(np.zeros(6, dtype=np.int64), np.empty(6))
        self.counts(np.zeros(6))

    def counts(self, stroke_m: np.ndarray) -> np.ndarray:
        out = np.empty(6, dtype=np.int64)
        stroke_to_adc(stroke_m, self.m_at_zero, self.m_per_count, self.adc_full, out)
        return out


@njit
def dac_to_volts(counts, v_at_zero, v_per_count, limit, out):
    for i in range(counts.shape[0]):
        v = v_at_zero + counts[i] * v_per_count
        out[i] = min(max(v, -limit), limit)


@njit
def stroke_to_adc(stroke, m_at_zero, m_per_count, full, out):
    """Round-half-even like numpy.rint, clipped to the ADC range."""
    for i in range(stroke.shape[0]):
        raw = np.rint((stroke[i] - m_at_zero) / m_per_count)
        out[i] = int(min(max(raw, 0.0), float(full)))
