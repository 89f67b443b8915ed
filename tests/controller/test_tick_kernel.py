"""The tick's compiled kernels: the same bits as the forms they replaced."""
import numpy as np
import pytest

from rig.calibration import Calibration
from rig.config import parse_config


def bits(a) -> np.ndarray:
    return np.asarray(a, dtype=float).view(np.uint64)  # NaN payloads and -0.0 included


@pytest.mark.parametrize("n", [1, 6, 8])
def test_volts_to_counts_into_matches_volts_to_counts(n):
    cal = Calibration(parse_config("").cylinders)
    halfway = cal.v_at_zero + (np.arange(-3, cal.dac_full_scale + 4) + 0.5) * cal.v_per_count  # ties go to even
    special = np.array([0.0, -0.0, 1e-300, -1e-300, np.inf, -np.inf, np.nan, 1e300, -1e300])
    volts = np.concatenate([np.linspace(-12, 12, 20011), halfway, np.nextafter(halfway, np.inf), special])
    volts = np.concatenate([volts, np.zeros(-len(volts) % n)])
    for chunk in volts.reshape(-1, n):
        out = np.full(n, 7.0)
        with np.errstate(invalid="ignore"):
            cal.volts_to_counts_into(chunk, out)
            expected = cal.volts_to_counts(chunk).astype(float)
        assert np.array_equal(bits(out), bits(expected)), chunk
