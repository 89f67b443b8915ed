"""identify --from-log on a coupled platform unlike the stand-in's default (heavier, payload elsewhere, other
joints): the convention comes from the coupled regression's fit, right for both conventions, and
fit_rms_m_by_delay holds that fit's one-tick error."""
import json
import sys
from pathlib import Path

import pytest

from controller.cli import main

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "standin"))
import foreign_rig as fr  # noqa: E402

OTHER_PLATFORM = fr.Platform(base_radius_m=0.9, top_radius_m=0.55, height_m=1.1, top_mass_kg=110.0, payload_kg=320.0,
                             payload_offset_m=(-0.2, 0.1, 0.3), leg_mass_kg=30.0)


@pytest.mark.parametrize("convention", [0, 1])
def test_other_platform_timing_decided_by_the_coupled_fit(tmp_path, convention, capsys):
    rig = fr.StandIn(convention=convention, coupled=True, platform=OTHER_PLATFORM, seed=31 + convention)
    fr.write_csv(tmp_path / "rig.csv", rig.run(fr.periodic_test_signal(periods=10, seed=7)))
    assert main(["identify", "--from-log", str(tmp_path / "rig.csv"), "--out", str(tmp_path / "out")]) == 0
    timing = json.loads((tmp_path / "out" / "identification.json").read_text())["timing"]
    assert timing["command_delay_ticks"] == convention and timing["source"] == "inferred"
    rms = timing["fit_rms_m_by_delay"]
    assert rms[str(convention)] < 0.95 * rms[str(1 - convention)]
    assert rms[str(convention)] < 5e-6  # a one-tick error: micrometres, not the windows' tenths of a millimetre
    assert "one-tick prediction error" in capsys.readouterr().err
