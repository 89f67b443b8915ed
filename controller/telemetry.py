"""The loop <-> console channel: a live job's endpoint directory, its rows in shared memory, status datagrams and the command socket."""
from __future__ import annotations

import errno
import hashlib
import json
import mmap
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

JOB_FILE, CONSOLE_SOCK, COMMAND_SOCK, ROWS_FILE = "job.json", "console.sock", "command.sock", "rows.ring"
ROW_TAG, STATUS_TAG = b"R", b"S"
COMMANDS = ("stop", "stop_now")
MAX_COMMANDS_PER_TICK = 4
KEEP_COMMANDS = 100
ROWS_SECONDS = 10.0  # the shared ring holds the last 10 s of rows (a console that attaches late sees them)
COMMAND_CHECK_TICKS = 10  # the command socket is polled when the doorbell rings, and every 10 ticks regardless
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


# --- the rows in shared memory -------------------------------------------------------------------

_HEADER_WORDS = 8
_MAGIC, _COLUMNS, _CAPACITY, _COUNT, _DOORBELL = range(5)
ROWS_MAGIC = int.from_bytes(b"pltdrow1", "little")
_MAX_COLUMNS, _MAX_CAPACITY = 4096, 10_000_000


def _rows_size(n_columns: int, capacity: int) -> int:
    return 8 * (_HEADER_WORDS + n_columns * capacity)


class SharedRows:
    """rows.ring: a live job's latest rows in shared memory, written by the job, read by any console.

    Header int64[8]: magic, columns, capacity, rows written, command doorbell; then capacity x columns
    float64. The job copies row k into slot k % capacity and then counts it, so a tick costs a copy and no
    system call (a datagram per tick cost 30-60 us of the loop's time with cold caches). A reader copies
    the rows it has not seen and reads the count again: rows overwritten meanwhile (a reader a whole ring
    behind) are dropped and counted as missed. The console rings the doorbell after sending a command, so
    the loop looks at the command socket only then (and every COMMAND_CHECK_TICKS ticks).
    """

    def __init__(self, mm: mmap.mmap, path: Path):
        self.mm, self.path = mm, path
        self.header = np.frombuffer(mm, dtype=np.int64, count=_HEADER_WORDS)
        self.columns, self.capacity = int(self.header[_COLUMNS]), int(self.header[_CAPACITY])
        self.rows = np.frombuffer(mm, dtype="<f8", offset=8 * _HEADER_WORDS,
                                  count=self.columns * self.capacity).reshape(self.capacity, self.columns)

    @classmethod
    def create(cls, directory: Path, n_columns: int, capacity: int) -> "SharedRows":
        """The job's ring (mode 0600, replacing a dead job's); the magic word is written last."""
        path = directory / ROWS_FILE
        path.unlink(missing_ok=True)
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600)
        try:
            os.ftruncate(fd, _rows_size(n_columns, capacity))
            mm = mmap.mmap(fd, _rows_size(n_columns, capacity))
        finally:
            os.close(fd)
        header = np.frombuffer(mm, dtype=np.int64, count=_HEADER_WORDS)
        header[_COLUMNS], header[_CAPACITY] = n_columns, capacity
        header[_MAGIC] = ROWS_MAGIC
        del header
        ring = cls(mm, path)
        ring.rows[:] = 0.0  # every page touched now, not at its first row in a tick (a page fault there)
        return ring

    @classmethod
    def open(cls, directory: Path) -> "SharedRows | None":
        """A job's ring for reading, or None when there is none or it is not one (a stray or foreign file)."""
        try:
            fd = os.open(directory / ROWS_FILE, os.O_RDWR | os.O_NOFOLLOW)
        except OSError:
            return None
        try:
            info = os.fstat(fd)
            if not stat.S_ISREG(info.st_mode) or info.st_uid != os.getuid() or info.st_size < _rows_size(0, 0):
                return None
            mm = mmap.mmap(fd, info.st_size)
        except (OSError, ValueError):
            return None
        finally:
            os.close(fd)
        magic, columns, capacity = np.frombuffer(mm, dtype=np.int64, count=3).tolist()
        if (magic != ROWS_MAGIC or not 0 < columns <= _MAX_COLUMNS or not 0 < capacity <= _MAX_CAPACITY
                or info.st_size != _rows_size(columns, capacity)):
            mm.close()
            return None
        return cls(mm, directory / ROWS_FILE)

    def publish(self, row: np.ndarray) -> None:
        count = int(self.header[_COUNT])
        self.rows[count % self.capacity] = row
        self.header[_COUNT] = count + 1

    @property
    def written(self) -> int:
        return int(self.header[_COUNT])

    def first_held(self) -> int:
        """The index of the oldest row the ring still holds intact (one slot may be being overwritten)."""
        return max(0, self.written - self.capacity + 1)

    def read_since(self, cursor: int, limit: int) -> tuple[np.ndarray, int, int]:
        """(the intact rows from index cursor on, at most limit; the next cursor; how many rows were lost).

        Rows the job overwrote before or while they were copied are lost (the reader was a ring behind).
        """
        written = self.written
        if written <= cursor:
            return self.rows[:0].copy(), cursor, 0
        start = max(cursor, written - self.capacity + 1)
        stop = min(written, start + limit)
        rows = self.rows[np.arange(start, stop) % self.capacity]  # a copy
        first_intact = max(start, self.written - self.capacity + 1)
        return rows[min(first_intact, stop) - start:], max(stop, first_intact), first_intact - cursor

    def ring_doorbell(self) -> None:
        self.header[_DOORBELL] += 1

    @property
    def doorbell(self) -> int:
        return int(self.header[_DOORBELL])

    def close(self, remove: bool = False) -> None:
        if remove:
            self.path.unlink(missing_ok=True)
        self.header = self.rows = None  # no view may outlive the mapping
        try:
            self.mm.close()
        except BufferError:  # a caller still holds a view: the mapping goes with it
            pass


# --- job side ------------------------------------------------------------------------------------

class TelemetryTap:
    """Publishes each row into the shared ring (rows.ring) and status (b"S" + JSON) to console.sock; never waits.

    A row costs a copy into shared memory, with or without a console. Status datagrams (once a second and at
    transitions) go to console.sock while a console is bound there; without one they are counted as dropped.
    """

    def __init__(self, directory: Path, n_columns: int = len(TICK_COLUMNS), capacity: int = 1000):
        self.target = str(directory / CONSOLE_SOCK)
        self.rows = SharedRows.create(directory, n_columns, capacity)
        self.sock = _dgram_socket()
        self.connected = False
        self.sent_rows = 0
        self.dropped_status = 0

    def send_row(self, row: np.ndarray) -> None:
        """One tick's row into the ring: no system call, nothing to wait for."""
        self.rows.publish(row)
        self.sent_rows += 1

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
        self.rows.close(remove=True)


class CommandInbox:
    """command.sock, bound by the job; looked at once per tick without blocking and without a system call.

    The console rings the ring's doorbell after it sent a command: the socket is polled in the tick the
    doorbell changed, and every COMMAND_CHECK_TICKS ticks for a sender that does not ring it.
    """

    def __init__(self, directory: Path, rows: SharedRows | None = None):
        self.rows = rows
        self.bell_seen = rows.doorbell if rows is not None else 0
        self.until_check = 1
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
        if not self._worth_polling() or not self.poller.poll(0):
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

    def _worth_polling(self) -> bool:
        """The doorbell rang since the last look, or COMMAND_CHECK_TICKS ticks have passed."""
        bell = self.rows.doorbell if self.rows is not None else self.bell_seen + 1
        self.until_check -= 1
        if bell == self.bell_seen and self.until_check > 0:
            return False
        self.bell_seen, self.until_check = bell, COMMAND_CHECK_TICKS
        return True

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
            tap = TelemetryTap(directory, capacity=max(100, int(round(ROWS_SECONDS / dt_s))))
        except OSError as exc:
            log.warning("telemetry.not_published", reason=f"cannot create {directory / ROWS_FILE}: {exc}")
            return None
        try:
            inbox = CommandInbox(directory, tap.rows)
        except OSError as exc:
            tap.close()
            log.warning("telemetry.not_published", reason=f"cannot bind {directory / COMMAND_SOCK}: {exc}")
            return None
        endpoint = cls(directory, tap, inbox)
        write_text_atomic(directory / JOB_FILE, json.dumps(job_description(config_path, dt_s, boards), indent=1) + "\n")
        log.info("telemetry.published", directory=str(directory))
        return endpoint

    def status(self, core, fields: dict) -> dict:
        """The S datagram: the loop's stats fields, drop counters, and the transitions since the last one and all faults."""
        sup = core.supervisor
        new = sup.transitions[self.transitions_sent:]
        self.transitions_sent = len(sup.transitions)
        return {**fields, "sent_rows": self.tap.sent_rows,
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
        """For the run summary: rows published, status datagrams dropped, commands taken and unknown."""
        return {"sent_rows": self.tap.sent_rows,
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
        link.missed_rows                         # rows of the attached job's ring lost because this reader was a ring behind
        link.alive()                             # False once the job has exited (its job.json is gone or its pid dead)
        link.send("stop")                        # or "stop_now"; False when no job listens

    Rows come from the job's shared ring (the last ROWS_SECONDS: a reader may sleep up to that long), status
    from console.sock: the kernel queues at most net.unix.max_dgram_qlen datagrams (10 by default) there,
    plenty for one a second. A b"R" datagram is taken as a row too (a publisher without shared memory).
    fileno() is there for select/poll (status only: poll the rows at the rate you want to show them).
    """

    def __init__(self, config_path):
        self.directory = endpoint_dir(config_path)
        self.path = self.directory / CONSOLE_SOCK
        self.sock: socket.socket | None = None
        self.job: dict | None = None
        self.malformed = 0
        self.rows: SharedRows | None = None
        self.rows_pid = None  # the job whose ring self.rows maps
        self.cursor = 0
        self.missed_rows = 0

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
        """What arrived since the last call: the datagrams waiting (at most `limit`, in arrival order), then the
        attached job's new rows from its ring (at most `limit`): ("R", row array) or ("S", status dict)."""
        items = []
        for _ in range(limit):
            try:
                data = self.sock.recv(1 << 16, socket.MSG_DONTWAIT)
            except (BlockingIOError, InterruptedError):
                break
            item = self._decode(data)
            if item is not None:
                items.append(item)
        items.extend(("R", row) for row in self._ring_rows(limit))
        return items

    def _ring_rows(self, limit: int) -> np.ndarray | list:
        """The attached job's rows since the last read (the ring is mapped when a job is attached)."""
        pid = self.job.get("pid") if isinstance(self.job, dict) else None
        if pid != self.rows_pid:
            self._map_rows(pid)
        if self.rows is None:
            return []
        rows, self.cursor, lost = self.rows.read_since(self.cursor, limit)
        self.missed_rows += lost
        return rows

    def _map_rows(self, pid) -> None:
        """Map the ring of job `pid` (None: unmap), starting from the oldest row it holds; not found: try again later."""
        if self.rows is not None:
            self.rows.close()
        self.rows, self.rows_pid, self.missed_rows = None, None, 0
        if pid is None:
            return
        self.rows = SharedRows.open(self.directory)
        if self.rows is not None:
            self.rows_pid, self.cursor = pid, self.rows.first_held()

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
        self._ring_doorbell()
        return True

    def _ring_doorbell(self) -> None:
        """After the datagram is queued: the loop looks at its command socket in its next tick."""
        rows = self.rows if self.rows is not None else SharedRows.open(self.directory)
        if rows is None:
            return  # the loop still finds the command within COMMAND_CHECK_TICKS ticks
        rows.ring_doorbell()
        if rows is not self.rows:
            rows.close()

    send = send_command

    def close(self) -> None:
        self._map_rows(None)
        if self.sock is not None:
            self.sock.close()
            self.sock = None
            self.path.unlink(missing_ok=True)
