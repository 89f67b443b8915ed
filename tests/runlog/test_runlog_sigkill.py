"""A run killed with SIGKILL mid-run leaves a log readable up to at most the last second."""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from runlog.reader import read_log

RATE_HZ = 100.0
LOOP = r"""
import sys, time
import numpy as np
from runlog.schema import TICK_COLUMNS
from runlog.writer import RunLogWriter
w = RunLogWriter(sys.argv[1], {"rate_hz": %r, "controller": "smc"})
print("writer", w._process.pid, w.path, flush=True)
row = np.zeros(len(TICK_COLUMNS))
k = 0
while True:
    row[0], row[1] = k / %r, k
    w.append(row)
    k += 1
    print("appended", k, flush=True)
    time.sleep(1.0 / %r)  # paced like the loop
""" % (RATE_HZ, RATE_HZ, RATE_HZ)


def start_loop(directory):
    root = Path(__file__).resolve().parents[2]
    env = dict(os.environ, PYTHONPATH=str(root))
    proc = subprocess.Popen([sys.executable, "-c", LOOP, str(directory)], stdout=subprocess.PIPE, text=True, env=env)
    _, writer_pid, path = proc.stdout.readline().split()
    return proc, int(writer_pid), Path(path)


def kill_after(proc, n_rows):
    """SIGKILL the loop once it has appended at least n_rows; return how many it had appended."""
    appended = 0
    while appended < n_rows:
        appended = int(proc.stdout.readline().split()[1])
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    for line in proc.stdout:  # rows appended after the last line read
        appended = int(line.split()[1])
    return appended


def wait_gone(pid, timeout_s=20.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
            if "State:\tZ" in Path(f"/proc/{pid}/status").read_text():
                return True  # exited; an init that does not reap leaves a zombie
        except (ProcessLookupError, FileNotFoundError):
            return True
        time.sleep(0.02)
    return False


def test_loop_killed_writer_saves_every_row(tmp_path):
    proc, writer_pid, path = start_loop(tmp_path)
    appended = kill_after(proc, 130)
    assert wait_gone(writer_pid), "the writer process must exit when the loop dies"
    log = read_log(path)
    assert log.truncated  # no end-of-stream marker: the run did not close its log
    assert appended <= log.n_ticks <= appended + 1  # +1: killed between append() and the print
    assert np.array_equal(log.column("tick"), np.arange(log.n_ticks))


def test_loop_and_writer_killed_lose_less_than_a_second(tmp_path):
    proc, writer_pid, path = start_loop(tmp_path)
    appended = 0
    while appended < 180:
        appended = int(proc.stdout.readline().split()[1])
    os.kill(writer_pid, signal.SIGKILL)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    wait_gone(writer_pid)
    log = read_log(path)
    assert appended - RATE_HZ <= log.n_ticks <= appended + 1
    assert log.metadata["controller"] == "smc"
    assert np.array_equal(log.column("tick"), np.arange(log.n_ticks))
