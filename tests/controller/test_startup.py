"""Start-up (D1): leave INIT only on fresh feedback from every board in one tick, seeded from it; COMMS past the start-up limit."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from mock_backend import MockBackend  # noqa: E402

from controller.tick import COL, SPAN, ControlCore  # noqa: E402
from controller.loop import run_ticks  # noqa: E402
from controller.realtime import FreeRunClock  # noqa: E402
from controller.safety import FaultFlag, State  # noqa: E402
from controller.trajectory import configured_reference  # noqa: E402
from hal.backend import LinkError  # noqa: E402
from rig.config import ConfigError, parse_config  # noqa: E402

M, S = LinkError.MISS, LinkError.STALE
OK = LinkError.OK
# link results of the first ticks, per board; every later tick all boards answer
EARLY_LINKS = {
    "first reply lost": [(M, M, M)],
    "one board late twice": [(OK, S, OK), (OK, S, OK)],
    "boards take turns for ten ticks": [(M, OK, OK), (OK, M, OK), (OK, OK, S)] * 3 + [(M, M, M)],
}


class Rows:
    """A run-log writer stand-in keeping a copy of every row."""

    def __init__(self):
        self.rows = []

    def append(self, row):
        self.rows.append(row.copy())

    def column(self, name):
        return np.array([r[COL[name]] if name in COL else r[SPAN[name]] for r in self.rows])


class Scripted(MockBackend):
    """MockBackend whose link results follow a script for the first ticks (then `after`)."""

    def __init__(self, cfg, script, after=(OK, OK, OK), **kw):
        super().__init__(cfg, **kw)
        self.script, self.after = script, after

    def exchange(self, cmd):
        self.link[:] = self.script[self.tick] if self.tick < len(self.script) else self.after
        return super().exchange(cmd)


def run(script, cfg_text="", ticks=2500, **kw):
    cfg = parse_config(cfg_text)
    core = ControlCore(cfg, configured_reference(cfg))
    backend = Scripted(cfg, script, **kw)
    rows = Rows()
    run_ticks(backend, core, rows, FreeRunClock(), ticks)
    return core, backend, rows


@pytest.mark.parametrize("name", list(EARLY_LINKS))
def test_run_waits_in_init_then_starts_from_the_measured_position(name):
    script = EARLY_LINKS[name]
    start = np.array([0.12, 0.13, 0.14, 0.16, 0.17, 0.18])
    core, backend, rows = run(script, start_stroke=start)
    sup = core.supervisor
    assert not sup.faults and core.state == State.SAFE
    first = len(script)  # the first tick every board answered
    assert sup.transitions[0][:3] == (first, State.INIT, State.READY)
    state = rows.column("state")
    assert np.all(state[:first] == State.INIT)
    assert np.all(np.array(backend.sent[: first + 1]) == 0)  # nothing moved while waiting (tick `first` sends INIT's zeros)
    ref = rows.column("ref")
    np.testing.assert_allclose(ref[first], start, atol=0.0005)  # the approach begins where the rods are
    margin = core.cfg.safety.stroke_margin_m
    assert ref[first:].min() >= margin  # never a reference beyond a soft limit (the placeholder is -0.015 m)
    assert np.abs(np.array(backend.sent[first + 1: first + 11])).max() < 1.0  # bumpless: no volts from a wrong start
    clean, _, _ = run([], start_stroke=start)  # the same run with every first reply on time
    rms, clean_rms = (np.array(c.tracking_error_mm()["rms"]) for c in (core, clean))
    np.testing.assert_allclose(rms, clean_rms, rtol=0.05)
    assert rms.max() < 2.5, rms


def test_every_board_silent_at_start_up_latches_comms_after_exactly_the_limit():
    core, backend, rows = run([], "[safety]\nstartup_miss_limit = 7\n", after=(M, M, M))
    sup = core.supervisor
    assert [(t, a, b) for t, a, b, _ in sup.transitions] == [(6, State.INIT, State.FAULT)]
    fault = sup.faults[0]
    assert fault.flag == FaultFlag.COMMS and fault.tick == 6
    assert all(f"board {b}" in fault.cause for b in (1, 2, 3)) and "7" in fault.cause
    assert len(backend.sent) == 8  # 7 ticks, then run_ticks' final safe exchange
    assert all(np.all(u == 0) for u in backend.sent)
    assert backend.stopped_now == 1
    assert rows.column("fault_flags")[-1] == FaultFlag.COMMS


def test_the_cause_names_only_the_board_that_never_answered():
    core, _, _ = run([], "[safety]\nstartup_miss_limit = 4\n", after=(OK, S, OK))
    fault = core.supervisor.faults[0]
    assert fault.flag == FaultFlag.COMMS and fault.tick == 3
    assert "board 2" in fault.cause and "board 1" not in fault.cause and "board 3" not in fault.cause
    assert "STALE" in fault.cause


def test_boards_answering_only_in_turns_never_start_and_fault_with_the_default_limit():
    turns = [(M, OK, OK), (OK, M, OK), (OK, OK, M)]
    core, backend, _ = run(turns * 40)
    fault = core.supervisor.faults[0]
    assert core.cfg.safety.startup_miss_limit == 50
    assert fault.flag == FaultFlag.COMMS and fault.tick == 49 and "in one tick" in fault.cause
    assert all(np.all(u == 0) for u in backend.sent)


def test_init_misses_are_counted_from_zero_again_after_a_start():
    """The start-up count is for INIT only: once running, a miss counts against comms_miss_limit alone."""
    core, _, _ = run([(M, M, M)] * 4 + [(OK, OK, OK)] * 200 + [(M, OK, OK)] * 2, "[safety]\nstartup_miss_limit = 5\n")
    assert not core.supervisor.faults and core.state == State.SAFE


@pytest.mark.parametrize("value", ["0", "-3", "2.5", "'ten'"])
def test_startup_miss_limit_must_be_a_positive_integer(value):
    with pytest.raises(ConfigError, match="safety.startup_miss_limit"):
        parse_config(f"[safety]\nstartup_miss_limit = {value}\n")
