"""A closed run log is an Arrow IPC file that polars, DuckDB and pyarrow open lazily; a killed run's stays a stream."""
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from controller.job import run_offline
from controller.safety import State
from rig.config import load_config, merge_tables, parse_config
from runlog import ipc_file
from runlog.codes import tables_of
from runlog.reader import read_log
from runlog.schema import COLUMN_INDEX, SEGMENTS, TICK_COLUMNS, UNITS
from runlog.writer import RunLogWriter
from runlog.writer_process import arrow_schema, block_batch, write_options

ROOT = Path(__file__).resolve().parents[2]
SIM_TOML = ROOT / "config" / "sim.toml"
STREAM_HEAD = b"\xff\xff\xff\xff"  # an IPC stream starts with a continuation marker
ROWS_PER_BATCH = 50  # 0.5 s at 100 Hz (runlog.writer.BLOCK_S)


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory):
    """(log path, summary) of a fresh 1-second sim run of config/sim.toml, written by the real loop and writer."""
    base = load_config(SIM_TOML)
    cfg = parse_config(SIM_TOML.read_text(), base.source, merge_tables({}, {"trajectory": {"duration_s": 1.0}}))
    result = run_offline(cfg, log_dir=str(tmp_path_factory.mktemp("runs")))
    assert result.exit_code == 0
    return Path(result.log_path), result.summary


def test_closed_log_is_an_ipc_file_with_the_streams_batches_and_metadata(sim_run):
    path, summary = sim_run
    assert path.read_bytes()[:8] == ipc_file.FILE_HEAD
    assert not list(path.parent.glob(".*.finalising")), "no temporary is left beside the log"
    log = read_log(path)
    assert not log.truncated and log.n_ticks == summary["ticks"]
    with pa.OSFile(str(path), "rb") as f:
        reader = pa.ipc.open_file(f)
        lengths = [reader.get_batch(i).num_rows for i in range(reader.num_record_batches)]
        schema = reader.schema
    # the writer's batches, unchanged: the empty one that put the schema on disk, then one per half second
    assert reader.num_record_batches == 1 + math.ceil(log.n_ticks / ROWS_PER_BATCH)
    assert lengths[0] == 0 and set(lengths[1:-1]) <= {ROWS_PER_BATCH} and sum(lengths) == log.n_ticks
    metadata = json.loads(schema.metadata[b"platformd"])
    assert metadata == log.metadata and metadata["config"]["name"] == "sim"
    assert metadata["value_tables"] == tables_of(metadata) and metadata["value_tables"]["state"]["values"]["2"] == "RUNNING"
    assert schema.names == TICK_COLUMNS
    assert all(schema.field(name).metadata[b"unit"].decode() == UNITS.get(name, "") for name in TICK_COLUMNS)


def test_polars_scans_the_log_lazily(sim_run):
    import polars as pl

    path, _ = sim_run
    log = read_log(path)
    running = log.column("state") == State.RUNNING
    error = np.abs(log.ref(3) - log.pos(3))[running]
    lazy = (pl.scan_ipc(path).filter(pl.col("state") == int(State.RUNNING))
            .select(pl.len(), pl.col("pos_3").max(), (pl.col("ref_3") - pl.col("pos_3")).abs().max()))
    assert isinstance(lazy, pl.LazyFrame)
    assert lazy.collect().row(0) == (int(running.sum()), log.pos(3)[running].max(), error.max())
    assert running.sum() > 50
    times = pl.scan_ipc(path).select("t").collect()["t"].to_numpy()
    assert np.array_equal(times, log.t)


def test_duckdb_scans_the_log_as_a_pyarrow_dataset(sim_run):
    """DuckDB has no built-in Arrow IPC file reader (its extension is a download): it scans pyarrow's dataset, lazily."""
    import duckdb
    import pyarrow.dataset as ds

    path, _ = sim_run
    log = read_log(path)
    main = log.column("segment") == SEGMENTS["main"]
    run_log = ds.dataset(path, format="ipc")  # noqa: F841 - DuckDB finds it by name
    rows, mean_u3, max_s1 = duckdb.sql("SELECT count(*), avg(u_3), max(s_1) FROM run_log WHERE segment = 2").fetchall()[0]
    assert rows == int(main.sum()) > 0
    assert mean_u3 == pytest.approx(log.u(3)[main].mean(), rel=1e-12, abs=1e-15)
    assert max_s1 == log.column("s_1")[main].max()


def write_stream(path: Path, rows: np.ndarray, close: bool = True, per_batch: int = ROWS_PER_BATCH) -> list:
    """A stream as the writer process writes one (schema with an empty batch, then 50-row batches); its batches."""
    schema = arrow_schema(json.dumps({"rate_hz": 100.0, "value_tables": {"x": {"kind": "enum"}}}))
    batches = [block_batch(rows[:0], schema)] + [block_batch(rows[i:i + per_batch], schema)
                                                for i in range(0, len(rows), per_batch)]
    sink = pa.OSFile(str(path), "wb")
    writer = pa.ipc.new_stream(sink, schema, options=write_options())
    for batch in batches:
        writer.write_batch(batch)
    if close:
        writer.close()
    sink.close()
    return batches


def random_rows(n: int) -> np.ndarray:
    rows = np.random.default_rng(1).normal(size=(n, len(TICK_COLUMNS)))
    rows[:, COLUMN_INDEX["tick"]] = np.arange(n)
    return rows


@pytest.mark.parametrize("n_rows, per_batch", [(237, ROWS_PER_BATCH), (1500, 1)])  # 1500 batches: a long log's footer
def test_finalised_file_is_the_stream_behind_the_magic_and_what_pyarrow_writes(tmp_path, n_rows, per_batch):
    path = tmp_path / "run.arrows"
    batches = write_stream(path, random_rows(n_rows), per_batch=per_batch)
    stream = path.read_bytes()
    assert ipc_file.finalise_stream(path) == len(batches)
    finished = path.read_bytes()
    assert finished[8:8 + len(stream)] == stream  # every batch byte for byte, not re-encoded
    reference = pa.BufferOutputStream()
    with pa.ipc.new_file(reference, batches[0].schema, options=write_options()) as writer:
        for batch in batches:
            writer.write_batch(batch)
    assert finished == reference.getvalue().to_pybytes()  # pyarrow's own file writer gives the same bytes
    assert list(tmp_path.iterdir()) == [path]


def test_failed_finalisation_leaves_the_stream_as_it_was(tmp_path, monkeypatch):
    path = tmp_path / "run.arrows"
    write_stream(path, random_rows(120))
    stream = path.read_bytes()

    def broken_check(*_):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(ipc_file, "check_file", broken_check)
    with pytest.raises(OSError, match="No space left"):
        ipc_file.finalise_stream(path)
    assert path.read_bytes() == stream and list(tmp_path.iterdir()) == [path]
    unclosed = tmp_path / "unclosed.arrows"
    write_stream(unclosed, random_rows(120), close=False)  # no end-of-stream marker: the run did not close it
    before = unclosed.read_bytes()
    with pytest.raises(ipc_file.FinaliseError, match="not a closed IPC stream"):
        ipc_file.finalise_stream(unclosed)
    assert unclosed.read_bytes() == before


def test_log_is_a_stream_while_written_and_a_file_once_closed(tmp_path):
    rows = random_rows(160)
    writer = RunLogWriter(tmp_path, {"rate_hz": 100.0, "controller": "smc"})
    for row in rows:
        writer.append(row)
    deadline = time.monotonic() + 10
    while read_log(writer.path).n_ticks < 150 and time.monotonic() < deadline:
        time.sleep(0.02)
    assert writer.path.read_bytes()[:4] == STREAM_HEAD  # during the run: the crash-safe stream
    assert writer.finalise_ms is None
    path = writer.close()
    assert path.read_bytes()[:8] == ipc_file.FILE_HEAD and writer.finalise_ms is not None and writer.finalise_ms > 0
    log = read_log(path)
    assert not log.truncated and np.array_equal(log.column("s_2"), rows[:, COLUMN_INDEX["s_2"]])


def test_a_finalisation_that_cannot_be_done_leaves_a_complete_stream(tmp_path):
    writer = RunLogWriter(tmp_path, {"rate_hz": 100.0})
    blocker = ipc_file.finalising_path(writer.path)
    blocker.mkdir()  # the temporary cannot be created: finalisation fails after the stream was closed
    rows = random_rows(70)
    for row in rows:
        writer.append(row)
    path = writer.close()  # not an error: the log is whole, only not in the file format
    assert writer.finalise_ms is None and path.read_bytes()[:4] == STREAM_HEAD and blocker.is_dir()
    log = read_log(path)
    assert not log.truncated and np.array_equal(log.column("tick"), np.arange(70))


def test_cut_ipc_file_reads_as_the_stream_inside_it(sim_run, tmp_path):
    path, _ = sim_run
    data = path.read_bytes()
    full = read_log(path)
    no_footer = tmp_path / "no-footer.arrows"
    no_footer.write_bytes(data[:-10])  # the footer's length and closing magic are gone
    log = read_log(no_footer)
    assert log.truncated and log.n_ticks == full.n_ticks
    assert np.array_equal(log.column("u_4"), full.column("u_4")) and log.metadata == full.metadata
    cut = tmp_path / "cut.arrows"
    cut.write_bytes(data[: len(data) // 2])
    log = read_log(cut)
    assert log.truncated and 0 < log.n_ticks < full.n_ticks and log.n_ticks % ROWS_PER_BATCH == 0
    assert np.array_equal(log.column("pos_1"), full.column("pos_1")[: log.n_ticks])


KILLED_LOOP = r"""
import sys, time
import numpy as np
from runlog.schema import TICK_COLUMNS
from runlog.writer import RunLogWriter
w = RunLogWriter(sys.argv[1], {"rate_hz": 100.0})
print(w.path, flush=True)
row = np.zeros(len(TICK_COLUMNS))
for k in range(100000):
    row[1] = k
    w.append(row)
    if k == 120:
        print("appended", flush=True)
    time.sleep(0.002)
"""


def test_killed_run_leaves_a_stream_that_the_reader_reads(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-c", KILLED_LOOP, str(tmp_path)], stdout=subprocess.PIPE, text=True, env=env)
    path = Path(proc.stdout.readline().strip())
    assert proc.stdout.readline().strip() == "appended"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    deadline = time.monotonic() + 20
    while read_log(path).n_ticks < 121 and time.monotonic() < deadline:
        time.sleep(0.05)  # the writer process saves the block being filled, then exits without finalising
    time.sleep(0.2)
    log = read_log(path)
    assert path.read_bytes()[:4] == STREAM_HEAD and log.truncated and log.n_ticks >= 121
    assert np.array_equal(log.column("tick"), np.arange(log.n_ticks))
    assert not list(tmp_path.glob(".*.finalising"))


def test_damaged_ipc_file_is_a_log_error_or_its_readable_batches(tmp_path):
    """Bytes overwritten anywhere (footer, schema, a batch): never a traceback, only LogError or the batches that read."""
    from runlog.reader import LogError

    source = tmp_path / "source.arrows"
    write_stream(source, random_rows(120))
    ipc_file.finalise_stream(source)
    data = source.read_bytes()
    rng = np.random.default_rng(2)
    outcomes = set()
    for position in [*range(0, 64, 3), *rng.integers(64, len(data), 40), *range(len(data) - 64, len(data), 3)]:
        damaged = bytearray(data)
        damaged[position: position + 4] = rng.integers(0, 256, 4, dtype=np.uint8).tobytes()
        path = tmp_path / "damaged.arrows"
        path.write_bytes(bytes(damaged[: len(data)]))
        try:
            outcomes.add("read" if read_log(path).n_ticks <= 120 else "too many rows")
        except LogError as exc:
            assert "damaged.arrows" in str(exc)
            outcomes.add("LogError")
    assert "too many rows" not in outcomes and "LogError" in outcomes
