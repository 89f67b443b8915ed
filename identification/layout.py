"""Where the periodic test signal sits in a recorded reference: period, start, number of periods, analysis window.

A log may state `scm_period_samples` and `scm_lead_in_samples`; otherwise the period is the lag of
the strongest autocorrelation peak of the reference's increments, and the periodic part is found
backwards from the end of the activity. The analysis window is the last full period (the first is
discarded: the response has not reached its periodic steady state there).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rig.errors import UserError


class LayoutError(UserError):
    """The reference is not a periodic test signal the estimators can use."""


@dataclass(frozen=True)
class SignalLayout:
    """Sample indices of the periodic test signal inside a record."""

    period: int
    start: int  # first sample of the first period
    periods: int
    detected: bool  # True when found from the reference, False when stated by the log

    @property
    def window(self) -> slice:
        """The last full period."""
        first = self.start + (self.periods - 1) * self.period
        return slice(first, first + self.period)

    @property
    def end(self) -> int:
        return self.start + self.periods * self.period


def find_period(ref: np.ndarray, min_lag: int = 64) -> int:
    """Period (samples) of the reference from the autocorrelation of its increments."""
    steps = np.diff(ref)
    steps = steps - steps.mean()
    n = len(steps)
    if n < 4 * min_lag:
        raise LayoutError(f"reference too short ({n + 1} samples) to find a test-signal period")
    spec = np.fft.rfft(steps, 2 * n)
    acf = np.fft.irfft(np.abs(spec) ** 2)[:n]
    if acf[0] <= 0:
        raise LayoutError("reference is constant: no test signal in this log")
    acf = acf / acf[0]
    lag = min_lag + int(np.argmax(acf[min_lag: n // 2 + 1]))
    if acf[lag] < 0.2:
        raise LayoutError(f"reference shows no repeating test signal (best autocorrelation {acf[lag]:.2f} at lag {lag}); "
                          "state scm_period_samples in the log metadata")
    return refine_lag(steps, lag)


def refine_lag(steps: np.ndarray, lag: int) -> int:
    """The neighbouring integer lag with the smallest periodic mismatch."""
    best = min(range(max(1, lag - 2), lag + 3), key=lambda p: np.mean((steps[p:] - steps[:-p]) ** 2) if p < len(steps) else np.inf)
    return int(best)


def activity_end(ref: np.ndarray) -> int:
    """One past the last sample at which the reference differs from its final hold value."""
    tol = max(1e-7, 1e-4 * np.ptp(ref))
    moving = np.flatnonzero(np.abs(ref - ref[-1]) > tol)
    return int(moving[-1]) + 1 if len(moving) else 0


def periodic_count(ref: np.ndarray, end: int, period: int, tol: float = 0.02) -> int:
    """How many full periods end at `end` (each matching its successor within tol of the signal RMS)."""
    last = ref[end - period:end]
    scale = np.std(last) or 1.0
    count = 1
    while end - (count + 1) * period >= 0:
        a = ref[end - (count + 1) * period:end - count * period]
        b = ref[end - count * period:end - (count - 1) * period]
        if np.sqrt(np.mean((a - b) ** 2)) > tol * scale:
            break
        count += 1
    return count


def find_layout(ref: np.ndarray, period: int | None = None, lead_in: int | None = None) -> SignalLayout:
    """Layout of the test signal in one cylinder's reference; stated values win over detection."""
    ref = np.asarray(ref, float)
    n = len(ref)
    if period is not None and lead_in is not None:
        if period <= 0 or lead_in < 0 or lead_in + period > n:
            raise LayoutError(f"scm_period_samples = {period}, scm_lead_in_samples = {lead_in} do not fit a record of {n} samples")
        return SignalLayout(int(period), int(lead_in), (n - lead_in) // period, detected=False)
    period = int(period) if period else find_period(ref)
    end = activity_end(ref)
    if end < period:
        raise LayoutError(f"the reference moves for only {end} samples, less than one period ({period})")
    if lead_in is not None:
        count = max(1, (end - lead_in) // period)
        return SignalLayout(period, int(lead_in), count, detected=False)
    # the active part ends inside the quiet gap of the last period; a later end is within the hold
    count = periodic_count(ref, end, period)
    start = end - count * period
    return SignalLayout(period, start, count, detected=True)
