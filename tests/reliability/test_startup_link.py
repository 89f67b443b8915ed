"""Start-up over HIL serial (sim-boards on ptys, the unchanged host CLI): a lost first FEEDBACK, boards that never answer."""
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from fault_checks import assert_envelope, columns, soft_limits  # noqa: E402
from hil_runs import CFG, describe, hil_run, hil_run_with_retry, log_of  # noqa: E402

from controller.safety import State  # noqa: E402
from hal.backend import LinkError  # noqa: E402

# With seed 34 the emulator's first random draw (the reply to the first COMMAND it receives) is below 1 %
# and the next eight are not: the first FEEDBACK of the run is dropped, every time (docs/safety.md).
FIRST_REPLY_LOST = {"seed": 34, "drop_rate": 0.01}


def all_ok(log) -> np.ndarray:
    return np.all(columns(log, "link", 3) == LinkError.OK, axis=1)


def test_serial_lost_first_feedback_waits_in_init_and_starts_from_the_measured_position(tmp_path):
    run = hil_run_with_retry("serial", tmp_path, FIRST_REPLY_LOST, expect_faults=[], duration_s=2.0)
    assert run.exit_code == 0 and run.summary["faults"] == [], describe(run)
    log = log_of(run)
    ok = all_ok(log)
    assert not ok[0], "the first feedback was not lost: the test no longer tests what it says"
    first = int(np.argmax(ok))
    ticks, state = log.column("tick").astype(int), log.column("state").astype(int)
    assert np.all(state[:first] == State.INIT)
    start = run.summary["transitions"][0]
    assert (start["tick"], start["from"], start["to"]) == (int(ticks[first]), "INIT", "READY"), run.summary["transitions"]
    assert np.all(columns(log, "u")[:first] == 0)  # nothing commanded before the measured start (row k: u_k)
    ref, pos = columns(log, "ref"), columns(log, "pos")
    np.testing.assert_allclose(ref[first], pos[first], atol=1e-9)  # the approach starts where the LVDTs read
    lo, hi = soft_limits(CFG["serial"])
    assert ref[first:].min() >= lo and ref[first:].max() <= hi
    assert np.abs(columns(log, "u")[first: first + 10]).max() < 1.0  # bumpless
    assert_envelope(log, CFG["serial"])


def test_serial_boards_that_never_answer_at_start_up_latch_comms_naming_them(tmp_path):
    run = hil_run("serial", tmp_path, {"drop_rate": 1.0}, duration_s=2.0)  # every FEEDBACK dropped, the open sequence is not
    assert run.exit_code == 1 and [f["fault"] for f in run.summary["faults"]] == ["COMMS"], describe(run)
    cause = run.summary["faults"][0]["cause"]
    limit = CFG["serial"].safety.startup_miss_limit
    assert f"start-up: {limit} ticks" in cause and all(f"board {b} (last: MISS)" in cause for b in (1, 2, 3)), cause
    log = log_of(run)
    assert log.n_ticks == limit  # exactly the limit of INIT ticks, the last one the FAULT
    assert np.all(log.column("state")[:-1] == State.INIT) and log.column("state")[-1] == State.FAULT
    assert np.all(columns(log, "u") == 0)
    assert [(t["from"], t["to"]) for t in run.summary["transitions"]] == [("INIT", "FAULT")]
    assert "Traceback" not in run.host_err
