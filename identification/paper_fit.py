"""The paper's estimation of (wn, zeta) from a pulse response: Bode comparison, then cross-correlation maximisation.

Section 2.2: the Bode plot of the second-order model Eq. (20) is compared with the one obtained from
the pulse response (here a grid search on log-magnitude and phase with a free gain, since the
pre-processed parts carry only part of the response's energy), then wn and zeta are renewed until
the normalised cross-correlation between the model's pulse response and the measured one is
largest. The model's pulse response passes the same band mask and rectangular window as the
measurement, so both are compared like for like. Like the paper, this ignores the loop's sampling
and one-tick command delay.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from identification.compress import PulseResponse

WN_GRID = np.arange(4.0, 40.01, 0.5)
ZETA_GRID = np.arange(0.2, 1.501, 0.05)
BODE_MAX_HZ = 6.0
BODE_POINTS = 60


@dataclass(frozen=True)
class PaperFit:
    """(wn, zeta) from the Bode comparison and after the cross-correlation maximisation."""

    wn: float
    zeta: float
    wn_bode: float
    zeta_bode: float
    correlation: float
    gain: float  # model gain that best matches the measured magnitude (1 for the whole response)


def second_order(freqs_hz: np.ndarray, wn, zeta) -> np.ndarray:
    """Eq. (20) at s = j 2 pi f; broadcasts wn, zeta against the trailing frequency axis."""
    s = 2j * np.pi * np.asarray(freqs_hz)
    wn = np.asarray(wn, float)[..., None]
    zeta = np.asarray(zeta, float)[..., None]
    return wn**2 / (s**2 + 2 * zeta * wn * s + wn**2)


def model_pulse(pulse: PulseResponse, wn: float, zeta: float) -> np.ndarray:
    """The model's pulse response through the measurement's band mask and rectangular window."""
    g = np.where(pulse.excited, second_order(pulse.freqs_hz, wn, zeta), 0.0)
    h = np.fft.irfft(g, len(pulse.h))
    h[pulse.window_samples:] = 0.0
    return h


def bode_fit(pulse: PulseResponse) -> tuple[float, float, float]:
    """Grid search of (wn, zeta, gain) minimising log-magnitude and phase misfit on the excited bins below BODE_MAX_HZ."""
    measured = pulse.windowed_response()
    use = np.flatnonzero(pulse.excited & (pulse.freqs_hz <= BODE_MAX_HZ) & (np.abs(measured) > 0))
    # about BODE_POINTS log-spaced bins: a Bode plot weighs each decade alike
    picks = np.unique(np.searchsorted(pulse.freqs_hz[use], np.geomspace(pulse.freqs_hz[use[0]], pulse.freqs_hz[use[-1]], BODE_POINTS)))
    use = use[np.clip(picks, 0, len(use) - 1)]
    f = pulse.freqs_hz[use]
    meas = measured[use]
    wn, zeta = np.meshgrid(WN_GRID, ZETA_GRID, indexing="ij")
    model = second_order(f, wn, zeta)  # (nw, nz, nf)
    log_ratio = np.log(np.abs(meas)) - np.log(np.abs(model))
    log_gain = log_ratio.mean(axis=-1, keepdims=True)
    phase_err = np.angle(meas * np.conj(model))
    cost = np.mean((log_ratio - log_gain) ** 2 + phase_err**2, axis=-1)
    i, j = np.unravel_index(np.argmin(cost), cost.shape)
    return float(WN_GRID[i]), float(ZETA_GRID[j]), float(np.exp(log_gain[i, j, 0]))


def correlation(pulse: PulseResponse, wn: float, zeta: float) -> float:
    """Normalised zero-lag cross-correlation of measured and model pulse responses."""
    g = model_pulse(pulse, wn, zeta)
    denom = np.linalg.norm(g) * np.linalg.norm(pulse.h)
    return float(np.dot(g, pulse.h) / denom) if denom > 0 else 0.0


def paper_fit(pulse: PulseResponse) -> PaperFit:
    """Bode comparison, then Nelder-Mead on (wn, zeta) for the largest cross-correlation."""
    wn0, zeta0, gain = bode_fit(pulse)

    def negative_correlation(x):
        wn, zeta = x
        if wn <= 0.5 or zeta <= 0.02:
            return 1.0
        return -correlation(pulse, wn, zeta)

    best = minimize(negative_correlation, [wn0, zeta0], method="Nelder-Mead",
                    options={"xatol": 1e-3, "fatol": 1e-9, "initial_simplex": [[wn0, zeta0], [wn0 * 1.05, zeta0], [wn0, zeta0 * 1.1]]})
    wn, zeta = (float(v) for v in best.x)
    return PaperFit(wn, zeta, wn0, zeta0, -float(best.fun), gain)
