"""Where the periodic test signal sits: found from the reference itself, or as the log states it."""
import numpy as np
import pytest

from identification.layout import LayoutError, find_layout
from identification.signals import SignalSpec, identify_reference, smooth_ramp

SPEC = SignalSpec(length_samples=1024, sweep_samples=768)


def reference(periods=3, approach=300, hold_s=1.5):
    body = identify_reference(SPEC, np.full(6, 0.15), 0.15, (1,), periods, hold_s, 0.05).stroke_m[:, 0]
    return np.concatenate([smooth_ramp(0.02, 0.15, approach), body]), approach + int(hold_s * SPEC.rate_hz) + 2 + 100


@pytest.mark.parametrize("periods", [2, 3])
def test_period_and_start_found_from_the_reference(periods):
    ref, start = reference(periods)
    lay = find_layout(ref)
    assert lay.detected and lay.period == SPEC.length_samples and lay.periods == periods
    assert abs(lay.start - start) <= 2
    w = lay.window
    assert np.allclose(ref[w], ref[w.start - lay.period:w.stop - lay.period], atol=1e-12)


def test_stated_values_win():
    ref, start = reference(2)
    lay = find_layout(ref, period=1024, lead_in=start)
    assert not lay.detected and lay.start == start and lay.periods == 2


def test_a_reference_without_a_test_signal_is_a_user_error():
    with pytest.raises(LayoutError):
        find_layout(np.full(3000, 0.15))
    rng = np.random.default_rng(0)
    with pytest.raises(LayoutError, match="no repeating"):
        find_layout(0.15 + 0.01 * np.cumsum(rng.standard_normal(3000)) / 50)
