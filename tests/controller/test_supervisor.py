"""Supervisor and loop behaviour on a mock backend: transitions, faults in the same tick, clamps, bumpless start."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from mock_backend import Inject, MockBackend  # noqa: E402

from controller.tick import ControlCore  # noqa: E402
from controller.loop import run_ticks  # noqa: E402
from controller.job import execute  # noqa: E402
from controller.realtime import FreeRunClock  # noqa: E402
from controller.safety import FaultFlag, State  # noqa: E402
from controller.trajectory import TrajectoryError, configured_reference, preflight  # noqa: E402
from hal.backend import DioIn, LinkError  # noqa: E402
from rig.config import parse_config  # noqa: E402


def run(cfg_text="", hook=None, law=None, ticks=2000, **kw):
    cfg = parse_config(cfg_text)
    core = ControlCore(cfg, configured_reference(cfg), law)
    backend = Inject(cfg, hook, **kw)
    stats = run_ticks(backend, core, None, FreeRunClock(), ticks)
    return core, backend, stats


def states(core):
    return [(a.name, b.name) for _, a, b, _ in core.supervisor.transitions]


def test_normal_run_goes_init_ready_running_stopping_safe():
    core, backend, _ = run()
    assert states(core) == [("INIT", "READY"), ("READY", "RUNNING"), ("RUNNING", "STOPPING"), ("STOPPING", "SAFE")]
    assert core.state == State.SAFE and not core.supervisor.faults
    assert np.all(backend.sent[-1] == 0)


def test_estop_faults_and_zeroes_valves_in_the_same_tick():
    def press(tick, be):
        if tick == 150:
            be.dio_in[1] |= DioIn.ESTOP
    core, backend, _ = run(hook=press)
    fault = core.supervisor.faults[0]
    assert core.state == State.FAULT and fault.flag == FaultFlag.ESTOP and fault.tick == 150
    assert backend.stopped_now == 1  # stop_now() called within tick 150
    assert all(np.all(u == 0) for u in backend.sent[151:])


def test_comms_miss_limit_faults_after_n_ticks_and_single_misses_are_ridden_through():
    def flaky(tick, be):
        be.link[:] = LinkError.OK
        if tick % 7 == 0:
            be.link[0] = LinkError.CRC
        if tick >= 300:
            be.link[2] = LinkError.MISS
    core, _, _ = run("[safety]\ncomms_miss_limit = 3\n", hook=flaky)
    fault = core.supervisor.faults[0]
    assert fault.flag == FaultFlag.COMMS and fault.tick == 302 and "board 3" in fault.cause


def test_lvdt_wire_break_at_rail_faults():
    def cut(tick, be):
        if tick == 200:
            be.frozen = np.array([2000, 2000, 0, 2000, 2000, 2000])
    core, _, _ = run(hook=cut)
    assert core.supervisor.faults[0].flag in (FaultFlag.LVDT_RAIL, FaultFlag.LVDT_JUMP)
    assert "cylinder 3" in core.supervisor.faults[0].cause


def test_frozen_lvdt_faults_while_commanded_hard():
    def freeze(tick, be):
        if tick == 120:
            be.frozen = be.cal.m_to_counts(be.x)
    core, _, _ = run("[safety]\nlvdt_frozen_ticks = 20\n[trajectory]\nkind = 'sine'\namplitude = [0, 0, 0.08, 0, 0, 0]\n",
                     hook=freeze, law="p")
    fault = core.supervisor.faults[0]
    assert fault.flag == FaultFlag.LVDT_FROZEN and "frozen" in fault.cause and 121 <= fault.tick <= 141


def test_frozen_lvdt_with_default_settings_faults_before_a_soft_limit():
    true_strokes = []

    def freeze(tick, be):
        if tick == 150:
            be.frozen = be.cal.m_to_counts(be.x)
        true_strokes.append(be.x.copy())
    core, _, _ = run("[trajectory]\nkind = 'sine'\namplitude = [0, 0, 0.08, 0, 0, 0]\n", hook=freeze)
    fault = core.supervisor.faults[0]
    assert fault.flag == FaultFlag.LVDT_FROZEN and "expected travel" in fault.cause
    x = np.array(true_strokes)
    assert x.min() > 0.01 and x.max() < 0.29  # never past the soft limits while the sensor lied


def test_stop_request_moves_home_then_safe():
    cfg = parse_config("")
    core = ControlCore(cfg, configured_reference(cfg), None)
    backend = MockBackend(cfg)
    calls = {"n": 0}

    def stop():
        calls["n"] += 1
        return calls["n"] > 300

    run_ticks(backend, core, None, FreeRunClock(), 3000, stop)
    assert ("RUNNING", "STOPPING") in states(core) and core.state == State.SAFE
    np.testing.assert_allclose(backend.x, 0.15, atol=0.002)


def test_bumpless_start_from_off_home_position():
    start = np.array([0.05, 0.06, 0.07, 0.08, 0.09, 0.10])
    core, backend, _ = run(start_stroke=start, ticks=4000)
    assert backend.sent[1].max() < 1.0  # no jump: the approach starts at the measured positions
    assert core.state == State.SAFE


def test_soft_limit_cuts_commands_that_push_further():
    cfg = parse_config("")
    core = ControlCore(cfg, configured_reference(cfg), "p")
    u = core.supervisor.clamp(np.full(6, 5.0), np.full(6, 0.295), np.zeros(6))
    assert np.all(u == 0) and core.supervisor.flags & FaultFlag.SOFT_LIMIT
    u = core.supervisor.clamp(np.full(6, -5.0), np.full(6, 0.295), np.zeros(6))
    assert np.all(u == -5.0)
    assert np.all(core.supervisor.clamp(np.full(6, 50.0), np.full(6, 0.15), np.zeros(6)) == 10.0)


def test_preflight_names_time_and_leg_and_nothing_moves(monkeypatch):
    cfg = parse_config("[trajectory]\nkind = 'sine'\namplitude = [0, 0, 0.2, 0, 0, 0]\n")
    with pytest.raises(TrajectoryError, match=r"t = \d+\.\d+ s, leg 1: stroke"):
        preflight(cfg, configured_reference(cfg))
    opened = []
    monkeypatch.setattr("controller.job.make_backend", lambda *a, **k: opened.append(1))
    with pytest.raises(TrajectoryError):
        execute(cfg, configured_reference(cfg), realtime=False, write_log=False)
    assert opened == []


def test_board_fault_cause_names_the_boards_own_reason():
    class Watchdogged(MockBackend):
        def exchange(self, cmd):
            fb = super().exchange(cmd)
            if self.tick > 120:  # board 2 latched its watchdog (FAULT_REPORT / FEEDBACK status 0x03)
                fb.link[1] = LinkError.FAULT
                fb.status[1] = 0x03
            return fb
    cfg = parse_config("")
    core = ControlCore(cfg, configured_reference(cfg), None)
    run_ticks(Watchdogged(cfg), core, None, FreeRunClock(), 400)
    fault = core.supervisor.faults[0]
    assert fault.flag == FaultFlag.BOARD_FAULT and fault.tick == 120
    assert "board 2" in fault.cause and "watchdog tripped" in fault.cause and "fault latched" in fault.cause
