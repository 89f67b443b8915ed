"""Run-log writer: the loop copies rows into shared-memory blocks; a separate process writes them as an Arrow IPC stream."""
from __future__ import annotations

import mmap
import os
import select
import socket
import subprocess
import sys
import time
from collections import deque
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import structlog

from hal.transports import raw_traffic_suffix
from rig.errors import RuntimeFault, UserError
from runlog import metadata as run_metadata
from runlog.ipc_file import finalising_path
from runlog.schema import TICK_COLUMNS
from runlog.writer_process import (CTL_ALERT, CTL_ROWS, CTL_SLOT, CTL_WRITTEN, DONE, FAILED, FINISH, MESSAGE_MAX, MSG,
                                   NOT_FINALISED, READY, TEXT_KINDS, UNFINALISED, shared_size, shared_views)

LOG_SUFFIX = ".arrows"  # Arrow IPC: a stream while the run writes it, the IPC file format once it is closed
BLOCK_S = 0.5  # a full block goes to disk every BLOCK_S: a SIGKILL loses less than that
N_SLOTS = 16  # shared blocks in flight: the writer process may stall N_SLOTS * BLOCK_S before the loop buffers privately
READY_TIMEOUT_S = 30.0
CLOSE_TIMEOUT_S = 60.0
FINALISE_BUDGET_S_PER_ROW = 20e-6  # added to the close timeout: 4x the measured ~5 us per row (bench/runlog_writer.py)
PACKAGE_ROOT = Path(__file__).resolve().parent.parent

log = structlog.get_logger("runlog.writer")


class LogWriteError(RuntimeFault):
    """The writer process failed (disk full, killed): the run log is incomplete."""


class RunLogWriter:
    """Open a new run log in `directory`; `append(row)` once per tick (non-blocking), `close()` at the end."""

    def __init__(self, directory: str | Path, metadata: dict, *, block_s: float = BLOCK_S):
        self.metadata = run_metadata.complete(metadata)
        metadata_json = run_metadata.to_json(self.metadata)  # before the file exists: bad metadata leaves none
        self.path = new_log_path(Path(directory), self.metadata["start_time_utc"])
        self._width = len(TICK_COLUMNS)
        self._rows_per_block = max(1, int(round(float(self.metadata["rate_hz"]) * block_s)))
        self._start_process(metadata_json)
        self._free = list(range(1, N_SLOTS))
        self._in_flight: deque[int] = deque()  # slots handed to the writer, oldest first
        self._reclaimed = 0  # of the writer's CTL_WRITTEN count, how many slots are back in _free
        self._backlog: list[np.ndarray] = []  # full private blocks waiting for a free slot (writer stalled)
        self._slot: int | None = 0
        self._block = self._slots[0]
        self._n = 0
        self.n_rows = 0
        self._closed = False
        self._warned_behind = False
        self.finalise_ms: float | None = None  # after close(): the time taken to finalise the IPC file, None if not

    # --- the loop side --------------------------------------------------------------------------

    def append(self, row: np.ndarray) -> None:
        """Copy one tick's row (float64, order of TICK_COLUMNS) into the current block; never blocks."""
        self._block[self._n] = row
        self._n += 1
        self.n_rows += 1
        if self._slot is not None:
            self._ctl[CTL_ROWS] = self._n
        if self._n == self._rows_per_block:
            self._hand_over_block()

    def close(self) -> Path:
        """Write the rows still held, wait for the writer process to finish and finalise the file, return its path."""
        if self._closed:
            return self.path
        self._closed = True
        if self._n:
            self._hand_over_block()
        self._flush_backlog_blocking()
        self._send(FINISH, 0)
        finalise_us = self._wait_for(DONE, CLOSE_TIMEOUT_S + FINALISE_BUDGET_S_PER_ROW * self.n_rows)
        if finalise_us is not None and finalise_us != NOT_FINALISED:
            self.finalise_ms = finalise_us / 1000.0
        try:
            self._process.wait(timeout=CLOSE_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self._note_failure("writer process did not exit")
            self._process.kill()
        self._sock.close()
        if self._failure:
            finalising_path(self.path).unlink(missing_ok=True)  # a writer that died finalising: the stream stays
            raise LogWriteError(f"run log {self.path}: {self._failure}")
        return self.path

    def __enter__(self) -> "RunLogWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _hand_over_block(self) -> None:
        self._check_writer()
        if self._failure is not None:  # the writer is gone: drop the rows rather than pile them up in the loop
            self._n = 0
            return
        if self._slot is None:
            self._backlog.append(self._block[: self._n].copy())
        else:
            self._send(self._slot, self._n)
        self._move_backlog_to_free_slots()
        self._next_block()

    def _next_block(self) -> None:
        self._n = 0
        if self._free and not self._backlog:
            self._slot = self._free.pop()
            self._ctl[CTL_SLOT], self._ctl[CTL_ROWS] = self._slot, 0
            self._block = self._slots[self._slot]
        else:
            if not self._warned_behind:
                self._warned_behind = True
                log.warning("run_log_writer_behind", path=str(self.path), buffered_in_loop=True)
            self._slot = None
            self._ctl[CTL_SLOT], self._ctl[CTL_ROWS] = -1, 0
            self._block = np.empty((self._rows_per_block, self._width))

    def _move_backlog_to_free_slots(self) -> None:
        while self._backlog and self._free:
            block = self._backlog.pop(0)
            slot = self._free.pop()
            self._slots[slot][: len(block)] = block
            self._send(slot, len(block))

    def _flush_backlog_blocking(self) -> None:
        deadline = time.monotonic() + CLOSE_TIMEOUT_S
        while self._backlog and self._failure is None and time.monotonic() < deadline:
            self._check_writer()
            self._move_backlog_to_free_slots()
            if self._backlog:
                time.sleep(0.01)

    def _check_writer(self) -> None:
        """Slots the writer has written are free again; a FAILED reason is read when the writer raised its alert.

        Shared memory only, no system call (one block hand-over every BLOCK_S would otherwise pay two
        recv() calls in a tick, visible in the loop's p99). A writer that died is noticed at the next send.
        """
        written = int(self._ctl[CTL_WRITTEN])
        while self._reclaimed < written and self._in_flight:
            self._free.append(self._in_flight.popleft())
            self._reclaimed += 1
        if self._ctl[CTL_ALERT]:
            self._drain_messages()

    # --- the socket to the writer process ------------------------------------------------------

    def _send(self, slot: int, n_rows: int) -> None:
        try:
            self._sock.send(MSG.pack(slot, n_rows))
        except OSError as exc:  # includes a full socket buffer: the writer is hopelessly behind or gone
            self._drain_messages()  # its own reason first, if it sent one before it went
            self._note_failure(f"writer process not reachable ({exc})")
            return
        if slot != FINISH:
            self._in_flight.append(slot)

    def _receive(self, timeout: float) -> tuple[int, int] | None:
        """One message from the writer, or None if none arrived within `timeout`; EOF -> failure noted."""
        if timeout > 0 and not select.select([self._sock], [], [], timeout)[0]:
            return None
        try:
            data = self._sock.recv(MESSAGE_MAX)  # non-blocking socket: no select() on the loop's path
        except BlockingIOError:
            return None
        except OSError as exc:
            data, reason = b"", str(exc)
        else:
            reason = f"exit code {self._process.poll()}"
        if not data:
            self._note_failure(f"writer process exited early ({reason})")
            return None
        kind, value = MSG.unpack(data[: MSG.size])
        return (kind, data[MSG.size:]) if kind in TEXT_KINDS else (kind, value)

    def _drain_messages(self, timeout: float = 0.0) -> None:
        while self._failure is None and (message := self._receive(timeout)) is not None:
            self._handle(*message)
            timeout = 0.0

    def _handle(self, kind: int, value) -> None:
        if kind == FAILED:
            self._note_failure(value.decode(errors="replace") if isinstance(value, bytes) else "writer process failed")
        elif kind == UNFINALISED:  # the log is a complete stream, readable as one; only the IPC file footer is missing
            log.warning("run_log_not_finalised", path=str(self.path), reason=value.decode(errors="replace"))

    def _wait_for(self, wanted: int, timeout_s: float) -> int | None:
        """The value of the `wanted` message, or None (failure noted) if it did not come within timeout_s."""
        deadline = time.monotonic() + timeout_s
        while self._failure is None and time.monotonic() < deadline:
            message = self._receive(0.05)
            if message is None:
                continue
            if message[0] == wanted:
                return message[1]
            self._handle(*message)
        if self._failure is None:
            self._note_failure(f"writer process did not answer within {timeout_s:.0f} s")
        return None

    def _note_failure(self, message: str) -> None:
        if self._failure is None:
            self._failure = message
            log.error("run_log_writer_failed", path=str(self.path), reason=message)

    # --- start-up -------------------------------------------------------------------------------

    def _start_process(self, metadata_json: str) -> None:
        """Shared memory (memfd) and a packet socket to a fresh interpreter running runlog.writer_process."""
        shape = (N_SLOTS, self._rows_per_block, self._width)
        shm_fd = os.memfd_create("platformd-runlog")
        os.ftruncate(shm_fd, shared_size(shape))
        self._shared = mmap.mmap(shm_fd, shared_size(shape))
        self._ctl, self._slots = shared_views(self._shared, shape)
        self._ctl[:] = 0
        self._sock, child_sock = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self._sock.setblocking(False)
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(PACKAGE_ROOT), os.environ.get("PYTHONPATH")])))
        command = [sys.executable, "-m", "runlog.writer_process", str(self.path), str(shm_fd), str(child_sock.fileno()),
                   *map(str, shape)]
        self._process = subprocess.Popen(command, stdin=subprocess.PIPE, pass_fds=(shm_fd, child_sock.fileno()), env=env)
        os.close(shm_fd)
        child_sock.close()
        self._failure = None
        try:
            self._process.stdin.write(metadata_json.encode())
            self._process.stdin.close()
        except OSError as exc:
            self._note_failure(f"cannot hand the metadata over ({exc})")
        self._wait_for(READY, READY_TIMEOUT_S)
        if self._failure:
            self._process.kill()
            self.path.unlink(missing_ok=True)
            raise LogWriteError(f"cannot start the run log writer for {self.path}: {self._failure}")


def new_log_path(directory: Path, start_time_utc: str) -> Path:
    """Create (exclusively) and return a new empty log file named after the start time."""
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"run log directory {directory}: cannot create it ({exc.strerror})") from None
    stamp = datetime.fromisoformat(start_time_utc).astimezone(timezone.utc).strftime("%Y%m%dT%H%M%S")
    for attempt in range(1000):
        suffix = f"-{attempt}" if attempt else ""
        path = directory / f"run-{stamp}Z{suffix}{LOG_SUFFIX}"
        try:
            os.close(os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644))
            return path
        except FileExistsError:
            continue
        except OSError as exc:
            raise UserError(f"run log directory {directory}: cannot write in it ({exc.strerror})") from None
    raise UserError(f"run log directory {directory}: too many logs started in the same second")


def raw_traffic_path(log_path: Path, transport: str) -> Path | None:
    """Where the raw traffic of the run logged at log_path goes: beside it, same name (None for the sim)."""
    suffix = raw_traffic_suffix(transport)
    return None if suffix is None else Path(log_path).with_suffix(suffix)


def open_run_log(cfg, **extra) -> RunLogWriter:
    """A writer in the config's log directory with the metadata every run carries (config, law, gain, rate)."""
    return RunLogWriter(Path(cfg.logging.dir), run_metadata.from_config(cfg, **extra))
