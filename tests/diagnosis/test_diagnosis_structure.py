"""diagnose infers the command timing and the leg coupling from bare CSVs of a rig stand-in written apart
from the project (issue 15): independent legs, the command in the same sample, friction on one leg."""
import json
import sys
from pathlib import Path

import numpy as np

from controller.cli import main

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "standin"))
import foreign_rig as fr  # noqa: E402


def test_independent_legs_same_sample_timing_inferred_and_the_leg_found(tmp_path, capsys):
    rig = fr.StandIn(convention=0, coupled=False, seed=21, effects=fr.Effects(coulomb_n=np.array([0, 250.0, 0, 0, 0, 0])))
    logs = {"ident": fr.periodic_test_signal(periods=10), "real": fr.motion_run(60, seed=5), "hold": fr.motion_run(60, seed=6)}
    for name, reference in logs.items():
        fr.write_csv(tmp_path / f"{name}.csv", rig.run(reference))
    assert main(["diagnose", "--ident", str(tmp_path / "ident.csv"), "--real", str(tmp_path / "real.csv"),
                 "--holdout", str(tmp_path / "hold.csv"), "--out", str(tmp_path / "out")]) == 0
    doc = json.loads((tmp_path / "out" / "diagnosis.json").read_text())
    assert doc["timing"]["command_delay_ticks"] == 0 and doc["timing"]["source"] == "inferred"
    assert doc["coupling"]["source"] == "inferred" and doc["coupling"]["scale"] == 0.0 and doc["coupling"]["payload_kg"] is None
    assert doc["location"]["cylinders"] == [2] and doc["shrink_pct"] >= 50
    err = capsys.readouterr().err
    assert "inferred Kp = 25" in err and "independent legs" in err
