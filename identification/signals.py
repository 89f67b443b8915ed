"""SCM test signals: the band-limited time-stretched pulse (paper Fig. 1), an odd random-phase multisine, and the identify-run reference.

Time-stretched pulse (TSP): an impulse whose spectrum passes a quadratic phase-shift filter
H(f) = |A(f)| exp(-j phi(f)), phi' = 2 pi tau(f) with the group delay tau rising linearly from 0 at
the band's low edge to the sweep length at its high edge: a periodic linear chirp over the band.
|A(f)| is flat where the amplitude alone limits the reference and falls off as 1/f (velocity limit)
and 1/f^2 (acceleration limit) above, so the reference respects the supervisor's limits; bins
outside the band are zero. The compression (identification.compress) divides by the spectrum of
the reference actually recorded, so the shaping never has to be known afterwards.

Trade-off against the multisine: the TSP has the lowest crest factor (~1.4, most energy for a
given stroke) and moves through the band once per period, so each direction switch happens at a
known frequency (what the paper's pre-processor relies on). The odd random-phase multisine puts
all frequencies in every instant (reversals at every frequency, higher crest factor ~3, less
energy per bin for the same peak), but only odd bins carry energy, so even-order distortion of the
direction-dependent plant shows up in the unexcited even bins as a nonlinearity check.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rig.errors import UserError


class SignalError(UserError):
    """Test signal parameters that cannot produce a usable signal."""


@dataclass(frozen=True)
class SignalSpec:
    """What the test signal must be: one period of N samples at rate_hz, peak amplitude_m about mid-stroke."""

    rate_hz: float = 100.0
    length_samples: int = 4096
    sweep_samples: int = 3072
    band_hz: tuple[float, float] = (0.1, 10.0)
    amplitude_m: float = 0.02
    velocity_limit_m_per_s: float = 0.3
    acceleration_limit_m_per_s2: float = 6.0
    limit_margin: float = 0.7
    kind: str = "tsp"
    seed: int = 1


def band_bins(spec: SignalSpec) -> np.ndarray:
    """Indices of the rfft bins inside the band (DC excluded)."""
    freqs = np.fft.rfftfreq(spec.length_samples, 1.0 / spec.rate_hz)
    lo, hi = spec.band_hz
    if not 0 < lo < hi <= spec.rate_hz / 2:
        raise SignalError(f"identification.band_hz = {spec.band_hz}: need 0 < low < high <= rate/2 = {spec.rate_hz / 2} Hz")
    bins = np.flatnonzero((freqs >= lo) & (freqs <= hi) & (freqs > 0))
    if len(bins) < 8:
        raise SignalError(f"identification.band_hz = {spec.band_hz} holds only {len(bins)} frequency bins of a "
                          f"{spec.length_samples}-sample period; widen the band or lengthen the period")
    return bins


def envelope_shape(freqs: np.ndarray, spec: SignalSpec) -> np.ndarray:
    """Relative amplitude per frequency: 1, then 1/f and 1/f^2 where velocity / acceleration limits bind."""
    w = 2 * np.pi * np.maximum(freqs, 1e-9)
    a = spec.amplitude_m
    v_cap = spec.limit_margin * spec.velocity_limit_m_per_s / w
    acc_cap = spec.limit_margin * spec.acceleration_limit_m_per_s2 / w**2
    return np.minimum(1.0, np.minimum(v_cap, acc_cap) / a)


def tsp_period(spec: SignalSpec) -> np.ndarray:
    """One period (N samples, m, zero mean) of the band-limited time-stretched pulse, starting in its quiet gap."""
    n = spec.length_samples
    if not 0 < spec.sweep_samples <= n:
        raise SignalError(f"identification.sweep_samples = {spec.sweep_samples}: must be in 1..length_samples ({n})")
    freqs = np.fft.rfftfreq(n, 1.0 / spec.rate_hz)
    bins = band_bins(spec)
    lo, hi = freqs[bins[0]], freqs[bins[-1]]
    # group delay in samples rising linearly over the band -> phase quadratic in frequency
    gap = (n - spec.sweep_samples) / 2
    tau = gap + spec.sweep_samples * (freqs - lo) / max(hi - lo, 1e-12)
    phase = 2 * np.pi * np.cumsum(tau) / n  # discrete integral of tau over bins (d omega = 2 pi / n per bin)
    spectrum = np.zeros(len(freqs), complex)
    spectrum[bins] = envelope_shape(freqs[bins], spec) * np.exp(-1j * phase[bins])
    return scale_to_limits(np.fft.irfft(spectrum, n), spec)


def multisine_period(spec: SignalSpec) -> np.ndarray:
    """One period of an odd random-phase multisine over the band with the same envelope shaping."""
    n = spec.length_samples
    freqs = np.fft.rfftfreq(n, 1.0 / spec.rate_hz)
    bins = band_bins(spec)
    bins = bins[bins % 2 == 1]
    rng = np.random.default_rng(spec.seed)
    spectrum = np.zeros(len(freqs), complex)
    spectrum[bins] = envelope_shape(freqs[bins], spec) * np.exp(2j * np.pi * rng.random(len(bins)))
    return scale_to_limits(np.fft.irfft(spectrum, n), spec)


def scale_to_limits(x: np.ndarray, spec: SignalSpec) -> np.ndarray:
    """Scale to the peak amplitude, then down further if the periodic velocity / acceleration exceed the limits."""
    x = x - x.mean()
    x *= spec.amplitude_m / np.max(np.abs(x))
    dt = 1.0 / spec.rate_hz
    vel = np.max(np.abs(np.gradient(np.concatenate([x[-2:], x, x[:2]]), dt)))
    acc = np.max(np.abs(np.diff(np.concatenate([x[-1:], x, x[:1]]), 2))) / dt**2
    factor = min(1.0, spec.velocity_limit_m_per_s * spec.limit_margin / vel, spec.acceleration_limit_m_per_s2 * spec.limit_margin / acc)
    return x * factor


def test_period(spec: SignalSpec) -> np.ndarray:
    """One period of the configured kind ('tsp' or 'multisine')."""
    if spec.kind == "tsp":
        return tsp_period(spec)
    if spec.kind == "multisine":
        return multisine_period(spec)
    raise SignalError(f"identification.signal = {spec.kind!r}: expected 'tsp' or 'multisine'")


def smooth_ramp(start: float, end: float, samples: int) -> np.ndarray:
    """Raised-cosine move from start to end over `samples` samples (zero velocity at both ends)."""
    if samples <= 1:
        return np.full(max(samples, 0), end)
    s = 0.5 - 0.5 * np.cos(np.linspace(0.0, np.pi, samples))
    return start + (end - start) * s


@dataclass(frozen=True)
class IdentifyReference:
    """The stroke reference (N, 6) of an identify run and where its parts start (samples)."""

    stroke_m: np.ndarray
    period_samples: int
    lead_in_samples: int  # index of the first sample of the first period
    periods: int
    cylinders: tuple[int, ...]


def identify_reference(spec: SignalSpec, start_stroke_m: np.ndarray, mid_stroke_m: float, cylinders: tuple[int, ...],
                       periods: int, lead_in_s: float, ramp_speed_m_per_s: float, tail_s: float = 1.0) -> IdentifyReference:
    """Ramp every cylinder to mid-stroke, hold, play `periods` periods on the selected cylinders, hold again."""
    start = np.asarray(start_stroke_m, float)
    distance = float(np.max(np.abs(start - mid_stroke_m)))
    # raised cosine peaks at pi/2 times the mean speed
    ramp_n = max(2, int(np.ceil(np.pi / 2 * distance / ramp_speed_m_per_s * spec.rate_hz)))
    hold_n = int(round(lead_in_s * spec.rate_hz))
    tail_n = int(round(tail_s * spec.rate_hz))
    one = test_period(spec)
    # a faded-in cyclic prefix (the period's tail) leads into the first period, so every period is an exact repeat
    prefix_n = min(len(one) // 8, int(spec.rate_hz))
    prefix = one[len(one) - prefix_n:] * (0.5 - 0.5 * np.cos(np.linspace(0, np.pi, prefix_n)))
    signal = np.concatenate([prefix] + [one] * periods)
    total = ramp_n + hold_n + len(signal) + tail_n
    out = np.empty((total, len(start)))
    for col in range(len(start)):
        ramp = smooth_ramp(start[col], mid_stroke_m, ramp_n)
        body = np.full(total - ramp_n, mid_stroke_m)
        if col + 1 in cylinders:
            body[hold_n:hold_n + len(signal)] += signal
        out[:, col] = np.concatenate([ramp, body])
    return IdentifyReference(out, spec.length_samples, ramp_n + hold_n + prefix_n, periods, tuple(cylinders))
