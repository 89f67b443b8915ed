"""Benchmark: seconds to export a 10-minute 100 Hz run log (the committed sim demo, repeated) to each format."""
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from runlog import csvlog, export_mat, export_mcap, export_parquet
from runlog.reader import RunLog, read_log

ROOT = Path(__file__).resolve().parents[1]
MINUTES = 10.0
GOAL_S = 60.0  # each format of a 10-minute run within a minute, on the shared 2-core dev box
WRITERS = {"csv": csvlog.write_csv, "parquet": export_parquet.write_parquet, "mcap": export_mcap.write_mcap,
           "mat": export_mat.write_mat}


def long_log(minutes: float) -> RunLog:
    demo = read_log(ROOT / "tests" / "logs" / "sim-demo.arrows")
    repeats = int(np.ceil(minutes * 60 * demo.rate_hz / demo.n_ticks))
    data = {name: np.tile(values, repeats) for name, values in demo.data.items()}
    data["t"] = np.arange(len(data["t"])) / demo.rate_hz
    data["tick"] = np.arange(len(data["t"])).astype(float)
    return RunLog(path=demo.path, data=data, metadata=demo.metadata)


def main() -> int:
    log = long_log(MINUTES)
    seconds, sizes = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, write in WRITERS.items():
            out = Path(tmp) / f"run.{name}"
            start = time.perf_counter()
            write(log, out)
            seconds[name] = round(time.perf_counter() - start, 2)
            sizes[name] = out.stat().st_size
            print(f"{name:<8} {log.n_ticks} ticks  {seconds[name]:>7.2f} s  {sizes[name] / 1e6:>7.1f} MB")
    ok = all(s < GOAL_S for s in seconds.values())
    print(json.dumps({"bench": "export_formats", "ticks": log.n_ticks, "seconds": seconds, "bytes": sizes,
                      "goal_s_each": GOAL_S, "pass": bool(ok)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
