"""Calibration: every cylinder under the delayed P loop (Kp = 25 V/m, 100 Hz) behaves as in Table 3, per direction.

The fit models the one-tick command delay and the ZOH, so it returns the delay-free Eq. (19) closed loop.
"""
import pytest

from identification.table3 import identify_table3
from rig.config import RigConfig, config_from_dict, merge_tables
from rig.cylinder import table3_wn_zeta as table3_targets
from sim_backend.plant import Plant

WN_TOL = 0.25  # rad/s (Table 3 prints wn to 0.2 rad/s)
ZETA_TOL = 0.03


@pytest.fixture(scope="module")
def fitted():
    cfg = RigConfig()
    return identify_table3(cfg, lambda: Plant(cfg))


@pytest.mark.parametrize("cylinder", range(1, 7))
@pytest.mark.parametrize("direction", ["expansion", "retraction"])
def test_cylinder_matches_table3(fitted, cylinder, direction):
    row, target = fitted[cylinder - 1], table3_targets()[cylinder - 1]
    assert row["cylinder"] == cylinder
    assert abs(row[direction]["wn"] - target[direction]["wn"]) < WN_TOL, row
    assert abs(row[direction]["zeta"] - target[direction]["zeta"]) < ZETA_TOL, row
    assert row["rms_m"] < 1e-4  # the second-order model explains the 20 mm steps to 0.1 mm


def test_directions_differ_as_in_table3(fitted):
    for row in fitted:
        assert row["expansion"]["wn"] - row["retraction"]["wn"] > 1.5
        assert row["retraction"]["zeta"] - row["expansion"]["zeta"] > 0.05


def test_fit_notices_a_heavier_rod():
    cfg = RigConfig()
    heavy = [m * 1.3 for m in cfg.sim.hydraulics.rod_mass_kg]
    cfg = config_from_dict(merge_tables(cfg.model_dump(), {"sim": {"hydraulics": {"rod_mass_kg": heavy}}}))
    row = identify_table3(cfg, lambda: Plant(cfg))[0]
    assert table3_targets()[0]["expansion"]["wn"] - row["expansion"]["wn"] > 2 * WN_TOL
