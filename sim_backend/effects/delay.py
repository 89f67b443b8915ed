"""delay: transport delay tau between DAC and valve; u_valve(t) = u_dac(t - tau), any tau (fractional ticks).

The plant keeps the history of the held DAC input (piecewise constant) and feeds each integration step
the exact average of the delayed input over that step, so sub-step delays shift the response too.
"""
from __future__ import annotations

import numpy as np


class DelayLine:
    """History of a piecewise-constant (6,) input; averages of the delayed input over sub-steps."""

    def __init__(self, delay_s: np.ndarray, u0: np.ndarray, t0: float):
        self.delay_s = np.asarray(delay_s, float)
        self.times = [t0 - float(self.delay_s.max()) - 1.0]
        self.values = [np.array(u0, float)]

    def push(self, t: float, u: np.ndarray) -> None:
        if t <= self.times[-1]:
            self.values[-1] = np.array(u, float)
        else:
            self.times.append(t)
            self.values.append(np.array(u, float))

    def averages(self, t0: float, h: float, n: int) -> np.ndarray:
        """(n, 6) mean of the delayed input over [t0 + j h, t0 + (j+1) h]."""
        times = np.array(self.times)
        values = np.array(self.values)  # (m, 6)
        widths = np.diff(np.append(times, np.inf))[:-1, None]
        cumulative = np.vstack([np.zeros((1, 6)), np.cumsum(values[:-1] * widths, axis=0)])  # integral at event times
        edges = t0 + h * np.arange(n + 1)[:, None] - self.delay_s[None, :]  # (n+1, 6)
        idx = np.clip(np.searchsorted(times, edges, side="right") - 1, 0, None)
        cols = np.arange(6)[None, :]
        integral = cumulative[idx, cols] + values[idx, cols] * (edges - times[idx])
        self._prune(t0 - float(self.delay_s.max()))
        return np.diff(integral, axis=0) / h

    def _prune(self, t_keep: float) -> None:
        while len(self.times) > 2 and self.times[1] <= t_keep:
            del self.times[0], self.values[0]
