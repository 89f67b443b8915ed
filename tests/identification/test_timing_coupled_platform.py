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
    doc = json.loads((tmp_path / "out" / "identification.json").read_text(), parse_constant=refuse)  # strict JSON
    timing = doc["timing"]
    assert timing["command_delay_ticks"] == convention and timing["source"] == "inferred"
    rms = timing["fit_rms_m_by_delay"]
    assert rms[str(convention)] < 0.95 * rms[str(1 - convention)]
    assert rms[str(convention)] < 5e-6  # a one-tick error: micrometres, not the windows' tenths of a millimetre
    err = capsys.readouterr().err
    assert "one-tick prediction error" in err
    # the per-leg fits carry the platform's pull: the coupling found is written beside them and said loudly
    coupling = doc["coupling"]
    assert coupling["source"] == "inferred" and coupling["scale"] > 0 and len(coupling["matrix"]["rho"]) == 6
    assert "not the legs' own dynamics" in coupling["estimates_note"] and "WARNING: the legs are coupled" in err
    assert "coupled through a platform" in (tmp_path / "out" / "report.html").read_text()


def refuse(constant):
    raise AssertionError(f"identification.json holds {constant}, which strict JSON readers refuse")
