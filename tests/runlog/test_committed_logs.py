"""CI against recorded logs: every committed log in tests/logs/ replays bit-exact; a changed gain is caught."""
import json
from pathlib import Path

import can
import pytest

from controller.commands.replay import replay
from hal.raw_capture import read_serial_capture
from runlog.reader import read_log

LOGS = Path(__file__).resolve().parents[1] / "logs"
RUN_LOGS = sorted(LOGS.glob("*.arrows"))
EXPECTED = {"sim-demo.arrows", "identify-tsp.arrows", "hil-serial.arrows", "hil-can.arrows"}


def test_the_committed_logs_are_all_there_and_small():
    assert EXPECTED <= {p.name for p in RUN_LOGS}
    assert sum(p.stat().st_size for p in LOGS.iterdir()) < 2_000_000


@pytest.mark.parametrize("path", RUN_LOGS, ids=lambda p: p.name)
def test_committed_log_replays_bit_exact(path):
    log = read_log(path)
    assert log.n_ticks > 100 and not log.truncated
    result = replay(log)
    assert result.mismatches == 0, (
        f"{path.name}: the controller no longer reproduces the recorded commands (first: {result.first}). "
        "If the change is intended, re-record with scripts/rerecord_logs.py and commit the new logs.")
    assert result.first_state_difference is None


def test_changed_p_gain_fails_the_identify_replay():
    log = read_log(LOGS / "identify-tsp.arrows")
    assert log.controller == "p" and log.metadata["signal"]
    assert replay(log, {"controller": {"kp_v_per_m": log.kp_v_per_m * 1.01}}).mismatches > 0


def test_changed_smc_gain_fails_the_sim_replay():
    log = read_log(LOGS / "sim-demo.arrows")
    gains = log.metadata["config"]["controller"]["smc"]["cylinder"]
    changed = [dict(c, c_per_s=c.get("c_per_s", 20.0) * 1.01) for c in gains] if isinstance(gains, list) else None
    assert changed, "sim.toml is expected to list the six SMC cylinder tables"
    assert replay(log, {"controller": {"smc": {"cylinder": changed}}}).mismatches > 0


def test_raw_traffic_recordings_are_readable_by_standard_readers():
    frames = list(can.LogReader(str(LOGS / "hil-can.blf")))
    assert len(frames) > 300 and all(isinstance(m, can.Message) for m in frames[:10])
    records = read_serial_capture(LOGS / "hil-serial.capture")
    assert {r.direction for r in records} == {"tx", "rx"} and {r.board for r in records} == {1, 2, 3}


@pytest.mark.parametrize("log_name, raw_name", [("hil-serial.arrows", "hil-serial.capture"), ("hil-can.arrows", "hil-can.blf")])
def test_hil_logs_match_their_raw_traffic_decoded_by_the_hal(log_name, raw_name, capsys):
    from controller.cli import main

    assert main(["replay", str(LOGS / log_name), "--raw", str(LOGS / raw_name), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["mismatches"] == 0 and summary["raw_mismatches"] == 0 and summary["raw_frames"] > 600
    assert summary["wire_mismatches"] == 0 and summary["wire_frames"] > 600


@pytest.mark.parametrize("log_name, raw_name", [("hil-serial.arrows", "hil-serial.capture"), ("hil-can.arrows", "hil-can.blf")])
def test_changed_gain_changes_the_frames_on_the_wire(log_name, raw_name):
    from controller.replay_run import replay_on_wire

    log = read_log(LOGS / log_name)
    assert log.controller == "smc"
    # default slope 20 /s, 25 % steeper: the switching term saturates on most ticks of this short demo, so a
    # 1 % change moved 0-1 of the 1200 recorded commands (re-recorded logs of 2026-12-18); 25 % moves 20-28
    changed = {"controller": {"smc": {"cylinder": [{"c_per_s": 25.0}] * 6}}}
    assert replay(log, changed).mismatches > 0
    result = replay_on_wire(log, LOGS / raw_name, changed)
    assert result.frame_mismatches > 0 and result.command_mismatches > 0


def test_raw_traffic_of_another_run_does_not_match():
    from runlog.raw_traffic import check_raw_traffic

    check = check_raw_traffic(read_log(LOGS / "hil-serial.arrows"), LOGS / "hil-can.blf")
    assert check.mismatches > check.compared // 2


def test_replay_finds_the_raw_traffic_recorded_beside_the_log(tmp_path, capsys):
    import shutil

    from controller.cli import main

    shutil.copy(LOGS / "hil-serial.arrows", tmp_path / "run-x.arrows")
    shutil.copy(LOGS / "hil-serial.capture", tmp_path / "run-x.capture")
    assert main(["replay", str(tmp_path), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["wire_mismatches"] == 0 and summary["wire_frames"] > 600
