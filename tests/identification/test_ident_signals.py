"""Test signal: band, limits, periodicity and the identify-run reference layout."""
import numpy as np
import pytest

from identification.signals import SignalError, SignalSpec, identify_reference, multisine_period, tsp_period

SPEC = SignalSpec(length_samples=2048, sweep_samples=1536)


@pytest.mark.parametrize("make", [tsp_period, multisine_period])
def test_energy_only_inside_the_band(make):
    x = make(SPEC)
    spectrum = np.abs(np.fft.rfft(x))
    freqs = np.fft.rfftfreq(len(x), 1 / SPEC.rate_hz)
    outside = (freqs < SPEC.band_hz[0]) | (freqs > SPEC.band_hz[1])
    assert spectrum[outside].max() < 1e-9 * spectrum.max()
    inside = ~outside & (freqs > 0)
    if make is tsp_period:  # every bin of the band carries energy
        assert spectrum[inside].min() > 1e-3 * spectrum.max()


@pytest.mark.parametrize("make", [tsp_period, multisine_period])
def test_respects_amplitude_velocity_and_acceleration_limits(make):
    x = make(SPEC)
    dt = 1 / SPEC.rate_hz
    assert np.max(np.abs(x)) <= SPEC.amplitude_m + 1e-12
    assert abs(x.mean()) < 1e-12
    assert np.max(np.abs(np.diff(x))) / dt <= SPEC.velocity_limit_m_per_s
    assert np.max(np.abs(np.diff(x, 2))) / dt**2 <= SPEC.acceleration_limit_m_per_s2


def test_tsp_is_a_sweep_low_to_high():
    x = tsp_period(SPEC)
    crossings = np.flatnonzero(np.diff(np.sign(x)) != 0)
    gaps = np.diff(crossings)
    # half-periods shrink as the instantaneous frequency rises
    assert np.median(gaps[: len(gaps) // 4]) > 2 * np.median(gaps[-len(gaps) // 4:])


def test_reference_holds_then_repeats_exactly_on_selected_cylinders():
    mid = 0.15
    ref = identify_reference(SPEC, np.full(6, mid), mid, (1, 3), periods=3, lead_in_s=1.0, ramp_speed_m_per_s=0.05)
    s, n = ref.lead_in_samples, ref.period_samples
    col = ref.stroke_m[:, 0]
    prefix = 100  # faded-in cyclic prefix before the first period
    assert np.allclose(ref.stroke_m[:s - prefix, :], mid)
    assert np.array_equal(col[s:s + n], col[s + n:s + 2 * n])
    assert np.array_equal(col[s + n:s + 2 * n], col[s + 2 * n:s + 3 * n])
    assert np.max(np.abs(np.diff(col))) * SPEC.rate_hz < SPEC.velocity_limit_m_per_s
    assert np.allclose(ref.stroke_m[:, 1], mid) and np.allclose(ref.stroke_m[:, 3:], mid)
    assert np.array_equal(ref.stroke_m[:, 0], ref.stroke_m[:, 2])


def test_band_with_too_few_bins_is_a_user_error():
    with pytest.raises(SignalError, match="band_hz"):
        tsp_period(SignalSpec(length_samples=256, sweep_samples=192, band_hz=(1.0, 2.0)))
