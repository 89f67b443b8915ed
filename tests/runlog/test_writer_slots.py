"""The loop side of the run-log writer reuses a shared block only after the writer process counted it written:
a stalled writer makes the loop buffer privately and lose nothing; a writer that died is noticed and reported."""
import os
import signal
import time

import numpy as np
import pytest

from runlog.reader import read_log
from runlog.writer import N_SLOTS, LogWriteError, RunLogWriter
from runlog.writer_process import CTL_WRITTEN
from tests.runlog.test_runlog_roundtrip import random_rows

META = {"rate_hz": 100.0, "controller": "p", "kp_v_per_m": 25.0}
BLOCK_S = 0.1  # 10 rows per block at 100 Hz


def test_a_stalled_writer_loses_no_row_and_the_order_holds(tmp_path):
    writer = RunLogWriter(tmp_path, META, block_s=BLOCK_S)
    rows = random_rows(10 * (3 * N_SLOTS) + 7)  # three times the shared slots while the writer is stopped
    os.kill(writer._process.pid, signal.SIGSTOP)
    try:
        for row in rows[: 10 * 3 * N_SLOTS]:
            writer.append(row)
        assert writer._backlog, "with the writer stopped, the loop must buffer full blocks privately"
        written_while_stopped = int(writer._ctl[CTL_WRITTEN])
    finally:
        os.kill(writer._process.pid, signal.SIGCONT)
    assert written_while_stopped < N_SLOTS
    for row in rows[10 * 3 * N_SLOTS:]:
        writer.append(row)
    path = writer.close()
    log = read_log(path)
    assert log.n_ticks == len(rows) and not log.truncated
    assert np.array_equal(log.column("tick"), rows[:, 1])
    assert np.array_equal(log.column("u_3"), rows[:, 44])


def test_slots_come_back_as_the_writer_counts_them(tmp_path):
    """Three rounds of the shared slots, each block waited for: the loop never runs out of slots (no backlog)."""
    writer = RunLogWriter(tmp_path, META, block_s=BLOCK_S)
    rows = random_rows(10 * 3 * N_SLOTS)
    for block in range(3 * N_SLOTS):
        for row in rows[10 * block: 10 * block + 10]:
            writer.append(row)
        deadline = time.monotonic() + 10
        while int(writer._ctl[CTL_WRITTEN]) <= block and time.monotonic() < deadline:
            time.sleep(0.002)
        assert int(writer._ctl[CTL_WRITTEN]) == block + 1
        assert not writer._backlog and writer._slot is not None
    log = read_log(writer.close())
    assert log.n_ticks == len(rows) and np.array_equal(log.column("tick"), rows[:, 1])


def test_a_writer_killed_mid_run_is_reported_at_close(tmp_path):
    writer = RunLogWriter(tmp_path, META, block_s=BLOCK_S)
    rows = random_rows(200)
    for row in rows[:50]:
        writer.append(row)
    writer._process.kill()
    writer._process.wait(10)
    for row in rows[50:]:
        writer.append(row)  # never raises in the loop
    with pytest.raises(LogWriteError, match="writer process"):
        writer.close()
