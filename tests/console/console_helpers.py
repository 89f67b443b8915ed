"""Test helpers for the console: a fake job speaking the channel spec, an in-process console, HTTP calls, sim configs."""
from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np

from runlog.codes import value_tables
from runlog.schema import COLUMN_INDEX, TICK_COLUMNS

REPO = Path(__file__).resolve().parents[2]
TOKEN = "test-token-1234567890"


class FakeJob:
    """The job side of the loop <-> console channel, written from the spec (not from controller.telemetry):
    job.json in the endpoint directory, b"R" + float64 rows and b"S" + JSON to console.sock, command.sock bound."""

    def __init__(self, directory: Path, config_path: str, dt_s: float = 0.01):
        self.directory = directory
        directory.mkdir(parents=True, exist_ok=True, mode=0o700)
        self.commands = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.commands.bind(str(directory / "command.sock"))
        self.commands.settimeout(2.0)
        self.out = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        tables = {column: table["values"] for column, table in value_tables().items()}
        job = {"pid": os.getpid(), "config": config_path, "dt_s": dt_s, "columns": TICK_COLUMNS,
               "value_tables": tables, "boards": [1, 2, 3], "started_utc": "2026-12-18T00:00:00Z"}
        tmp = directory / ".job.json.tmp"
        tmp.write_text(json.dumps(job))
        os.replace(tmp, directory / "job.json")
        self.dropped = 0

    def _send(self, data: bytes) -> None:
        try:
            self.out.sendto(data, socket.MSG_DONTWAIT, str(self.directory / "console.sock"))
        except OSError:
            self.dropped += 1

    def row(self, tick: int, state: int = 2, **values) -> np.ndarray:
        row = np.zeros(len(TICK_COLUMNS))
        row[COLUMN_INDEX["t"]], row[COLUMN_INDEX["tick"]], row[COLUMN_INDEX["state"]] = tick * 0.01, tick, state
        for i in range(1, 7):
            row[COLUMN_INDEX[f"pos_{i}"]] = row[COLUMN_INDEX[f"ref_{i}"]] = 0.15
        for name, value in values.items():
            row[COLUMN_INDEX[name]] = value
        return row

    def send_row(self, row: np.ndarray) -> None:
        """One row, paced like a 500 Hz loop (the console's socket queues only ~10 datagrams)."""
        self._send(b"R" + np.asarray(row, "<f8").tobytes())
        time.sleep(0.002)

    def send_status(self, status: dict) -> None:
        self._send(b"S" + json.dumps(status).encode())

    def next_command(self) -> dict:
        return json.loads(self.commands.recv(512))

    def close(self) -> None:
        self.commands.close()
        self.out.close()
        for name in ("job.json", "command.sock"):
            (self.directory / name).unlink(missing_ok=True)


def http(url: str, method: str = "GET", headers: dict | None = None, body: dict | None = None):
    """(status code, parsed JSON body) of one request; HTTP errors are answers too."""
    data = json.dumps(body if body is not None else {}).encode() if method == "POST" else None
    request = urllib.request.Request(url, data=data, method=method, headers=headers or {})
    try:
        with urllib.request.urlopen(request, timeout=10) as response:
            return response.status, json.loads(response.read() or b"null")
    except urllib.error.HTTPError as exc:
        return exc.code, json.loads(exc.read() or b"null")


def wait_for(predicate, timeout_s: float, what: str, poll_s: float = 0.05):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(poll_s)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


class InProcessConsole:
    """A ConsoleServer + LiveFeed on a free port, serving in a thread (for the API tests)."""

    def __init__(self, config_path: Path, listen: str = "127.0.0.1", on_row=None):
        from controller.console_feed import LiveFeed
        from controller.console_job import JobRunner
        from controller.console_server import ConsoleServer
        from controller.telemetry import ConsoleLink
        from rig.config import load_config
        from rig.kinematics import Geometry

        cfg = load_config(config_path)
        self.link = ConsoleLink(config_path)
        self.link.bind()
        self.feed = LiveFeed(self.link, on_row=on_row)
        self.runner = JobRunner(str(config_path))
        self.server = ConsoleServer((listen, 0), token=TOKEN, feed=self.feed, runner=self.runner,
                                    geometry=Geometry.from_config(cfg), config_path=str(config_path),
                                    log_dir=Path(cfg.logging.dir))
        self.base = f"http://127.0.0.1:{self.server.port}"
        self.thread = threading.Thread(target=self.server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)

    def __enter__(self) -> "InProcessConsole":
        self.feed.start()
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.server.shutdown()
        self.server.server_close()
        self.feed.close()
        self.runner.close()

    def status(self) -> dict:
        return http(self.base + "/api/status")[1]


def sim_config(directory: Path, trajectory_s: float = 30.0) -> Path:
    """config/sim.toml with its logs in `directory` and a trajectory long enough to be stopped by hand."""
    text = (REPO / "config" / "sim.toml").read_text()
    text = text.replace('dir = "runs"', f'dir = "{directory / "runs"}"')
    text = re.sub(r"(\[trajectory\][^\[]*?duration_s = )[0-9.]+", rf"\g<1>{trajectory_s}", text)
    path = directory / "sim.toml"
    path.write_text(text)
    return path


def start_console_process(config_path: Path, *extra: str) -> tuple[subprocess.Popen, str]:
    """`platformd console --config C --port 0 --token TOKEN ...` and the URL of its first stdout line."""
    process = subprocess.Popen([sys.executable, "-m", "controller.cli", "console", "--config", str(config_path),
                                "--port", "0", "--token", TOKEN, *extra],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=config_path.parent)
    first = process.stdout.readline().strip()
    match = re.fullmatch(r"console: (http://127\.0\.0\.1:\d+)/\?token=(\S+)", first)
    if not match:
        process.kill()
        raise AssertionError(f"first line {first!r}; stderr: {process.stderr.read()}")
    return process, match.group(1)


def stop_console_process(process: subprocess.Popen, base: str) -> None:
    """End the console and, should a test have failed mid-run, the job it started (its own session: not ended with it)."""
    try:
        runner = http(base + "/api/status")[1].get("runner") or {}
    except OSError:
        runner = {}
    process.terminate()
    process.wait(timeout=10)
    if runner.get("running"):
        try:
            os.kill(runner["pid"], 9)
        except ProcessLookupError:
            pass
