"""Signal compression (paper section 2.1, Fig. 2): FFT, inverse phase-shift filter, IFFT, rectangular window.

The inverse filter is the recorded reference's own spectrum over one steady period: H = Y / R on
the bins where the reference carries energy (others set to zero), so a log from any tool with any
excitation in the band compresses correctly. For a periodic input in steady state this circular
deconvolution returns exactly one period of the sampled system's pulse response.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PulseResponse:
    """Compressed response: the windowed pulse response and the frequency response behind it."""

    h: np.ndarray  # pulse response per sample, windowed (length = period)
    freqs_hz: np.ndarray  # rfft bins
    response: np.ndarray  # Y/R on excited bins (complex), 0 elsewhere
    excited: np.ndarray  # bool mask of the excited bins
    rate_hz: float
    window_samples: int

    @property
    def t(self) -> np.ndarray:
        return np.arange(len(self.h)) / self.rate_hz

    def windowed_response(self) -> np.ndarray:
        """Frequency response of the windowed pulse response on the rfft bins."""
        return np.fft.rfft(self.h)


def excited_bins(ref_spectrum: np.ndarray, rel_threshold: float = 1e-3) -> np.ndarray:
    """Bins whose reference amplitude is above rel_threshold of the largest (DC excluded)."""
    mag = np.abs(ref_spectrum)
    mask = mag > rel_threshold * mag[1:].max()
    mask[0] = False
    return mask


def compress(output: np.ndarray, ref: np.ndarray, rate_hz: float, window_s: float = 7.0) -> PulseResponse:
    """Pulse response from one steady period of output and reference, cut by a rectangular window [0, window_s)."""
    output = np.asarray(output, float)
    ref = np.asarray(ref, float)
    ref_spec = np.fft.rfft(ref - ref.mean())
    out_spec = np.fft.rfft(output)
    excited = excited_bins(ref_spec)
    response = np.zeros(len(ref_spec), complex)
    response[excited] = out_spec[excited] / ref_spec[excited]
    h = np.fft.irfft(response, len(ref))
    keep = min(len(h), max(1, int(round(window_s * rate_hz))))
    h[keep:] = 0.0
    freqs = np.fft.rfftfreq(len(ref), 1.0 / rate_hz)
    return PulseResponse(h, freqs, response, excited, rate_hz, keep)
