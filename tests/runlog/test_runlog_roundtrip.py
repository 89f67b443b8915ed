"""Run-log writer -> reader round trip: values bit-exact, metadata complete, directory picks the newest log."""
import os

import numpy as np
import pytest

from rig.config import parse_config
from runlog.reader import LogError, read_log
from runlog.schema import COLUMN_INDEX, TICK_COLUMNS, UNITS
from runlog.writer import RunLogWriter, open_run_log


def random_rows(n, seed=0):
    rng = np.random.default_rng(seed)
    rows = rng.normal(size=(n, len(TICK_COLUMNS))) * 10.0 ** rng.integers(-12, 6, size=(n, len(TICK_COLUMNS)))
    rows[:, COLUMN_INDEX["t"]] = np.arange(n) / 100.0
    rows[:, COLUMN_INDEX["tick"]] = np.arange(n)
    return rows


def write_log(directory, rows, **meta):
    writer = RunLogWriter(directory, {"rate_hz": 100.0, "controller": "p", "kp_v_per_m": 25.0, **meta})
    for row in rows:
        writer.append(row)
    return writer.close()


def test_rows_come_back_bit_exact_by_column_name(tmp_path):
    rows = random_rows(537)  # not a whole number of blocks: the partial last block must be written at close
    path = write_log(tmp_path, rows, signal="scm", scm_period_samples=400, operator={"name": "x"})
    log = read_log(path)
    assert log.n_ticks == 537 and not log.truncated
    assert log.columns == TICK_COLUMNS
    for j, name in enumerate(TICK_COLUMNS):
        assert np.array_equal(log.column(name), rows[:, j]), name
    assert np.array_equal(log.t, rows[:, 0])
    assert np.array_equal(log.ref(3), rows[:, COLUMN_INDEX["ref_3"]])
    assert np.array_equal(log.pos(6), rows[:, COLUMN_INDEX["pos_6"]])
    assert np.array_equal(log.u(1), rows[:, COLUMN_INDEX["u_1"]])
    assert log.cylinders == [1, 2, 3, 4, 5, 6]
    assert (log.rate_hz, log.controller, log.kp_v_per_m, log.command_delay_ticks) == (100.0, "p", 25.0, 1)
    assert log.metadata["signal"] == "scm" and log.metadata["scm_period_samples"] == 400
    assert log.metadata["operator"] == {"name": "x"}
    assert log.metadata["units"] == UNITS and log.metadata["columns"] == TICK_COLUMNS
    assert log.metadata["git_commit"] and log.metadata["software_version"] and log.metadata["start_time_utc"]


def test_config_metadata_is_the_config_as_loaded(tmp_path):
    cfg = parse_config('name = "bench"\n[controller]\nlaw = "p"\nkp_v_per_m = 30.0\n[logging]\ndir = "%s"\n' % tmp_path)
    writer = open_run_log(cfg, signal="scm")
    writer.append(random_rows(1)[0])
    log = read_log(writer.close())
    assert log.metadata["config"] == cfg.raw
    assert (log.controller, log.kp_v_per_m, log.metadata["rig_name"]) == ("p", 30.0, "bench")


def test_empty_run_is_a_readable_log_with_zero_ticks(tmp_path):
    log = read_log(write_log(tmp_path, []))
    assert log.n_ticks == 0 and log.t.shape == (0,)


def test_directory_reads_its_newest_log(tmp_path):
    old = write_log(tmp_path, random_rows(3))
    new = write_log(tmp_path, random_rows(5))
    assert old != new
    os.utime(old, (1, 1))
    assert read_log(tmp_path).path == new and read_log(tmp_path).n_ticks == 5
    (tmp_path / "exported.csv").write_text("t,ref_1,pos_1,u_1\n0,0,0,0\n0.01,0,0,0\n")
    assert read_log(tmp_path).path == new  # a run log wins over a newer CSV export beside it


def test_unknown_column_and_bad_files_are_user_errors(tmp_path):
    log = read_log(write_log(tmp_path, random_rows(2)))
    with pytest.raises(LogError, match="no column 'pos_7'"):
        log.column("pos_7")
    (tmp_path / "empty").mkdir()
    with pytest.raises(LogError, match="no run log in this directory"):
        read_log(tmp_path / "empty")
    junk = tmp_path / "junk.arrows"
    junk.write_bytes(b"\xff\xff\xff\xff\x10\x00\x00\x00garbage")
    with pytest.raises(LogError, match="junk.arrows: not a readable run log"):
        read_log(junk)


def test_file_cut_inside_a_batch_yields_the_complete_batches(tmp_path):
    rows = random_rows(300)
    path = write_log(tmp_path, rows)
    data = path.read_bytes()
    cut = tmp_path / "cut.arrows"
    cut.write_bytes(data[: len(data) * 2 // 3])
    log = read_log(cut)
    assert log.truncated and 0 < log.n_ticks < 300 and log.n_ticks % 50 == 0
    assert np.array_equal(log.column("tick"), np.arange(log.n_ticks))


def test_append_is_cheap(tmp_path):
    """Not a timing benchmark: a generous bound that catches an accidental per-row write or allocation."""
    import time

    writer = RunLogWriter(tmp_path, {"rate_hz": 100.0})
    row = np.zeros(len(TICK_COLUMNS))
    start = time.perf_counter()
    for _ in range(2000):
        writer.append(row)
    elapsed = time.perf_counter() - start
    writer.close()
    assert elapsed < 1.0


def test_export_to_parquet_keeps_every_column_and_the_metadata(tmp_path, capsys):
    import json

    import pyarrow.parquet as pq

    from controller.cli import main

    rows = random_rows(120)
    path = write_log(tmp_path / "runs", rows, signal="scm")
    assert main(["export", str(path), "--parquet", str(tmp_path / "out.parquet")]) == 0
    table = pq.read_table(tmp_path / "out.parquet")
    assert table.column_names == TICK_COLUMNS
    assert np.array_equal(table.column("s_4").to_numpy(), rows[:, COLUMN_INDEX["s_4"]])
    assert json.loads(table.schema.metadata[b"platformd"])["signal"] == "scm"


def test_metadata_that_is_not_json_is_a_user_error_and_leaves_no_file(tmp_path):
    from rig.errors import UserError

    with pytest.raises(UserError, match="cannot be stored as JSON"):
        RunLogWriter(tmp_path, {"rate_hz": 100.0, "handle": object()})
    with pytest.raises(UserError, match="controller must be one of"):
        RunLogWriter(tmp_path, {"rate_hz": 100.0, "controller": "fuzzy"})
    assert list(tmp_path.iterdir()) == []


def test_writer_process_dying_is_reported_at_close_and_the_loop_goes_on(tmp_path):
    import signal
    import time

    from runlog.writer import LogWriteError

    writer = RunLogWriter(tmp_path, {"rate_hz": 100.0})
    row = np.zeros(len(TICK_COLUMNS))
    for _ in range(120):
        writer.append(row)
    deadline = time.monotonic() + 10
    while read_log(writer.path).n_ticks < 100 and time.monotonic() < deadline:
        time.sleep(0.02)  # the two full blocks reach the file
    os.kill(writer._process.pid, signal.SIGKILL)
    writer._process.wait()
    for _ in range(500):
        writer.append(row)  # must neither raise nor block
    with pytest.raises(LogWriteError, match="writer process"):
        writer.close()
    assert read_log(writer.path).n_ticks == 100  # what was written before the kill stays readable


def test_a_log_is_readable_as_soon_as_it_is_opened(tmp_path):
    writer = RunLogWriter(tmp_path, {"rate_hz": 100.0, "controller": "pid"})
    early = read_log(writer.path)
    assert early.n_ticks == 0 and early.controller == "pid" and early.truncated
    writer.close()
