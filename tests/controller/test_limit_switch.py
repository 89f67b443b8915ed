"""Limit switch (D2): dio_in bit 1 in any FEEDBACK latches LIMIT_SWITCH and FAULT in that tick, in INIT too."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from mock_backend import Inject  # noqa: E402

from controller.tick import COL, ControlCore  # noqa: E402
from controller.loop import run_ticks  # noqa: E402
from controller.job import execute  # noqa: E402
from controller.realtime import FreeRunClock  # noqa: E402
from controller.safety import LATCHING, FaultFlag, State  # noqa: E402
from controller.trajectory import configured_reference  # noqa: E402
from hal.backend import Command, DioIn, LinkError  # noqa: E402
from rig.config import parse_config  # noqa: E402
from runlog.reader import read_log  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def limit_on(board: int, from_tick: int, until_tick: int = 10**9):
    def hook(tick, be):
        if from_tick <= tick < until_tick:
            be.dio_in[board - 1] |= DioIn.LIMIT_SWITCH
        else:
            be.dio_in[board - 1] &= ~np.uint8(DioIn.LIMIT_SWITCH)
    return hook


def run(hook, cfg_text="", ticks=2000):
    cfg = parse_config(cfg_text)
    core = ControlCore(cfg, configured_reference(cfg))
    backend = Inject(cfg, hook)
    run_ticks(backend, core, None, FreeRunClock(), ticks)
    return core, backend


@pytest.mark.parametrize("board, cylinders", [(1, "1, 2"), (2, "3, 4"), (3, "5, 6")])
def test_limit_switch_while_running_faults_in_that_tick_with_valves_zero(board, cylinders):
    core, backend = run(limit_on(board, 150))
    fault = core.supervisor.faults[0]
    assert core.state == State.FAULT and fault.flag == FaultFlag.LIMIT_SWITCH and fault.tick == 150
    assert fault.cause == f"board {board} (cylinders {cylinders}): limit switch hit"
    assert np.abs(np.array(backend.sent[100:150])).max() > 0.01  # it was moving before
    assert backend.stopped_now == 1  # valves zeroed within tick 150
    assert all(np.all(u == 0) for u in backend.sent[151:])
    assert core.supervisor.flags & FaultFlag.LIMIT_SWITCH == 512
    assert int(core.row[COL["fault_flags"]]) & 512  # the run-log row of the fault tick carries the flag


def test_rig_standing_on_a_limit_switch_never_starts():
    core, backend = run(limit_on(3, 0))
    sup = core.supervisor
    assert [(t, a, b) for t, a, b, _ in sup.transitions] == [(0, State.INIT, State.FAULT)]
    assert sup.faults[0].flag == FaultFlag.LIMIT_SWITCH and "board 3 (cylinders 5, 6)" in sup.faults[0].cause
    assert all(np.all(u == 0) for u in backend.sent)


def test_limit_switch_is_checked_while_init_still_waits_for_a_board():
    def hook(tick, be):
        be.link[:] = LinkError.OK
        if tick < 5:
            be.link[0] = LinkError.MISS  # board 1 not answering yet: still INIT
        if tick == 2:
            be.dio_in[1] |= DioIn.LIMIT_SWITCH
    core, backend = run(hook)
    fault = core.supervisor.faults[0]
    assert fault.flag == FaultFlag.LIMIT_SWITCH and fault.tick == 2 and "board 2" in fault.cause
    assert [(a, b) for _, a, b, _ in core.supervisor.transitions] == [(State.INIT, State.FAULT)]
    assert all(np.all(u == 0) for u in backend.sent)


def test_limit_switch_latches_and_reset_is_refused_while_it_is_set():
    assert LATCHING & FaultFlag.LIMIT_SWITCH
    cfg = parse_config("")
    core = ControlCore(cfg, configured_reference(cfg))
    backend = Inject(cfg, limit_on(1, 150, 160))
    pending = Command.safe()
    for tick in range(200):  # the switch is released at tick 160: the fault stays
        fb = backend.exchange(pending)
        pending = core.step(tick, fb)
        assert (core.state == State.FAULT) == (tick >= 150)
    assert len(core.supervisor.faults) == 1 and core.supervisor.flags & FaultFlag.LIMIT_SWITCH
    backend.hook = limit_on(1, 0)
    assert not core.reset_fault(200, backend.exchange(Command.safe())) and core.state == State.FAULT
    backend.hook = limit_on(1, 10**9)
    assert core.reset_fault(201, backend.exchange(Command.safe())) and core.state == State.READY


def test_summary_json_and_run_log_carry_the_flag(tmp_path, monkeypatch):
    cfg = parse_config(f"[logging]\ndir = '{tmp_path}'\n")
    monkeypatch.setattr("controller.job.make_backend", lambda c, **kw: Inject(c, limit_on(2, 120)))
    result = execute(cfg, configured_reference(cfg), realtime=False, summary_path=str(tmp_path / "s.json"), status=False)
    assert result.exit_code == 1
    summary = result.summary
    assert summary["final_state"] == "FAULT"
    assert summary["faults"] == [{"tick": 120, "fault": "LIMIT_SWITCH", "cause": "board 2 (cylinders 3, 4): limit switch hit"}]
    assert '"LIMIT_SWITCH"' in (tmp_path / "s.json").read_text()
    log = read_log(result.log_path)
    flags = log.column("fault_flags").astype(int)
    ticks = log.column("tick").astype(int)
    assert np.all(flags[ticks < 120] & 512 == 0) and flags[-1] & 512 and ticks[-1] == 120
    assert FaultFlag.LIMIT_SWITCH in FaultFlag(int(flags[-1]))


def test_sim_rod_driven_into_its_end_stop_trips_the_limit_switch(tmp_path):
    """The sim plant reports the switch at an end stop: with the frozen-LVDT rules switched off, a frozen reading
    on cylinder 2 drives the rod into its end stop, and the switch is the host's last layer."""
    sys.path.insert(0, str(ROOT / "tests" / "reliability"))
    from test_faults_sim import TracedPlant, sim_config

    from controller.job import run_offline

    cfg = sim_config({"kind": "frozen_sensor", "at_s": 1.5, "cylinder": 2},
                     {"safety": {"lvdt_frozen_ticks": 100000, "lvdt_frozen_travel_m": 5.0}})
    plant = TracedPlant(cfg, seed=cfg.sim.seed)
    result = run_offline(cfg, log_dir=str(tmp_path), backend_options={"plant": plant})
    assert result.exit_code == 1
    fault = result.summary["faults"][0]
    assert fault["fault"] == "LIMIT_SWITCH" and fault["cause"] == "board 1 (cylinders 1, 2): limit switch hit"
    log = read_log(result.log_path)
    shown = (log.column("dio_in_1").astype(int) & DioIn.LIMIT_SWITCH) != 0
    assert int(log.column("tick")[int(np.argmax(shown))]) == fault["tick"]  # in the tick the feedback first shows it
    true = np.array(plant.true_trace)
    assert true[:, 1].max() >= cfg.cylinders.stroke_m - 0.001  # it really was at the end stop
    assert np.all(log.column("u_2")[log.column("tick") >= fault["tick"]] == 0)
