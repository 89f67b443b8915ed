"""Counts <-> SI conversions at the HAL edge: LVDT ADC counts to stroke metres, valve volts to DAC counts."""
from __future__ import annotations

import numpy as np

from rig.config import CylindersSection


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

    def counts_to_m(self, counts) -> np.ndarray:
        return self.m_at_zero + np.asarray(counts, float) * self.m_per_count

    def m_to_counts(self, position_m) -> np.ndarray:
        """ADC reading of a stroke position (rounded, clipped to the ADC range)."""
        raw = np.rint((np.asarray(position_m, float) - self.m_at_zero) / self.m_per_count)
        return np.clip(raw, 0, self.adc_full_scale).astype(np.int64)

    def volts_to_counts(self, volts) -> np.ndarray:
        raw = np.rint((np.asarray(volts, float) - self.v_at_zero) / self.v_per_count)
        return np.clip(raw, 0, self.dac_full_scale).astype(np.int64)

    def counts_to_volts(self, counts) -> np.ndarray:
        return self.v_at_zero + np.asarray(counts, float) * self.v_per_count

    @property
    def zero_volt_counts(self) -> int:
        return int(self.volts_to_counts(0.0))
