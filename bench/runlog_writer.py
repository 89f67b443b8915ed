"""Benchmark: run-log append() cost in the loop's process (paced at 100 Hz and flat out), close and finalisation time, bytes per second."""
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from runlog.ipc_file import FILE_HEAD
from runlog.reader import read_log
from runlog.schema import COLUMN_INDEX, TICK_COLUMNS
from runlog.writer import RunLogWriter

GOAL_APPEND_P99_US = 500.0  # 5 % of a 10 ms tick (a cold-cache numpy row copy alone is ~10-60 us on a loaded box)
GOAL_APPEND_MAX_US = 5000.0  # never half a tick, even for the hand-over of a full block
GOAL_FINALISE_10MIN_MS = 1000.0  # the closed stream -> IPC file, at close (after the loop), for a 10-minute log
RATE_HZ = 100.0
TEN_MINUTES_ROWS = int(600 * RATE_HZ)  # the flat-out run: a 10-minute log (random rows: incompressible, the worst case)


def measure(directory: Path, n_rows: int, paced: bool) -> dict:
    rng = np.random.default_rng(0)
    rows = rng.normal(size=(n_rows, len(TICK_COLUMNS)))
    rows[:, COLUMN_INDEX["tick"]] = np.arange(n_rows)
    writer = RunLogWriter(directory, {"rate_hz": RATE_HZ, "controller": "smc"})
    times_us = np.empty(n_rows)
    start = time.perf_counter()
    for k in range(n_rows):
        if paced:
            delay = start + k / RATE_HZ - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
        t0 = time.perf_counter_ns()
        writer.append(rows[k])
        times_us[k] = (time.perf_counter_ns() - t0) / 1000
    t0 = time.perf_counter()
    path = writer.close()
    close_ms = 1000 * (time.perf_counter() - t0)
    log = read_log(path)
    exact = log.n_ticks == n_rows and np.array_equal(log.column("tick"), rows[:, COLUMN_INDEX["tick"]])
    p50, p99 = np.percentile(times_us, [50, 99])
    with open(path, "rb") as f:
        ipc_file_format = f.read(len(FILE_HEAD)) == FILE_HEAD
    return {"rows": n_rows, "append_us_p50": round(float(p50), 2), "append_us_p99": round(float(p99), 2),
            "append_us_max": round(float(times_us.max()), 1), "close_ms": round(close_ms, 1),
            "finalise_ms": None if writer.finalise_ms is None else round(writer.finalise_ms, 1),
            "ipc_file_format": ipc_file_format, "file_mb": round(path.stat().st_size / 1e6, 2),
            "bytes_per_s_at_100hz": round(path.stat().st_size / (n_rows / RATE_HZ)), "read_back_exact": exact}


def baseline(n_rows: int) -> dict:
    """The same paced loop copying the row into a plain numpy block: what any append costs here."""
    rows = np.random.default_rng(0).normal(size=(n_rows, len(TICK_COLUMNS)))
    block = np.empty((50, len(TICK_COLUMNS)))
    times_us = np.empty(n_rows)
    start = time.perf_counter()
    for k in range(n_rows):
        delay = start + k / RATE_HZ - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        t0 = time.perf_counter_ns()
        block[k % 50] = rows[k]
        times_us[k] = (time.perf_counter_ns() - t0) / 1000
    p50, p99 = np.percentile(times_us, [50, 99])
    return {"rows": n_rows, "append_us_p50": round(float(p50), 2), "append_us_p99": round(float(p99), 2),
            "append_us_max": round(float(times_us.max()), 1), "close_ms": 0.0, "finalise_ms": 0.0,
            "ipc_file_format": False, "file_mb": 0.0, "bytes_per_s_at_100hz": 0, "read_back_exact": True}


def main() -> int:
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 5.0
    with tempfile.TemporaryDirectory() as tmp:
        print(f"runlog_writer: {seconds:g} s paced at {RATE_HZ:g} Hz, then {TEN_MINUTES_ROWS} rows (10 min) flat out ...",
              file=sys.stderr)
        paced = measure(Path(tmp) / "paced", int(seconds * RATE_HZ), paced=True)
        plain = baseline(int(seconds * RATE_HZ))
        flat = measure(Path(tmp) / "flat", TEN_MINUTES_ROWS, paced=False)
    print(f"{'mode':<10}{'rows':>7}{'p50 us':>9}{'p99 us':>9}{'max us':>9}{'close ms':>10}{'final. ms':>10}{'MB':>7}"
          f"{'B/s@100Hz':>11}  exact")
    for name, r in (("paced", paced), ("numpy-only", plain), ("flat-out", flat)):
        print(f"{name:<10}{r['rows']:>7}{r['append_us_p50']:>9}{r['append_us_p99']:>9}{r['append_us_max']:>9}"
              f"{r['close_ms']:>10}{str(r['finalise_ms']):>10}{r['file_mb']:>7}{r['bytes_per_s_at_100hz']:>11}"
              f"  {r['read_back_exact']}")
    finalised = all(r["ipc_file_format"] and r["finalise_ms"] is not None for r in (paced, flat))
    ok = (paced["append_us_p99"] < GOAL_APPEND_P99_US and paced["append_us_max"] < GOAL_APPEND_MAX_US
          and paced["read_back_exact"] and flat["read_back_exact"]
          and finalised and flat["finalise_ms"] < GOAL_FINALISE_10MIN_MS)
    print(json.dumps({"bench": "runlog_writer", "paced": paced, "numpy_copy_baseline": plain, "flat_out": flat,
                      "goal_append_p99_us": GOAL_APPEND_P99_US, "goal_append_max_us": GOAL_APPEND_MAX_US,
                      "goal_finalise_10min_ms": GOAL_FINALISE_10MIN_MS, "pass": bool(ok)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
