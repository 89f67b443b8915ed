"""Transport faults over HIL serial (sim-boards on ptys, the unchanged host CLI): noise ridden through, reset and disconnect latch FAULT."""
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from fault_checks import assert_envelope, assert_valves_zero_from, first_link_loss_tick, first_tick_where, link_totals  # noqa: E402
from hil_runs import CFG, check_fault_run, check_noise_run, hil_run_with_retry, log_of  # noqa: E402

from hal.backend import BoardStatus, DioIn, LinkError  # noqa: E402


def test_serial_noise_is_ridden_through_and_counted(tmp_path):
    run = hil_run_with_retry("serial", tmp_path, {"corrupt_rate": 0.01, "drop_rate": 0.005, "delay_rate": 0.01, "seed": 3},
                             expect_faults=[])
    check_noise_run(run, "serial")
    if run.exit_code == 0:
        assert link_totals(run.summary, "crc_errors") > 0
        assert link_totals(run.summary, "late_replies") > 0
        assert link_totals(run.summary, "misses") > link_totals(run.summary, "crc_errors")  # drops too


def test_serial_board_reset_mid_run_latches_board_fault(tmp_path):
    run = hil_run_with_retry("serial", tmp_path, {"reset_board": 2, "reset_at_s": 1.0}, expect_faults=["BOARD_FAULT"])
    log = log_of(run)
    status = log.column("status_2").astype(int)
    onset = first_tick_where(log, (log.column("link_2") == LinkError.FAULT) | ((status & BoardStatus.FAULT_LATCHED) != 0))
    check_fault_run(run, "BOARD_FAULT", onset, 0)
    assert "board 2" in run.summary["faults"][0]["cause"]
    # the board's own report of why it latched (once the host has stopped, its watchdog may report after it)
    assert run.summary["link"]["board2"]["first_fault"]["cause"] == "board_reset"
    assert_valves_zero_from(log, run.summary["faults"][0]["tick"])
    assert_envelope(log, CFG["serial"])


def test_serial_board_disconnect_latches_comms_within_the_miss_limit(tmp_path):
    run = hil_run_with_retry("serial", tmp_path, {"disconnect_board": 3, "disconnect_at_s": 1.0}, expect_faults=["COMMS"])
    log = log_of(run)
    onset = first_link_loss_tick(log, 3)
    check_fault_run(run, "COMMS", onset, 2)
    assert "board 3" in run.summary["faults"][0]["cause"]
    assert run.summary["link"]["board3"]["disconnects"] == 1
    assert_valves_zero_from(log, run.summary["faults"][0]["tick"])
    assert_envelope(log, CFG["serial"])
    assert np.all(log.column("link_1")[-3:] == LinkError.OK)  # the other boards kept answering


def test_serial_estop_on_the_boards_latches_estop_in_the_same_tick(tmp_path):
    run = hil_run_with_retry("serial", tmp_path, {"estop_at_s": 1.0}, expect_faults=["ESTOP"])
    log = log_of(run)
    dio = np.column_stack([log.column(f"dio_in_{b}") for b in (1, 2, 3)]).astype(int)
    status = np.column_stack([log.column(f"status_{b}") for b in (1, 2, 3)]).astype(int)
    onset = first_tick_where(log, np.any((dio & DioIn.ESTOP) | (status & BoardStatus.ESTOP_LATCHED), axis=1))
    check_fault_run(run, "ESTOP", onset, 0)  # the boards latch it and answer FAULT; the host still names the e-stop
    assert_valves_zero_from(log, run.summary["faults"][0]["tick"])
    assert_envelope(log, CFG["serial"])
