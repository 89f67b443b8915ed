"""Replay: a fresh controller fed a log's feedback reproduces its commands bit for bit; a changed gain does not."""
import json
import sys

import numpy as np
import pytest

from controller.cli import main
from controller.commands.replay import replay
from controller.tick import ControlCore
from controller.loop import StatusLine, run_ticks
from controller.realtime import FreeRunClock
from controller.trajectory import configured_reference, reference_from_strokes
from hal.backend import Backend, DioIn, DioOut, Feedback, LinkError
from rig.calibration import Calibration
from rig.config import parse_config
from runlog.reader import read_log
from runlog.writer import open_run_log

CONFIG = """
name = "replay-test"
[controller]
law = "%s"
[trajectory]
kind = "sine"
duration_s = 1.5
ramp_s = 0.3
amplitude = [0.0, 0.0, 0.02, 0.0, 0.0, 0.0]
frequency_hz = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
[logging]
dir = "%s"
"""


class RateLimitedPlant(Backend):
    """Six cylinders whose speed follows the valve command (first order), read through the LVDT calibration."""

    def __init__(self, cfg, start_stroke=0.14, board_2_silent_from=None):
        self.cal, self.dt = Calibration(cfg.cylinders), cfg.period_s
        self.x = np.full(6, start_stroke) + 0.001 * np.arange(6)
        self.v = np.zeros(6)
        self.tick = 0
        self.silent_from = board_2_silent_from

    def open(self):
        return [{"board": b + 1} for b in range(3)]

    def close(self):
        pass

    def exchange(self, cmd):
        counts = self.cal.volts_to_counts(cmd.valve_v)
        u = np.where(np.repeat((cmd.dio_out & DioOut.VALVE_ENABLE) > 0, 2), self.cal.counts_to_volts(counts), 0.0)
        adc = self.cal.m_to_counts(self.x)
        fb = Feedback(self.cal.counts_to_m(adc), adc, counts, np.full(3, int(DioIn.VALVE_POWER_OK), dtype=np.int64),
                      np.zeros(3, np.int64), np.full(3, self.tick), np.full(3, self.tick * 10_000), np.zeros(3, np.int64))
        if self.silent_from is not None and self.tick >= self.silent_from:
            fb.link[1] = LinkError.MISS
        self.v += (0.02 * u - self.v) * 0.3
        self.x += self.v * self.dt
        self.tick += 1
        return fb


def record(tmp_path, law="smc", strokes=None, stop_at=None, max_ticks=2000, board_2_silent_from=None):
    cfg = parse_config(CONFIG % (law, tmp_path))
    reference = configured_reference(cfg) if strokes is None else reference_from_strokes(cfg, strokes)
    core = ControlCore(cfg, reference, law)
    writer = open_run_log(cfg, controller=law)
    stop = (lambda: False) if stop_at is None else (lambda: core.row[1] >= stop_at - 1)
    run_ticks(RateLimitedPlant(cfg, board_2_silent_from=board_2_silent_from), core, writer, FreeRunClock(), max_ticks, stop, StatusLine(False, stream=sys.stderr))
    return read_log(writer.close())


@pytest.fixture(scope="module")
def smc_log(tmp_path_factory):
    return record(tmp_path_factory.mktemp("smc"))


def test_replay_of_an_smc_run_is_bit_exact(smc_log):
    segments = set(np.unique(smc_log.column("segment")).tolist())
    assert {1.0, 2.0, 3.0} <= segments  # approach, main and home were all exercised
    assert np.abs(smc_log.u(3)).max() > 0.1
    result = replay(smc_log)
    assert result.ticks == smc_log.n_ticks and result.mismatches == 0, result.first
    assert result.first_state_difference is None
    assert "regenerated" in result.reference


def test_changed_gain_makes_replay_fail(smc_log, capsys):
    result = replay(smc_log, {"controller": {"smc": {"cylinder": [{"c_per_s": 21.0}] * 6}}})
    assert result.mismatches > 0 and result.first[0]["cylinder"] >= 1
    changed = "controller.smc.cylinder=[" + ",".join(["{c_per_s = 21.0}"] * 6) + "]"
    assert main(["replay", str(smc_log.path), "--json", "--set", changed]) == 1
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["mismatches"] == result.mismatches


def test_replay_command_passes_and_prints_json(smc_log, capsys):
    assert main(["replay", str(smc_log.path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == {"ticks": smc_log.n_ticks, "mismatches": 0}


def test_p_run_on_a_stroke_reference_replays_from_logged_rows(tmp_path):
    t = np.arange(120) * 0.01
    strokes = 0.15 + 0.01 * np.sin(2 * np.pi * t)[:, None] * np.ones(6)
    log = record(tmp_path, law="p", strokes=strokes)
    result = replay(log)
    assert result.mismatches == 0 and "logged" in result.reference
    assert replay(log, {"controller": {"kp_v_per_m": 25.5}}).mismatches > 0


def test_run_stopped_by_a_signal_replays(tmp_path):
    log = record(tmp_path, stop_at=150)
    states = log.column("state")
    assert log.n_ticks > 150 and np.any(np.diff(log.column("segment")) > 0)
    result = replay(log)
    assert result.mismatches == 0 and result.first_state_difference is None, (result.first, states[145:155])


def p_law_csv(path, kp_logged, kp_used=25.0, controller="p"):
    t = np.arange(50) / 100.0
    ref = 0.15 + 0.01 * np.sin(2 * np.pi * t)
    pos = 0.15 + 0.01 * np.sin(2 * np.pi * t - 0.3)
    u = kp_used * (ref - pos)
    u[:3] = 0.0  # not driving yet
    rows = [",".join(map(repr, r)) for r in zip(t.tolist(), ref.tolist(), pos.tolist(), u.tolist())]
    path.write_text(f"# controller: {controller}\n# kp_v_per_m: {kp_logged}\nt,ref_4,pos_4,u_4\n" + "\n".join(rows) + "\n")
    return path


def test_csv_replay_checks_the_p_law(tmp_path, capsys):
    assert replay(read_log(p_law_csv(tmp_path / "ok.csv", 25.0))).mismatches == 0
    wrong = replay(read_log(p_law_csv(tmp_path / "wrong.csv", 26.0)))
    assert wrong.mismatches == 47 and (wrong.first[0]["tick"], wrong.first[0]["cylinder"]) == (3, 4)
    assert wrong.first[0]["got"] == pytest.approx(wrong.first[0]["expected"] * 26.0 / 25.0)
    assert main(["replay", str(tmp_path / "wrong.csv"), "--json"]) == 1
    assert main(["replay", str(p_law_csv(tmp_path / "smc.csv", 25.0, controller="smc"))]) == 2
    assert "only be replayed for the P controller" in capsys.readouterr().err


def test_run_ending_in_a_comms_fault_replays(tmp_path):
    from controller.safety import State

    log = record(tmp_path, board_2_silent_from=120)
    assert log.column("state")[-1] == State.FAULT and np.any(log.column("link_2") != 0)
    result = replay(log)
    assert result.mismatches == 0 and result.first_state_difference is None
    assert replay(log, {"safety": {"comms_miss_limit": 5}}).first_state_difference is not None
