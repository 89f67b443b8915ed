"""diagnose infers the command timing and the leg coupling from bare CSVs of a rig stand-in written apart
from the project (issue 15): independent legs, the command in the same sample, friction on one leg."""
import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest

from controller.cli import main

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "standin"))
import foreign_rig as fr  # noqa: E402


def diagnose_friction_on_leg_2(tmp_path, seed: int, periods: int, run_s: float) -> dict:
    """diagnose on bare CSVs of independent legs, convention 0, 250 N of friction on leg 2; diagnosis.json."""
    rig = fr.StandIn(convention=0, coupled=False, seed=seed, effects=fr.Effects(coulomb_n=np.array([0, 250.0, 0, 0, 0, 0])))
    logs = {"ident": fr.periodic_test_signal(periods=periods), "real": fr.motion_run(run_s, seed=5),
            "hold": fr.motion_run(run_s, seed=6)}
    for name, reference in logs.items():
        fr.write_csv(tmp_path / f"{name}.csv", rig.run(reference))
    assert main(["diagnose", "--ident", str(tmp_path / "ident.csv"), "--real", str(tmp_path / "real.csv"),
                 "--holdout", str(tmp_path / "hold.csv"), "--out", str(tmp_path / "out")]) == 0
    return json.loads((tmp_path / "out" / "diagnosis.json").read_text())


def test_independent_legs_same_sample_timing_inferred_and_the_leg_found(tmp_path, capsys):
    doc = diagnose_friction_on_leg_2(tmp_path, seed=21, periods=10, run_s=60)
    assert doc["timing"]["command_delay_ticks"] == 0 and doc["timing"]["source"] == "inferred"
    assert doc["coupling"]["source"] == "inferred" and doc["coupling"]["scale"] == 0.0 and doc["coupling"]["payload_kg"] is None
    assert doc["location"]["cylinders"] == [2] and doc["shrink_pct"] >= 50
    err = capsys.readouterr().err
    assert "inferred Kp = 25" in err and "independent legs" in err
    assert err.count("command delay 0 tick(s), inferred") == 1  # said once: the coupling did not change it


def standin_logs(rig, names=("ident", "real")):
    from identification.diagnosis.data import LogArrays

    refs = {"ident": fr.periodic_test_signal(periods=8, seed=3), "real": fr.motion_run(30, seed=4)}
    runs = {name: rig.run(refs[name]) for name in names}
    return [LogArrays(name, fr.RATE_HZ, r["ref"].T, r["pos"].T, r["u"].T, rig.convention, "p", fr.KP)
            for name, r in runs.items()]


def test_leg_space_coupling_estimated_from_the_logs_of_a_platform_of_unknown_layout():
    from identification.diagnosis.coupling import Coupling
    from identification.diagnosis.coupling_fit import estimate_matrix

    rig = fr.StandIn(convention=0, coupled=True, seed=8)
    est = estimate_matrix(standin_logs(rig), Coupling.none(6))
    truth = fr.leg_space_rho(rig.platform)
    assert est.significant and est.explained_share > 0.8
    assert np.abs(est.rho - truth).max() < 0.2 and np.corrcoef(est.rho.ravel(), truth.ravel())[0, 1] > 0.95
    assert np.min(est.separable) > 0.5  # each leg moved on its own: the coupling is observable


def test_independent_legs_show_no_coupling_and_a_heave_run_cannot_tell():
    from identification.diagnosis.coupling import Coupling, for_logs
    from identification.diagnosis.coupling_fit import estimate_matrix
    from identification.diagnosis.structure import estimated_coupling

    logs = standin_logs(fr.StandIn(convention=1, coupled=False, seed=9))
    coupling, report = estimated_coupling(logs, for_logs(logs[0]))
    assert not np.any(coupling.rho) and report["scale"] == 0.0 and report["source"] == "inferred"
    assert estimate_matrix(logs, Coupling.none(6)).explained_share < 0.1
    heave = np.tile(fr.periodic_test_signal(periods=6, legs=(0,), seed=3)[:, :1], (1, 6))
    run = fr.StandIn(convention=1, coupled=True, seed=9).run(heave)
    from identification.diagnosis.data import LogArrays

    log = LogArrays("heave", fr.RATE_HZ, run["ref"].T, run["pos"].T, run["u"].T, 1, "p", fr.KP)
    _, report = estimated_coupling([log], for_logs(log))
    assert report["source"] == "assumed" and "cannot tell" in report["note"]


@pytest.mark.parametrize("coupled", [True, False])
def test_friction_on_every_leg_does_not_hide_a_platform(coupled):
    """150 N of friction with a 50 N Stribeck bump on every leg (any real rig's seals): beside the plain laws the other
    legs' signals fit each leg's residual about as well out of step as in step, and a platform read as independent
    legs (15 % explained on the full-length logs); beside the legs' own effect shapes it is a platform again, and
    independent legs stay independent."""
    from identification.diagnosis.coupling import for_logs
    from identification.diagnosis.coupling_fit import COUPLED_SHARE, coupling_estimate
    from identification.diagnosis.structure import structure_estimate

    friction = fr.Effects(coulomb_n=np.full(6, 150.0), stribeck_extra_n=np.full(6, 50.0))
    logs = standin_logs(fr.StandIn(convention=0, coupled=coupled, seed=5101, effects=friction))
    plain, _, plain_est = coupling_estimate(logs, for_logs(logs[0]))
    coupling, report, est, hidden = structure_estimate(logs, for_logs(logs[0]))
    assert not np.any(plain.rho) and plain_est.explained_share < COUPLED_SHARE
    assert est is plain_est or np.array_equal(est.rho, plain_est.rho)  # the plain regression still times the logs
    if coupled:
        assert np.any(coupling.rho) and report["source"] == "inferred"
        assert hidden and "seen beside the legs' own effect shapes" in report["note"]
    else:
        assert not np.any(coupling.rho) and report["scale"] == 0.0 and hidden == ""


def test_legs_moving_alike_beside_the_effect_shapes_are_no_platform_found():
    """The independent stand-in's 80 s ident record (the signal on every leg, seed 77): plainly the legs read as
    independent (separable share 0.21); the effect shapes' own columns take the separable share to 0.06, below what
    tells a coupling, so beside them the estimate cannot tell. That is no platform found: before, it was taken as
    one, and identify wrote the paper rig's coupling, source "assumed", for single legs."""
    from identification.diagnosis.coupling import for_logs
    from identification.diagnosis.coupling_fit import coupling_estimate
    from identification.diagnosis.data import LogArrays
    from identification.diagnosis.structure import structure_estimate

    run = fr.diagnosis_logs(fr.StandIn(convention=0, coupled=False, seed=77), 77, only="ident")["ident"]
    logs = [LogArrays("ident", fr.RATE_HZ, run["ref"].T, run["pos"].T, run["u"].T, 0, "p", fr.KP)]
    _, seen_report, _ = coupling_estimate(logs, for_logs(logs[0]), own_effects=True)
    assert seen_report["source"] == "assumed"  # what the effect shapes' estimate says on its own
    coupling, report, _, hidden = structure_estimate(logs, for_logs(logs[0]))
    assert not np.any(coupling.rho) and report["scale"] == 0.0 and report["source"] == "inferred" and hidden == ""


def test_a_near_tie_of_the_timing_conventions_reports_the_verdict_under_the_runner_up(tmp_path, capsys, monkeypatch):
    import identification.timing

    monkeypatch.setattr(identification.timing, "BARELY_APART", 1e6)  # every inferred timing a near tie
    doc = diagnose_friction_on_leg_2(tmp_path, seed=22, periods=8, run_s=30)
    assert doc["timing"]["command_delay_ticks"] == 0 and doc["location"]["cylinders"] == [2]
    runner_up = doc["runner_up_structure"]
    assert runner_up["timing"] == {"command_delay_ticks": 1}
    assert runner_up["effect"] in ("friction", "deadband", "valve_dynamics", "delay", "compressibility", "saturation",
                                   "backlash", "load_bias", "none", "unexplained")
    assert "runner-up timing" in capsys.readouterr().err
    page = (tmp_path / "out" / "report.html").read_text()
    assert "Near tie of the timing conventions" in page and "Command timing" in page and "Leg coupling" in page


def test_the_coupled_timing_is_a_vote_of_the_legs_not_two_medians_apart():
    """One-tick errors per leg of bench case 4005 (an oil lag on legs 3, 5, convention 0): each convention's median
    taken apart picks 1 tick; leg by leg, four of six legs fit 0 ticks better, and 0 is chosen."""
    from types import SimpleNamespace

    from identification.diagnosis.structure import one_tick_rms_by_leg, paired_one_tick_rms

    dt, per_leg = 0.01, 1000
    um = {0: [0.420, 0.544, 0.652, 0.530, 0.606, 0.399], 1: [0.497, 0.623, 0.508, 0.641, 0.540, 0.468]}
    estimates = {d: SimpleNamespace(n_samples=6 * per_leg, rss_by_leg=(np.array(v) * 1e-6 / (0.5 * dt * dt)) ** 2 * per_leg)
                 for d, v in um.items()}
    medians = {d: np.median(one_tick_rms_by_leg(e, dt)) for d, e in estimates.items()}
    assert medians[1] < medians[0]  # the medians apart: 1 tick
    paired = paired_one_tick_rms(estimates, dt)
    assert min(paired, key=paired.get) == 0
    assert paired[1] / paired[0] == pytest.approx(np.median(np.array(um[1]) / np.array(um[0])), rel=1e-9)


def test_a_coupled_timing_within_five_percent_is_said_to_be_a_near_tie():
    """The coupled regression's conventions 3 % apart (sensor play on two legs, bench case 4016) are a near tie, said
    on stderr and in the report; 23 % apart (the clean rig) are not."""
    from types import SimpleNamespace

    from identification.diagnosis.structure import equation_error_timing
    from identification.timing import Timing

    def estimate(um):
        return SimpleNamespace(n_samples=6000, rss_by_leg=(np.full(6, um) * 1e-6 / (0.5 * 0.01**2)) ** 2 * 1000)

    uncoupled = Timing(1, "inferred", {"0": 1.6e-3, "1": 1.6e-3}, 0.0)
    tie = equation_error_timing(uncoupled, {0: estimate(1.370), 1: estimate(1.412)}, 0.01)
    clear = equation_error_timing(uncoupled, {0: estimate(0.430), 1: estimate(0.527)}, 0.01)
    assert tie.command_delay_ticks == 0 and tie.barely_apart and "within 5 %" in tie.describe()
    assert clear.command_delay_ticks == 0 and not clear.barely_apart and "hardly tell" not in clear.describe()
    assert set(tie.as_dict()) == {"command_delay_ticks", "source", "fit_rms_m_by_delay", "excess_delay_s"}


def diagnose_short_stand_in_runs(tmp_path, rig: fr.StandIn, seeds: tuple[int, int, int]) -> dict:
    """diagnose on bare CSVs of a 6-period identification run and two 20 s motion runs (their seeds); diagnosis.json."""
    ident, real, hold = seeds
    logs = {"ident": fr.periodic_test_signal(periods=6, seed=ident), "real": fr.motion_run(20, seed=real),
            "hold": fr.motion_run(20, seed=hold)}
    for name, reference in logs.items():
        fr.write_csv(tmp_path / f"{name}.csv", rig.run(reference))
    assert main(["diagnose", "--ident", str(tmp_path / "ident.csv"), "--real", str(tmp_path / "real.csv"),
                 "--holdout", str(tmp_path / "hold.csv"), "--out", str(tmp_path / "out")]) == 0
    return json.loads((tmp_path / "out" / "diagnosis.json").read_text())


def test_an_oil_lag_on_one_leg_of_a_platform_is_named_with_rows_of_its_own(tmp_path, capsys):
    """A 20 ms oil lag on leg 2 of a coupled platform, bare CSVs: fitted in the estimated coupling's rows it read as a
    spool (35.8 % held-out shrink; the oil lag 41.0 % with a fitted damping share of 0.52); beside rows re-estimated
    under its own law (own_rows) it is the oil lag, at its time constant, lagging all of the damping (60.6 %)."""
    rig = fr.StandIn(convention=1, coupled=True, seed=8, effects=fr.Effects(force_lag_s=np.array([0, 0.02, 0, 0, 0, 0])))
    doc = diagnose_short_stand_in_runs(tmp_path, rig, seeds=(2, 5, 6))
    assert doc["effect"] == "compressibility" and doc["location"]["cylinders"] == [2]
    params = doc["ranking"][0]["params"]
    assert abs(params["time_constant_s"][0] - 0.02) < 0.003 and params["oil_damping_share"][0] > 0.8
    assert doc["shrink_pct"] > 50
    said = re.search(r"compressibility: the coupling rows of cylinders \[([\d, ]+)\] re-estimated beside its own law",
                     capsys.readouterr().err)
    assert said and 2 in [int(c) for c in said.group(1).split(",")]
    notes = json.loads((tmp_path / "out" / "diagnosis_details.json").read_text())["notes"]
    assert any(note.startswith("compressibility is fitted beside coupling rows of its own") for note in notes)
    report = (tmp_path / "out" / "report.html").read_text()
    assert "The compressibility candidate was fitted beside coupling rows of its own" in report


def test_a_dead_band_on_one_leg_of_a_platform_is_named_with_rows_of_its_own(tmp_path, capsys):
    """A 0.25 V valve dead-band on leg 4 of a coupled platform, bare CSVs: in the estimated coupling's rows, bent
    around the dead-band (the estimate's law is linear in the command), the candidate shrank the held-out gap by 41 %
    at 0.238 / 0.216 V; beside the rows re-estimated under its own law at its fitted widths (own_rows) by 92.7 % at
    0.247 / 0.241 V."""
    rig = fr.StandIn(convention=0, coupled=True, seed=12, effects=fr.Effects(deadband_v=np.array([0, 0, 0, 0.25, 0, 0])))
    doc = diagnose_short_stand_in_runs(tmp_path, rig, seeds=(4, 9, 10))
    assert doc["effect"] == "deadband" and doc["location"]["cylinders"] == [4]
    assert doc["shrink_pct"] > 70
    widths = doc["ranking"][0]["params"]
    assert all(abs(widths[side][0] - 0.25) < 0.025 for side in ("width_expansion_v", "width_retraction_v"))
    said = re.search(r"deadband: the coupling rows of cylinders \[([\d, ]+)\] re-estimated beside its own law",
                     capsys.readouterr().err)
    assert said and 4 in [int(c) for c in said.group(1).split(",")]


def test_sensor_play_on_one_leg_of_a_platform_is_named_with_its_rods_rebuilt(tmp_path, capsys):
    """1.2 mm of sensor play on leg 3 of a coupled platform, bare CSVs: the play corrupts every leg's pull as read, so
    the diagnosis rebuilds the rods behind the readings at the candidate's widths, re-estimates the coupling from them
    (played_rods), and names backlash on leg 3 alone, at about its width (1.52 mm fitted on these short logs; 48 %
    held-out shrink)."""
    rig = fr.StandIn(convention=0, coupled=True, seed=9, effects=fr.Effects(play_m=np.array([0, 0, 0.0012, 0, 0, 0])))
    doc = diagnose_short_stand_in_runs(tmp_path, rig, seeds=(3, 7, 8))
    assert doc["effect"] == "backlash" and doc["location"]["cylinders"] == [3]
    assert doc["shrink_pct"] > 20
    assert abs(doc["ranking"][0]["params"]["width_m"][0] - 0.0012) < 0.4 * 0.0012
    assert "backlash: the rods of cylinders [3" in capsys.readouterr().err
    notes = json.loads((tmp_path / "out" / "diagnosis_details.json").read_text())["notes"]
    assert any(note.startswith("backlash is fitted with the rods of cylinders [3") for note in notes)
    assert "The backlash candidate was fitted with the rods of cylinders [3" in (tmp_path / "out" / "report.html").read_text()


def test_a_log_whose_legs_sit_on_the_end_of_their_range_is_refused_by_name(tmp_path, capsys):
    """A platform that ran away (bench case 5033: two valves limited to 0.3 V, the other legs threw the rods to the
    ends of their stroke, the LVDTs at full scale for 90 % of the run) is outside the model: the diagnosis named
    compressibility on four legs. Such a log is refused, naming it and the legs; an idle leg at its reference, which
    also sits at its own extreme, is not."""
    rig = fr.StandIn(convention=0, seed=21)
    ident = rig.run(fr.periodic_test_signal(periods=3, seed=3))
    real = rig.run(fr.motion_run(20, seed=4))
    runaway = {**real, "pos": real["pos"].copy()}
    runaway["pos"][500:1500, 1] = fr.STROKE_M  # leg 2 on its end stop for half the run, its reference about mid-stroke
    idle = {**real, "ref": real["ref"].copy(), "pos": real["pos"].copy()}
    idle["ref"][:, 4] = idle["pos"][:, 4] = fr.MID_M  # leg 5 held still at its reference
    for name, run in (("ident", ident), ("runaway", runaway), ("idle", idle)):
        fr.write_csv(tmp_path / f"{name}.csv", run)
    args = ["diagnose", "--ident", str(tmp_path / "ident.csv"), "--out", str(tmp_path / "out"), "--quiet", "--real"]
    assert main(args + [str(tmp_path / "runaway.csv")]) == 2
    err = capsys.readouterr().err
    assert "runaway.csv: cylinder(s) [2] sit still at the end of their reading's range for 50 %" in err
    assert "Traceback" not in err and not (tmp_path / "out").exists()
    from identification.diagnosis.data import check_usable, read_arrays

    check_usable(read_arrays(tmp_path / "idle.csv"))  # an idle leg is no runaway
