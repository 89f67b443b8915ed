"""The rig stand-in itself: its timing conventions, its hold at rest, and its independent legs' Table 3 loop."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import foreign_rig as fr  # noqa: E402


def step_reference(seconds=3.0, leg=0, size_m=0.01):
    ref = np.full((int(seconds * fr.RATE_HZ), 6), fr.MID_M)
    ref[50:, leg] += size_m
    return ref


@pytest.mark.parametrize("coupled", [False, True])
def test_convention_one_is_convention_zero_one_tick_later(coupled):
    ref = step_reference()
    late = fr.StandIn(convention=1, coupled=coupled, noise_m=0.0).run(ref)
    delayed = fr.Effects(transport_delay_s=np.full(6, 1.0 / fr.RATE_HZ))
    same = fr.StandIn(convention=0, coupled=coupled, noise_m=0.0, effects=delayed).run(ref)
    now = fr.StandIn(convention=0, coupled=coupled, noise_m=0.0).run(ref)
    np.testing.assert_allclose(late["pos"], same["pos"], atol=1e-12)
    assert np.abs(late["pos"] - now["pos"]).max() > 1e-4  # the convention is visible in the data


@pytest.mark.parametrize("coupled", [False, True])
def test_a_rig_at_rest_stays_at_mid_stroke(coupled):
    out = fr.StandIn(coupled=coupled, noise_m=0.0).run(np.full((300, 6), fr.MID_M))
    assert np.abs(out["pos"] - fr.MID_M).max() < 1e-4 and np.abs(out["u"]).max() < 5e-3


def test_independent_legs_follow_the_table3_loop():
    """Small steps up under P control: the continuous second-order loop of Table 3 (convention 0, 0.5 ms Euler)."""
    out = fr.StandIn(convention=0, noise_m=0.0, adc_bits=24).run(step_reference(size_m=0.002))
    wn, zeta, _ = fr.TABLE3[0][0]
    t = np.arange(len(out["t"]) - 50) / fr.RATE_HZ
    wd = wn * np.sqrt(1 - zeta ** 2)
    expected = fr.MID_M + 0.002 * (1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta * wn / wd * np.sin(wd * t)))
    # the sampled P loop (zero-order hold of u) lags the continuous one a little
    assert np.abs(out["pos"][50:, 0] - expected).max() < 0.15 * 0.002
