"""The loop <-> console channel: a live job's endpoint directory, per-tick row datagrams, status datagrams and the command socket."""
from __future__ import annotations

import errno
import hashlib
import json
import os
import select
import socket
import stat
import time
from pathlib import Path

import numpy as np
import structlog

from controller.outputs import write_text_atomic
from runlog.codes import value_tables as log_value_tables
from runlog.schema import TICK_COLUMNS

log = structlog.get_logger("controller.telemetry")

JOB_FILE, CONSOLE_SOCK, COMMAND_SOCK = "job.json", "console.sock", "command.sock"
ROW_TAG, STATUS_TAG = b"R", b"S"
COMMANDS = ("stop", "stop_now")
MAX_COMMANDS_PER_TICK = 4
KEEP_COMMANDS = 100
RETRY_TICKS = 25  # without a console, look for one every 25 rows (0.25 s at 100 Hz)
COMMAND_BYTES = 512  # a command datagram is a small JSON object; a longer one is not a command
STOP_NOW_CAUSE = "operator: stop now ({source})"
STOP_CAUSE = "operator: stop ({source})"


# --- where a config's endpoint lives --------------------------------------------------------------

def runtime_root() -> Path:
    """<runtime>/platformd-<uid>: $XDG_RUNTIME_DIR if set, else /tmp."""
    return Path(os.environ.get("XDG_RUNTIME_DIR") or "/tmp") / f"platformd-{os.getuid()}"


def endpoint_key(config_path) -> str:
    """First 12 hex characters of the sha1 of the config file's resolved absolute path."""
    return hashlib.sha1(str(Path(config_path).resolve()).encode()).hexdigest()[:12]


def endpoint_dir(config_path) -> Path:
    return runtime_root() / endpoint_key(config_path)


def _private_dir(path: Path) -> None:
    """Create path (mode 0700) or check an existing one is a real directory of ours; fix its mode to 0700."""
    try:
        path.mkdir(mode=0o700)
    except FileExistsError:
        pass
    info = os.lstat(path)
    if not stat.S_ISDIR(info.st_mode) or info.st_uid != os.getuid():
        raise PermissionError(f"{path} is not a directory owned by this user")
    if stat.S_IMODE(info.st_mode) != 0o700:
        os.chmod(path, 0o700)


def ensure_endpoint_dir(config_path) -> Path:
    """The endpoint directory of a config, created with mode 0700 (and its parent too)."""
    return make_private(endpoint_dir(config_path))


def make_private(directory: Path) -> Path:
    """directory and its parent (platformd-<uid>) as real directories of this user with mode 0700."""
    directory.parent.parent.mkdir(parents=True, exist_ok=True)
    _private_dir(directory.parent)
    _private_dir(directory)
    return directory


def value_tables() -> dict:
    """Names of the row's coded values, {column: {number: name}} (as text keys), from the run log's own tables."""
    return {column: table["values"] for column, table in log_value_tables().items()}


def pid_alive(pid) -> bool:
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        return True
    except (ValueError, TypeError, OverflowError):
        return False
    return True


def read_job(directory: Path) -> dict | None:
    """job.json of a live job in directory, or None (absent, unreadable, or its pid is dead)."""
    try:
        job = json.loads((directory / JOB_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(job, dict) or not pid_alive(job.get("pid")):
        return None
    return job


def _plain(value):
    """json.dumps' fallback for what a backend's link stats may hold: numpy numbers and arrays, anything else as text."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)


def _dgram_socket() -> socket.socket:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.setblocking(False)
    return sock


# --- job side ------------------------------------------------------------------------------------

class TelemetryTap:
    """Sends rows (b"R" + float64 LE) and status (b"S" + JSON) to console.sock; never waits, counts what it drops.

    The socket is connected to console.sock while a console is bound there, so a tick costs one send();
    without a console a row is counted as dropped without a system call, and the connect is retried
    every RETRY_TICKS rows (a raised ENOENT costs tens of microseconds with cold caches).
    """

    def __init__(self, directory: Path, n_columns: int = len(TICK_COLUMNS)):
        self.target = str(directory / CONSOLE_SOCK)
        self.sock = _dgram_socket()
        self.buffer = bytearray(1 + 8 * n_columns)  # one preallocated datagram: the tag, then the row
        self.buffer[0:1] = ROW_TAG
        self.row_view = np.frombuffer(self.buffer, dtype="<f8", offset=1, count=n_columns)
        self.connected = False
        self.until_retry = 1
        self.sent_rows = 0
        self.dropped_rows = 0
        self.dropped_status = 0

    def send_row(self, row: np.ndarray) -> None:
        """One tick's row: copied into the preallocated datagram and sent without blocking."""
        if not self.connected and not self._retry():
            self.dropped_rows += 1
            return
        self.row_view[:] = row
        try:
            self.sock.send(self.buffer, socket.MSG_DONTWAIT)
            self.sent_rows += 1
        except OSError as exc:  # a full queue (EAGAIN, ENOBUFS), or the console went away (ECONNREFUSED)
            self.dropped_rows += 1
            self._lost(exc)

    def _retry(self) -> bool:
        self.until_retry -= 1
        if self.until_retry > 0:
            return False
        self.until_retry = RETRY_TICKS
        return self.connect()

    def connect(self) -> bool:
        try:
            self.sock.connect(self.target)
            self.connected = True
        except OSError:
            self.connected = False
        return self.connected

    def _lost(self, exc: OSError) -> None:
        if exc.errno not in (errno.EAGAIN, errno.ENOBUFS):
            self.connected = False

    def send_status(self, payload: dict) -> bool:
        if not self.connected and not self.connect():
            self.dropped_status += 1
            return False
        try:
            self.sock.send(STATUS_TAG + json.dumps(payload, default=_plain).encode(), socket.MSG_DONTWAIT)
            return True
        except OSError as exc:
            self.dropped_status += 1
            self._lost(exc)
            return False

    def close(self) -> None:
        self.sock.close()


class CommandInbox:
    """command.sock, bound by the job and polled once per tick without blocking."""

    def __init__(self, directory: Path):
        self.path = directory / COMMAND_SOCK
        self.path.unlink(missing_ok=True)  # a previous job's (its job.json said it is dead, or it had none)
        self.sock = _dgram_socket()
        self.sock.bind(str(self.path))
        self.poller = select.poll()  # an empty queue answers without raising (cheaper than EAGAIN, once per tick)
        self.poller.register(self.sock.fileno(), select.POLLIN)
        self.buffer = bytearray(COMMAND_BYTES)
        self.unknown = 0
        self.taken: list[str] = []  # the commands read, for the summary (the first KEEP_COMMANDS of them)
        self.last: dict = {}

    def poll(self) -> str | None:
        """The most urgent command waiting ("stop_now" over "stop"), or None; reads at most a few datagrams."""
        if not self.poller.poll(0):
            return None
        found = None
        for _ in range(MAX_COMMANDS_PER_TICK):
            try:
                n = self.sock.recv_into(self.buffer, COMMAND_BYTES, socket.MSG_DONTWAIT)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            command = self._parse(bytes(self.buffer[:n]))
            if command is not None and found != "stop_now":
                found = command
        return found

    def _parse(self, data: bytes) -> str | None:
        try:
            message = json.loads(data)
        except ValueError:
            message = None
        if not isinstance(message, dict) or message.get("command") not in COMMANDS:
            self.unknown += 1
            return None
        self.last = message
        if len(self.taken) < KEEP_COMMANDS:
            self.taken.append(message["command"])
        return message["command"]

    def source(self) -> str:
        """Who sent the last command (for the cause text); "console" unless the datagram named a short source."""
        source = self.last.get("source")
        return source if isinstance(source, str) and 0 < len(source) <= 40 else "console"

    def close(self) -> None:
        self.sock.close()
        self.path.unlink(missing_ok=True)


class JobEndpoint:
    """A live job's endpoint: job.json (atomic), the telemetry tap and the command inbox; removed again at close().

    open() returns None (with a warning, the run goes on) when the directory cannot be made private or
    another live job already publishes for the same config.
    """

    def __init__(self, directory: Path, tap: TelemetryTap, inbox: CommandInbox):
        self.directory = directory
        self.tap = tap
        self.inbox = inbox
        self.transitions_sent = 0
        self.last_fields: dict = {}

    @classmethod
    def open(cls, config_path, dt_s: float, boards: list) -> JobEndpoint | None:
        try:
            directory = ensure_endpoint_dir(config_path)
        except OSError as exc:
            log.warning("telemetry.not_published", reason=str(exc))
            return None
        other = read_job(directory)
        if other is not None and int(other.get("pid", -1)) != os.getpid():
            log.warning("telemetry.not_published", reason=f"job {other.get('pid')} already publishes for this config",
                        directory=str(directory))
            return None
        try:
            inbox = CommandInbox(directory)
        except OSError as exc:
            log.warning("telemetry.not_published", reason=f"cannot bind {directory / COMMAND_SOCK}: {exc}")
            return None
        endpoint = cls(directory, TelemetryTap(directory), inbox)
        write_text_atomic(directory / JOB_FILE, json.dumps(job_description(config_path, dt_s, boards), indent=1) + "\n")
        log.info("telemetry.published", directory=str(directory))
        return endpoint

    def status(self, core, fields: dict) -> dict:
        """The S datagram: the loop's stats fields, drop counters, and the transitions since the last one and all faults."""
        sup = core.supervisor
        new = sup.transitions[self.transitions_sent:]
        self.transitions_sent = len(sup.transitions)
        return {**fields, "dropped_rows": self.tap.dropped_rows, "sent_rows": self.tap.sent_rows,
                "unknown_commands": self.inbox.unknown,
                "transitions": [{"tick": t, "from": a.name, "to": b.name, "cause": c} for t, a, b, c in new],
                "faults": [f.as_dict() for f in sup.faults]}

    def publish_status(self, core, fields: dict) -> dict:
        """An S datagram with fresh stats fields (once a second, and at the end of the run)."""
        self.last_fields = fields
        payload = self.status(core, fields)
        self.tap.send_status(payload)
        return payload

    def publish_transition(self, core, tick: int) -> None:
        """An S datagram at a state transition, at once: the last second's stats (no percentiles in this tick)."""
        self.tap.send_status(self.status(core, {**self.last_fields, "tick": tick, "state": core.state.name}))

    def counters(self) -> dict:
        """For the run summary: rows sent and dropped, status datagrams dropped, commands taken and unknown."""
        return {"sent_rows": self.tap.sent_rows, "dropped_rows": self.tap.dropped_rows,
                "dropped_status": self.tap.dropped_status, "commands": self.inbox.taken,
                "unknown_commands": self.inbox.unknown, "directory": str(self.directory)}

    def cause(self, command: str) -> str:
        """The supervisor's cause text for a command just polled."""
        text = STOP_NOW_CAUSE if command == "stop_now" else STOP_CAUSE
        return text.format(source=self.inbox.source())

    def close(self) -> None:
        self.tap.close()
        self.inbox.close()
        (self.directory / JOB_FILE).unlink(missing_ok=True)


def job_description(config_path, dt_s: float, boards: list) -> dict:
    return {"pid": os.getpid(), "config": str(Path(config_path).resolve()), "dt_s": dt_s, "columns": list(TICK_COLUMNS),
            "value_tables": value_tables(), "boards": boards,
            "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}


# --- console side --------------------------------------------------------------------------------

class ConsoleLink:
    """The console's end: find a config's job, read job.json, receive rows and status, send commands.

        link = ConsoleLink.attach(config_path)  # None without a live job (NO_JOB); else bound to console.sock
        link.job                                 # job.json of the attached job (columns, value tables, dt_s, ...)
        for kind, payload in link.receive():     # non-blocking: ("R", float64 row in job["columns"] order) or ("S", dict)
            ...
        link.alive()                             # False once the job has exited (its job.json is gone or its pid dead)
        link.send("stop")                        # or "stop_now"; False when no job listens

    Read often: the kernel queues at most net.unix.max_dgram_qlen datagrams (10 by default) for
    console.sock, so at 100 Hz a reader that sleeps longer than ~50 ms loses rows (the job counts them).
    fileno() is there for select/poll.
    """

    def __init__(self, config_path):
        self.directory = endpoint_dir(config_path)
        self.path = self.directory / CONSOLE_SOCK
        self.sock: socket.socket | None = None
        self.job: dict | None = None
        self.malformed = 0

    @classmethod
    def attach(cls, config_path) -> "ConsoleLink | None":
        """A link bound to the live job of config_path, or None when there is none."""
        link = cls(config_path)
        link.job = link.read_job()
        if link.job is None:
            return None
        link.bind()
        return link

    def read_job(self) -> dict | None:
        """job.json of the config's live job now, or None."""
        return read_job(self.directory)

    def alive(self) -> bool:
        """The attached job (or, before attach, any job of this config) is still running."""
        now = self.read_job()
        if now is None:
            return False
        return self.job is None or now.get("pid") == self.job.get("pid")

    def bind(self) -> None:
        """Bind console.sock (creating the private directory, removing a stale socket)."""
        make_private(self.directory)
        self.path.unlink(missing_ok=True)
        self.sock = _dgram_socket()
        self.sock.bind(str(self.path))

    def fileno(self) -> int:
        return self.sock.fileno()

    def receive(self, limit: int = 10000) -> list[tuple[str, object]]:
        """Everything waiting, in arrival order, at most `limit` datagrams: ("R", row array) or ("S", status dict)."""
        items = []
        for _ in range(limit):
            try:
                data = self.sock.recv(1 << 16, socket.MSG_DONTWAIT)
            except (BlockingIOError, InterruptedError):
                break
            item = self._decode(data)
            if item is not None:
                items.append(item)
        return items

    def _decode(self, data: bytes):
        tag = data[:1]
        if tag == ROW_TAG and (len(data) - 1) % 8 == 0:
            return "R", np.frombuffer(data, dtype="<f8", offset=1).copy()
        if tag == STATUS_TAG:
            try:
                status = json.loads(data[1:])
            except ValueError:
                status = None
            if isinstance(status, dict):
                return "S", status
        self.malformed += 1
        return None

    def send_command(self, command: str, source: str = "console") -> bool:
        """Send "stop" or "stop_now" to the live job; False when no job is listening."""
        if command not in COMMANDS:
            raise ValueError(f"unknown command {command!r}; one of {', '.join(COMMANDS)}")
        if self.read_job() is None:
            return False
        message = json.dumps({"command": command, "source": source}).encode()
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
            try:
                sock.sendto(message, str(self.directory / COMMAND_SOCK))
            except OSError:
                return False
        return True

    send = send_command

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None
            self.path.unlink(missing_ok=True)
