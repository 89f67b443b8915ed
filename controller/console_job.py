"""The job the console starts on request: `platformd --config C` as a separate process, its exit code and output tail."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

OUTPUT_TAIL_BYTES = 4000


class JobRunner:
    """Starts at most one job process at a time and remembers how the last one ended (exit code, summary)."""

    def __init__(self, config_path: str, extra_args: tuple[str, ...] = ()):
        self.config_path = config_path
        self.extra_args = tuple(extra_args)
        self.workdir = Path(tempfile.mkdtemp(prefix="platformd-console-"))
        self.lock = threading.Lock()
        self.process: subprocess.Popen | None = None
        self.runs = 0
        self.started_utc: float | None = None
        self.exit_code: int | None = None
        self.summary: dict | None = None

    def close(self) -> None:
        """Forget the output files (a job still running goes on: it is its own process)."""
        shutil.rmtree(self.workdir, ignore_errors=True)

    def running(self) -> bool:
        with self.lock:
            return self.process is not None and self.process.poll() is None

    def start(self) -> int:
        """Spawn the job; returns its pid. The caller has checked that no job of this config runs."""
        with self.lock:
            if self.process is not None and self.process.poll() is None:
                raise RuntimeError("a job started from this console is still running")
            self.runs += 1
            summary = self.workdir / f"summary-{self.runs}.json"
            output = open(self.workdir / f"output-{self.runs}.txt", "wb")
            command = [sys.executable, "-m", "controller.cli", "--config", self.config_path,
                       "--summary-json", str(summary), *self.extra_args]
            try:
                self.process = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=output,
                                                stderr=subprocess.STDOUT, start_new_session=True)
            finally:
                output.close()
            self.started_utc, self.exit_code, self.summary = time.time(), None, None
            process = self.process
        threading.Thread(target=self._reap, args=(process, summary), name="console-job-reaper", daemon=True).start()
        return process.pid

    def _reap(self, process: subprocess.Popen, summary: Path) -> None:
        code = process.wait()
        parsed = None
        try:
            parsed = json.loads(summary.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            pass
        with self.lock:
            if process is self.process:
                self.exit_code, self.summary = code, parsed

    def output_tail(self) -> str:
        path = self.workdir / f"output-{self.runs}.txt"
        try:
            with open(path, "rb") as f:
                f.seek(max(0, os.path.getsize(path) - OUTPUT_TAIL_BYTES))
                return f.read().decode("utf-8", "replace")
        except OSError:
            return ""

    def describe(self) -> dict | None:
        """The job this console started last: pid, running or exit code, final state and log from its summary."""
        with self.lock:
            process, code, summary = self.process, self.exit_code, self.summary
        if process is None:
            return None
        out = {"pid": process.pid, "running": code is None and process.poll() is None, "exit_code": code,
               "started_utc": self.started_utc}
        if summary:
            out.update({key: summary.get(key) for key in ("final_state", "log_path", "faults", "ticks")})
        if code is not None:
            out["output_tail"] = self.output_tail()
        return out
