"""Fuzz of the run-log readers: corrupted or arbitrary CSV / Arrow files give a valid log or a LogError, never another error or a hang."""
import signal
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from hypothesis import HealthCheck, event, given, settings, strategies as st

from runlog.csvlog import write_csv
from runlog.reader import LogError, RunLog, read_log

ROOT = Path(__file__).resolve().parents[2]
SOURCE_LOG = ROOT / "tests" / "logs" / "sim-demo.arrows"
ROWS = 40
HANG_S = 5.0  # one read of a file this small takes milliseconds; this long is a hang
FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


class Hang(Exception):
    pass


@contextmanager
def hang_guard(seconds: float = HANG_S):
    def fire(signum, frame):
        raise Hang(f"read did not return within {seconds} s")

    previous = signal.signal(signal.SIGALRM, fire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def small_arrow_log() -> bytes:
    """The first ROWS ticks of a committed run log, as a complete Arrow IPC stream (schema metadata kept)."""
    with pa.OSFile(str(SOURCE_LOG), "rb") as source:
        table = pa.ipc.open_stream(source).read_all().slice(0, ROWS)
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, table.schema) as writer:
        for batch in table.to_batches(max_chunksize=10):
            writer.write_batch(batch)
    return sink.getvalue().to_pybytes()


@pytest.fixture(scope="module")
def seeds(tmp_path_factory) -> dict[str, bytes]:
    work = tmp_path_factory.mktemp("seeds")
    arrow = work / "small.arrows"
    arrow.write_bytes(small_arrow_log())
    log = read_log(arrow)
    assert log.n_ticks == ROWS and not log.truncated
    csv = write_csv(log, work / "small.csv")
    assert read_log(csv).n_ticks == ROWS
    return {"arrows": arrow.read_bytes(), "csv": Path(csv).read_bytes()}


def mutate(data: bytes, edits) -> bytes:
    """Apply (kind, position fraction, value) edits: flip a byte, delete a span, insert bytes, cut the tail."""
    out = bytearray(data)
    for kind, where, value in edits:
        if not out:
            break
        i = min(int(where * len(out)), len(out) - 1)
        if kind == "flip":
            out[i] ^= (value % 255) + 1
        elif kind == "delete":
            del out[i : i + 1 + value % 64]
        elif kind == "insert":
            out[i:i] = bytes([value % 256]) * (1 + value % 7)
        elif kind == "cut":
            del out[i:]
    return bytes(out)


EDITS = st.lists(st.tuples(st.sampled_from(["flip", "delete", "insert", "cut"]), st.floats(0, 1), st.integers(0, 2**16)),
                 min_size=1, max_size=6)
CSV_TEXT_EDITS = st.lists(st.tuples(st.integers(0, 200), st.sampled_from(["", "nan", "inf", "-1e300", "x", ",", "#", "1e-320", "\t", "0,0"])),
                          min_size=1, max_size=4)


def read_checked(path: Path) -> RunLog | None:
    """read_log under the hang guard: a RunLog whose columns are consistent, or None for a LogError."""
    try:
        with hang_guard():
            log = read_log(path)
    except LogError as exc:
        assert str(path) in str(exc)  # the message names the file
        event("LogError")
        return None
    event("valid log")
    lengths = {len(v) for v in log.data.values()}
    assert len(lengths) <= 1, "columns of different lengths"
    assert all(isinstance(v, np.ndarray) for v in log.data.values())
    return log


@FUZZ
@given(edits=EDITS)
def test_corrupted_arrow_log_is_a_log_or_a_log_error(seeds, tmp_path, edits):
    path = tmp_path / "run.arrows"
    path.write_bytes(mutate(seeds["arrows"], edits))
    log = read_checked(path)
    if log is not None:
        assert log.n_ticks <= ROWS


@FUZZ
@given(edits=EDITS)
def test_corrupted_csv_bytes_are_a_log_or_a_log_error(seeds, tmp_path, edits):
    path = tmp_path / "run.csv"
    path.write_bytes(mutate(seeds["csv"], edits))
    read_checked(path)


@FUZZ
@given(edits=CSV_TEXT_EDITS)
def test_csv_cells_replaced_by_odd_values_are_rejected_or_valid(seeds, tmp_path, edits):
    lines = seeds["csv"].decode().splitlines()
    for line_pick, value in edits:
        i = line_pick % len(lines)
        cells = lines[i].split(",")
        cells[line_pick % len(cells)] = value
        lines[i] = ",".join(cells)
    path = tmp_path / "run.csv"
    path.write_text("\n".join(lines) + "\n")
    log = read_checked(path)
    if log is not None:
        assert all(np.all(np.isfinite(log.column(f"{p}_{c}"))) for p in ("ref", "pos", "u") for c in log.cylinders)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=2048), suffix=st.sampled_from([".arrows", ".csv", ".log"]))
def test_arbitrary_bytes_are_a_log_error(tmp_path, data, suffix):
    path = tmp_path / f"junk{suffix}"
    path.write_bytes(data)
    assert read_checked(path) is None  # nothing random is a platformd log


def test_directory_without_logs_and_missing_file_are_log_errors(tmp_path):
    with pytest.raises(LogError, match="no run log in this directory"):
        read_log(tmp_path)
    with pytest.raises(LogError, match="no such file"):
        read_log(tmp_path / "nope.arrows")
