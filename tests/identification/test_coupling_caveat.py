"""What identify --from-log says about per-leg estimates once it knows how the legs are coupled
(identification/coupling_caveat.py): nothing on independent legs, a warning on a platform, a note when the run
cannot tell."""
from types import SimpleNamespace as Estimate

import math

from identification.coupling_caveat import caveat, unusable_cylinders


def direction(wn, zeta, wn_std, zeta_std):
    return Estimate(wn=wn, zeta=zeta, wn_std=wn_std, zeta_std=zeta_std)


GOOD = direction(15.4, 0.7, 0.02, 0.003)
ESTIMATES = [Estimate(cylinder=1, expansion=GOOD, retraction=GOOD, fit_rms_m=2.4e-3),
             Estimate(cylinder=2, expansion=GOOD, retraction=direction(4.9e8, 3.7e7, math.inf, math.inf), fit_rms_m=2.8e-3),
             Estimate(cylinder=3, expansion=direction(14.7, 2.1, 11.6, 1.8), retraction=GOOD, fit_rms_m=3.7e-3)]
PLATFORM = {"scale": 1.47, "source": "inferred", "note": "...",
            "matrix": {"rho": [[0.0, 0.79], [-0.3, 0.0]], "heave_factor": [0.23, 0.45]}}


def test_unbounded_or_wide_estimates_are_unusable():
    assert unusable_cylinders(ESTIMATES) == [2, 3]
    assert unusable_cylinders(ESTIMATES[:1]) == []


def test_a_platform_is_a_warning_naming_the_spread_and_the_unusable_cylinders():
    text = caveat(ESTIMATES, PLATFORM)
    assert "coupled through a platform" in text and "rho up to 0.79, heave factors 0.23-0.45" in text
    assert "fit RMS 2.40-3.70 mm" in text and "cylinder(s) 2, 3: no usable estimate" in text


def test_independent_legs_need_no_caveat_and_legs_moving_alike_get_a_note():
    assert caveat(ESTIMATES, {"scale": 0.0, "source": "inferred", "note": "independent legs"}) == ""
    assert caveat(ESTIMATES, None) == ""
    assert "cannot show whether a platform couples them" in caveat(ESTIMATES, {"scale": 1.0, "source": "assumed"})


def test_legs_moving_alike_put_an_inferred_timing_in_doubt_when_the_other_whole_tick_fits_better():
    """A heave run of the coupled stand-in (convention 1, default platform) inferred 0 ticks with 7.4 ms excess while
    1 tick fitted 2x better as a whole tick (measured 2026-12-24)."""
    alike = {"scale": 1.0, "source": "assumed"}
    between = {"command_delay_ticks": 0, "source": "inferred", "fit_rms_m_by_delay": {"0": 196e-6, "1": 98e-6},
               "excess_delay_s": 0.0074}
    assert "nor can it be sure of the timing" in caveat(ESTIMATES, alike, between)
    assert "--command-delay-ticks" in caveat(ESTIMATES, alike, between)
    agreeing = {**between, "fit_rms_m_by_delay": {"0": 50e-6, "1": 98e-6}, "excess_delay_s": 0.0}
    assert "timing" not in caveat(ESTIMATES, alike, agreeing)
    assert "timing" not in caveat(ESTIMATES, alike, {**between, "source": "stated"})
