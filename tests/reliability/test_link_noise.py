"""End to end over HIL CAN (issue 13, D6): a noisy slcan adapter line is counted and ridden through by the unchanged host CLI."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from fault_checks import link_totals  # noqa: E402
from hil_runs import check_noise_run, describe, hil_run_with_retry  # noqa: E402


def test_slcan_noise_lines_are_counted_and_ridden_through(tmp_path):
    # short lines, non-hex data and 0xFF bytes before about 2 % of the boards' frames
    run = hil_run_with_retry("can", tmp_path, {"garbage_rate": 0.02, "seed": 11}, expect_faults=[])
    assert "Traceback" not in run.host_err, describe(run)  # old code: IndexError / ValueError out of exchange()
    check_noise_run(run, "can")
    link = run.summary["link"]
    assert all(entry["disconnects"] == 0 for entry in link.values()), describe(run)  # old code: 0xFF = adapter gone
    assert link["board1"]["bus_undecodable_frames"] > 0, describe(run)
    assert link_totals(run.summary, "crc_errors") >= link["board1"]["bus_undecodable_frames"]
