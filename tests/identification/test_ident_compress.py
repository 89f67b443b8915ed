"""Compression of a known linear system returns its (band-limited) impulse response."""
import numpy as np
from scipy import signal

from identification.compress import compress
from identification.signals import SignalSpec, multisine_period, tsp_period

RATE = 100.0
# a known discrete system: ZOH second order (wn 15 rad/s, zeta 0.6) with one sample of delay
SYSTEM = signal.cont2discrete(([225.0], [1.0, 18.0, 225.0]), 1 / RATE, method="zoh")
NUM = np.concatenate([[0.0], np.ravel(SYSTEM[0])])
DEN = SYSTEM[1]


def band_limited_impulse_response(n, excited):
    w, response = signal.freqz(NUM, DEN, worN=2 * np.pi * np.fft.rfftfreq(n))
    return np.fft.irfft(np.where(excited, response, 0.0), n)


def steady_period(x):
    n = len(x)
    y = signal.lfilter(NUM, DEN, np.tile(x, 3))
    return y[2 * n:], x


def test_tsp_compression_is_the_impulse_response():
    spec = SignalSpec(length_samples=2048, sweep_samples=1536)
    out, ref = steady_period(tsp_period(spec))
    pulse = compress(out, ref + 0.15, RATE, window_s=10.0)
    expected = band_limited_impulse_response(len(ref), pulse.excited)[: pulse.window_samples]
    assert np.max(np.abs(pulse.h[: pulse.window_samples] - expected)) < 1e-9 * np.max(np.abs(expected))
    assert np.all(pulse.h[pulse.window_samples:] == 0)
    # the band (0.1-10 Hz) keeps the shape of the full impulse response
    full = signal.lfilter(NUM, DEN, np.eye(1, 200)[0])
    assert np.corrcoef(pulse.h[:200], full)[0, 1] > 0.98


def test_compression_uses_the_recorded_reference_not_the_design():
    """Any excitation in the band compresses to the same pulse response: a multisine of another length and scale."""
    spec = SignalSpec(length_samples=2048, sweep_samples=1536)
    a = compress(*steady_period(tsp_period(spec)), RATE, window_s=5.0)
    other = SignalSpec(length_samples=2048, amplitude_m=0.005, kind="multisine", seed=7)
    x = multisine_period(other)
    x = x + 0.3 * np.roll(x, 5)  # whatever the other tool did to its signal
    out, ref = steady_period(x)
    b = compress(out, ref, RATE, window_s=5.0)
    both = a.excited & b.excited
    assert np.allclose(a.response[both], b.response[both], rtol=1e-9, atol=1e-12)
