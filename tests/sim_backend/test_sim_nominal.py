"""The nominal model: exact per-direction second order, its constructors, and the Table 3 fit on known truth."""
import json
from pathlib import Path

import numpy as np
import pytest

from identification.table3 import identify_table3
from rig import cylinder
from rig.config import RigConfig
from rig.cylinder import simulate_p_loop, table3_wn_zeta as table3_targets
from sim_backend.nominal_plant import NominalModelError, NominalPlant, simulate_nominal

PAPER_TABLES = Path("/work/shared/paper/tables.json")


@pytest.mark.parametrize("sign, zeta", [(+1, 0.6), (-1, 0.8)])
def test_delay_free_p_loop_has_exactly_the_given_wn_and_zeta(sign, zeta):
    wn = {+1: 15.4, -1: 13.2}[sign]
    dt = 1e-4
    t = np.arange(30000) * dt
    ref = np.full(t.size, 0.01 * sign)
    x = simulate_p_loop(ref, [15.4, 0.6, 13.2, 0.8, 0.0, 0.0], 25.0, dt, 0, [0.0])[0]
    wd = wn * np.sqrt(1 - zeta**2)
    exact = 0.01 * sign * (1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / np.sqrt(1 - zeta**2) * np.sin(wd * t)))
    # until the first overshoot peak the direction never changes; the ZOH at 1e-4 s costs half a step
    first_peak = int(np.pi / wd / dt)
    np.testing.assert_allclose(x[1:first_peak], exact[: first_peak - 1], atol=2e-5)


def test_simulate_nominal_matches_fine_euler_with_direction_switching():
    rng = np.random.default_rng(0)
    dt = 0.01
    u = np.repeat(rng.normal(0, 1.0, 60), 1)
    x = simulate_nominal(15.0, 0.6, 12.0, 0.7, 25.0, u, dt, x0=0.1)
    a = {1: 15.0**2 / 25, -1: 12.0**2 / 25}
    b = {1: 2 * 0.6 * 15.0, -1: 2 * 0.7 * 12.0}
    h, pos, vel, ref = dt / 2000, 0.1, 0.0, [0.1]
    for uk in u[:-1]:
        for _ in range(2000):
            d = 1 if vel > 0 else -1 if vel < 0 else (1 if uk > 0 else -1)
            vel += h * (a[d] * uk - b[d] * vel)
            pos += h * vel
        ref.append(pos)
    np.testing.assert_allclose(x, ref, atol=1e-5)  # Euler at 5 us; a wrong direction rule costs mm
    assert np.ptp(x) > 0.01


def test_from_identification_file_and_dict(tmp_path):
    cfg = RigConfig()
    result = {"kp_v_per_m": 20.0, "cylinders": [{"cylinder": 3, "expansion": {"wn": 16.0, "zeta": 0.65, "fit_rms_m": 1e-4},
                                                "retraction": {"wn": 12.5, "zeta": 0.9}}]}
    path = tmp_path / "identification.json"
    path.write_text(json.dumps(result))
    for source in (path, result):
        plant = NominalPlant.from_identification(source, cfg)
        assert plant.kp == 20.0
        assert plant.params["wn_e"][2] == 16.0 and plant.params["zeta_r"][2] == 0.9
        assert plant.params["wn_e"][0] == cfg.sim.nominal.expansion_wn_rad_s[0]  # not listed: config value
        assert plant.a_e[2] == pytest.approx(16.0**2 / 20.0) and plant.b_r[2] == pytest.approx(2 * 0.9 * 12.5)
    bad = tmp_path / "bad.json"
    bad.write_text('{"cylinders": [{"cylinder": 2, "expansion": {"wn": -3, "zeta": 0.7}}]}')
    with pytest.raises(NominalModelError, match=r"bad.json: cylinders\[0\].expansion.wn"):
        NominalPlant.from_identification(bad, cfg)
    with pytest.raises(NominalModelError, match="cannot read"):
        NominalPlant.from_identification(tmp_path / "missing.json", cfg)


def test_table3_fit_recovers_a_known_nominal_plant():
    """The fit used by the calibration test returns the truth when the plant is the nominal model itself."""
    cfg = RigConfig()
    rows = identify_table3(cfg, lambda: NominalPlant.from_config(cfg), cylinders=[0, 4])
    for row in rows:
        target = table3_targets()[row["cylinder"] - 1]
        for d in ("expansion", "retraction"):
            assert row[d]["wn"] == pytest.approx(target[d]["wn"], abs=0.08)
            assert row[d]["zeta"] == pytest.approx(target[d]["zeta"], abs=0.01)


def test_nominal_plant_interface():
    plant = NominalPlant.from_config(RigConfig())
    assert plant.t_s == 0.0 and plant.true_stroke_m().tolist() == [0.15] * 6
    plant.set_dac_counts(plant.cal.volts_to_counts(np.array([1, -1, 0, 0, 0, 0.0])))
    plant.advance(0.05)
    s = plant.true_stroke_m()
    assert s[0] > 0.15 > s[1] and s[2] == 0.15 and plant.t_s == pytest.approx(0.05)
    plant.set_valve_volts(np.full(6, 10.0))
    plant.advance(2.0)
    assert np.all(plant.true_stroke_m() == plant.stroke_m) and np.all(plant.dio_in() & 2)
    plant.reset()
    assert plant.true_stroke_m().tolist() == [0.15] * 6


def test_table3_is_the_papers_and_the_configs_default():
    """rig.cylinder.TABLE3 against the transcribed paper tables (when present) and the [sim.nominal] defaults."""
    nom = RigConfig().sim.nominal
    assert cylinder.table3_column("expansion", 0) == tuple(nom.expansion_wn_rad_s)
    assert cylinder.table3_column("retraction", 1) == tuple(nom.retraction_zeta)
    if not PAPER_TABLES.exists():
        pytest.skip("paper tables not on this machine")
    paper = json.loads(PAPER_TABLES.read_text())["table3_platform"]["cylinders"]
    for ours, theirs in zip(cylinder.TABLE3, paper):
        for row, d in zip(ours, cylinder.DIRECTIONS):
            assert row == tuple(theirs[d][k] for k in ("wn", "zeta", "M_TL", "C_TL"))


def test_eq21_and_coefficients_invert():
    mass, damping = cylinder.eq21(15.4, 0.7, 25.0, 878.8)
    assert cylinder.eq21_inverse(mass, damping, 25.0, 878.8) == pytest.approx((15.4, 0.7), rel=1e-12)
    a, b = cylinder.coefficients(13.2, 0.8, 25.0)
    assert cylinder.closed_loop(a, b, 25.0) == pytest.approx((13.2, 0.8), rel=1e-12)
    assert cylinder.coefficients_from_mass(mass, damping, 878.8) == pytest.approx(cylinder.coefficients(15.4, 0.7, 25.0), rel=1e-12)
