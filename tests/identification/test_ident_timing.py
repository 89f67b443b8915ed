"""identify --from-log infers the command timing from the data (issue 15): bare CSVs of a rig stand-in
written apart from the project, a log that states the wrong timing, a delay beyond the convention, and
the project's own committed log (where the data must agree with what it states)."""
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from controller.cli import main

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "standin"))
import foreign_rig as fr  # noqa: E402

COMMITTED_IDENT = Path(__file__).resolve().parents[1] / "logs" / "identify-tsp.arrows"


def standin_csv(path: Path, convention: int, extra_delay_s: float = 0.0, header: str = "") -> None:
    rig = fr.StandIn(convention=convention, seed=11, effects=fr.Effects(transport_delay_s=np.full(6, extra_delay_s)))
    fr.write_csv(path, rig.run(fr.periodic_test_signal()))
    if header:
        path.write_text(header + path.read_text())


def identify(csv: Path, out: Path, *extra) -> dict:
    assert main(["identify", "--from-log", str(csv), "--out", str(out), *extra]) == 0
    return json.loads((out / "identification.json").read_text())


@pytest.mark.parametrize("convention", [0, 1])
def test_bare_csv_timing_inferred_and_estimates_within_goal(tmp_path, convention, capsys):
    standin_csv(tmp_path / "rig.csv", convention)
    doc = identify(tmp_path / "rig.csv", tmp_path / "out")
    timing = doc["timing"]
    assert timing["command_delay_ticks"] == convention and timing["source"] == "inferred"
    assert set(timing) == {"command_delay_ticks", "source", "fit_rms_m_by_delay", "excess_delay_s"}
    assert set(timing["fit_rms_m_by_delay"]) == {"0", "1"} and timing["excess_delay_s"] == 0.0
    assert timing["fit_rms_m_by_delay"][str(1 - convention)] > 3 * timing["fit_rms_m_by_delay"][str(convention)]
    assert doc["command_delay_ticks"] == convention and doc["kp_v_per_m"] == pytest.approx(fr.KP, rel=1e-3)
    for entry in doc["cylinders"]:
        for d, (wn, zeta, _) in zip(("expansion", "retraction"), fr.TABLE3[entry["cylinder"] - 1]):
            assert entry[d]["wn"] == pytest.approx(wn, rel=0.005)
            assert entry[d]["zeta"] == pytest.approx(zeta, rel=0.01)
    assert doc["coupling"]["scale"] == 0.0 and doc["coupling"]["source"] == "inferred"  # a test stand of single legs
    assert doc["coupling"]["estimates_note"] == ""
    err = capsys.readouterr().err
    assert "inferred" in err and "WARNING" not in err


def test_stated_timing_contradicted_by_the_data_is_said_loudly_and_the_data_win(tmp_path, capsys):
    """Two cylinders of the six: the timing is decided as for all of them (the median leg's fits), in less time."""
    standin_csv(tmp_path / "rig.csv", 0, header="# command_delay_ticks: 1\n")
    doc = identify(tmp_path / "rig.csv", tmp_path / "out", "--cylinders", "1,4")
    assert doc["timing"]["source"] == "stated, contradicted by the data" and doc["timing"]["command_delay_ticks"] == 0
    assert "WARNING" in capsys.readouterr().err
    insisted = identify(tmp_path / "rig.csv", tmp_path / "insisted", "--command-delay-ticks", "1", "--cylinders", "1,4")
    assert insisted["timing"]["command_delay_ticks"] == 1 and insisted["timing"]["source"] == "stated, contradicted by the data"
    assert "kept as you insisted" in capsys.readouterr().err


def test_a_delay_beyond_the_convention_is_reported_as_excess(tmp_path):
    standin_csv(tmp_path / "rig.csv", 1, extra_delay_s=0.006)
    timing = identify(tmp_path / "rig.csv", tmp_path / "out", "--cylinders", "2,5")["timing"]
    assert timing["command_delay_ticks"] == 1 and timing["excess_delay_s"] == pytest.approx(0.006, abs=0.0015)


def test_the_projects_own_log_agrees_with_what_it_states(tmp_path):
    """The full sim's oil and spool lag read as extra delay to the second-order model: reported, not timing."""
    timing = identify(COMMITTED_IDENT, tmp_path / "out")["timing"]
    assert timing["command_delay_ticks"] == 1 and timing["source"] == "stated"
    assert timing["fit_rms_m_by_delay"]["1"] < timing["fit_rms_m_by_delay"]["0"]


def test_command_delay_ticks_option_is_checked(tmp_path, capsys):
    with pytest.raises(SystemExit) as stopped:  # argparse's usage error
        main(["identify", "--from-log", str(COMMITTED_IDENT), "--out", str(tmp_path / "o"), "--command-delay-ticks", "x"])
    assert stopped.value.code == 2
    assert "--command-delay-ticks" in capsys.readouterr().err


@pytest.mark.parametrize("convention", [0])
def test_coupled_platform_timed_by_the_coupled_model(tmp_path, convention, capsys):
    """A rigid platform of its own layout: the uncoupled fits see the pull as a lag (best at 2 ticks on convention
    0), so the coupled refit decides, and stderr says why. (Convention 1 on a coupled platform:
    test_timing_coupled_platform.py, on a heavier one of other joints, and bench/identification.py.)"""
    rig = fr.StandIn(convention=convention, coupled=True, seed=13)
    fr.write_csv(tmp_path / "rig.csv", rig.run(fr.periodic_test_signal(periods=12, seed=13)))
    doc = identify(tmp_path / "rig.csv", tmp_path / "out")
    assert doc["timing"]["command_delay_ticks"] == convention and doc["timing"]["source"] == "inferred"
    rms = doc["timing"]["fit_rms_m_by_delay"]
    assert rms[str(convention)] < rms[str(1 - convention)]
    assert "coupled through a platform" in capsys.readouterr().err


def test_a_near_tie_of_the_two_conventions_is_said_to_be_one():
    from identification.timing import Timing

    tie = Timing(0, "inferred", {"0": 1.115e-6, "1": 1.118e-6}, 0.0)  # a coupled platform's ident record, measured
    clear = Timing(1, "inferred", {"0": 235e-6, "1": 30.2e-6}, 0.0)
    assert tie.barely_apart and "hardly tell" in tie.describe() and "--command-delay-ticks" in tie.describe()
    assert not clear.barely_apart and "hardly tell" not in clear.describe()
    assert "hardly tell" not in Timing(1, "stated", {"0": 1.115e-6, "1": 1.118e-6}, 0.0, stated=1).describe()
    # the line names what its figures are: the coupled model's one-tick error where that decided, else the nominal fits
    coupled = Timing(0, "inferred", {"0": 1.1e-6, "1": 1.4e-6}, 0.0, near_tie_ratio=1.05)
    assert "one-tick error d = 0: 1.1 um" in coupled.describe() and "nominal fit RMS" in clear.describe()


@pytest.mark.parametrize("true_delay", [0.0, 0.37, 1.0, 1.62, 2.9])
def test_the_fractional_delay_search_finds_the_minimum_of_a_floor_plus_delay_error(true_delay):
    """RMS = sqrt(floor^2 + k (d - d*)^2), V-shaped away from d*: the search lands within 0.02 tick of d*."""
    from identification.timing import PROBED_DELAYS, best_delay_ticks

    def fit_rms(d):
        return float(np.sqrt(1e-12 + 4e-9 * (d - true_delay) ** 2))

    found = best_delay_ticks(fit_rms, {d: fit_rms(d) for d in PROBED_DELAYS})
    assert found == pytest.approx(true_delay, abs=0.02)


def test_the_whole_tick_timing_fits_only_whole_ticks_and_the_full_search_reuses_them(monkeypatch):
    """A coupled platform's timing is decided from the whole-tick fits (the fractional search waits): TimingSearch
    fits each whole tick once, and the full search adds only fractions."""
    from identification.timing import PROBED_DELAYS, TimingSearch

    monkeypatch.setenv("PLATFORMD_DIAGNOSE_WORKERS", "1")  # the fits in line, so that this process sees each call

    tried = []

    def fit_rms(d):
        tried.append(d)
        return float(np.sqrt(1e-12 + 4e-9 * (d - 0.6) ** 2))

    search = TimingSearch(fit_rms, 0.01)
    quick = search.whole_ticks()
    assert sorted(tried) == list(PROBED_DELAYS) and quick.command_delay_ticks == 1  # 1 tick is the nearest whole one
    full = search.full()
    assert all(d not in PROBED_DELAYS for d in tried[len(PROBED_DELAYS):])  # no whole tick fitted twice
    assert full.command_delay_ticks == 0 and full.excess_delay_s == pytest.approx(0.006, abs=2e-4)
