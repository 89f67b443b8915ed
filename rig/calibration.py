"""Counts <-> SI conversions at the HAL edge: LVDT ADC counts to stroke metres, valve volts to DAC counts."""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from rig.config import CylindersSection

# A tick's six commands are converted one by one in plain Python: numpy's per-call overhead on a
# 6-element array cost more than the arithmetic (the 100 Hz tick's budget, docs/timing.md)
PER_TICK_SIZE = 8


class Calibration:
    """Linear LVDT and DAC calibration shared by every transport and by the board emulator."""

    def __init__(self, cyl: CylindersSection):
        self.adc_full_scale = (1 << cyl.adc_bits) - 1
        self.dac_full_scale = (1 << cyl.dac_bits) - 1
        # Offset-binary converters: 2**bits steps span the range, so mid-scale is exact (0 V at 2048).
        self.m_per_count = (cyl.lvdt_m_at_full_scale - cyl.lvdt_m_at_zero_counts) / (1 << cyl.adc_bits)
        self.m_at_zero = cyl.lvdt_m_at_zero_counts
        self.v_per_count = (cyl.dac_v_at_full_scale - cyl.dac_v_at_zero_counts) / (1 << cyl.dac_bits)
        self.v_at_zero = cyl.dac_v_at_zero_counts
        self.dac_scale = (float(self.v_at_zero), float(self.v_per_count), float(self.dac_full_scale))  # counts_into()'s

    def counts_to_m(self, counts) -> np.ndarray:
        return self.m_at_zero + np.asarray(counts, float) * self.m_per_count

    def m_to_counts(self, position_m) -> np.ndarray:
        """ADC reading of a stroke position (rounded, clipped to the ADC range)."""
        raw = np.rint((np.asarray(position_m, float) - self.m_at_zero) / self.m_per_count)
        return np.clip(raw, 0, self.adc_full_scale).astype(np.int64)

    def volts_to_counts(self, volts) -> np.ndarray:
        """DAC counts of valve voltages (rounded half to even, clipped to the DAC range)."""
        v = np.asarray(volts, float)
        if v.ndim == 1 and v.size <= PER_TICK_SIZE:
            try:
                return np.array([self._volt_counts(x) for x in v.tolist()], dtype=np.int64)
            except (ValueError, OverflowError):  # a NaN or an infinity: whatever the vectorised form makes of it
                pass
        raw = np.rint((v - self.v_at_zero) / self.v_per_count)
        return np.clip(raw, 0, self.dac_full_scale).astype(np.int64)

    def volts_to_counts_into(self, volts: np.ndarray, out: np.ndarray) -> None:
        """volts_to_counts(volts) written into out, a float array (a run-log row's span): compiled, for the control tick.

        volts: a C-ordered (n,) float array (the kernel is built for that type; warm_up() loads it before a loop runs).
        """
        if not counts_into(volts, *self.dac_scale, out):
            out[:] = self.volts_to_counts(volts)  # a NaN or an infinity: whatever the vectorised form makes of it

    def warm_up(self) -> None:
        """Load (or compile) volts_to_counts_into's kernel now, not in the first control tick."""
        self.volts_to_counts_into(np.zeros(6), np.zeros(6))

    def _volt_counts(self, volts: float) -> int:
        """One value as the vectorised form computes it (Python's round() is half to even, as np.rint)."""
        return min(max(round((volts - self.v_at_zero) / self.v_per_count), 0), self.dac_full_scale)

    def counts_to_volts(self, counts) -> np.ndarray:
        return self.v_at_zero + np.asarray(counts, float) * self.v_per_count

    @property
    def zero_volt_counts(self) -> int:
        return int(self.volts_to_counts(0.0))


@njit(cache=True)
def counts_into(volts, v_at_zero, v_per_count, full_scale, out):
    """Calibration._volt_counts of each value into out (np.rint is half to even, as round()); False at a non-finite value."""
    for i in range(volts.shape[0]):
        if not math.isfinite(volts[i]):
            return False
        n = np.rint((volts[i] - v_at_zero) / v_per_count)
        out[i] = full_scale if n > full_scale else n if n > 0.0 else 0.0  # an int's zero: never -0.0
    return True


KERNELS = (counts_into,)
