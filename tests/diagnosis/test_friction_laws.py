"""diagnose names friction whatever law the rig's friction follows, and a dead-band stays a dead-band: bare CSVs of
the stand-in written apart from the project (tests/standin/foreign_rig.py), independent legs, nothing stated."""
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from controller.cli import main

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "standin"))
import foreign_rig as fr  # noqa: E402

# (law, convention, seed): Coulomb + viscous with true stiction, Stribeck with stiction (breakaway up to 2.5x Coulomb),
# LuGre bristles, an arctan-regularised law with an exponential Stribeck curve (up to 3x), and the original smooth law
CASES = [("coulomb_viscous", 0, 41), ("karnopp", 1, 42), ("lugre", 1, 43), ("atan_exp", 0, 44), ("tanh_stribeck", 1, 45)]


def diagnosed(tmp_path: Path, effects: fr.Effects, convention: int, seed: int) -> dict:
    rig = fr.StandIn(convention=convention, coupled=False, seed=seed, effects=effects)
    refs = {"ident": fr.periodic_test_signal(periods=10, seed=seed), "real": fr.motion_run(60, seed=seed + 1),
            "hold": fr.motion_run(60, seed=seed + 2)}
    for name, reference in refs.items():
        fr.write_csv(tmp_path / f"{name}.csv", rig.run(reference))
    assert main(["diagnose", "--ident", str(tmp_path / "ident.csv"), "--real", str(tmp_path / "real.csv"),
                 "--holdout", str(tmp_path / "hold.csv"), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    return json.loads((tmp_path / "out" / "diagnosis.json").read_text())


@pytest.mark.parametrize("law, convention, seed", CASES)
def test_friction_of_any_law_is_named_friction_on_its_legs(tmp_path, law, convention, seed):
    effects, legs = fr.hidden_effect("friction", np.random.default_rng(seed), friction=law)
    doc = diagnosed(tmp_path, effects, convention, seed)
    assert (doc["effect"], sorted(doc["location"]["cylinders"])) == ("friction", legs)
    assert doc["shrink_pct"] >= 70
    # the laws' parameters do not map one to one (a high breakaway trades with Fc on slow runs, an arctan zero crossing
    # reaches its level only well above v_c), but the fitted Coulomb level is the rig's, not a tenth of it
    fitted = np.array(doc["ranking"][0]["params"]["coulomb_m_per_s2"])
    hidden = np.array([effects.coulomb_n[leg - 1] / fr.TABLE3[leg - 1][0][2] for leg in legs])  # Fc / moving mass
    assert np.all((fitted > 0.5 * hidden) & (fitted < 2.0 * hidden))


def test_a_dead_band_on_the_stand_in_stays_a_dead_band(tmp_path):
    effects, legs = fr.hidden_effect("deadband", np.random.default_rng(46))
    doc = diagnosed(tmp_path, effects, 1, 46)
    assert (doc["effect"], sorted(doc["location"]["cylinders"])) == ("deadband", legs)
    assert doc["ranking"][0]["effect"] == "deadband" and doc["shrink_pct"] >= 70
