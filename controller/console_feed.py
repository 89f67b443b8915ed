"""The console's view of a live job: a one-minute ring of tick rows and the job's status, pumped from the telemetry link."""
from __future__ import annotations

import select
import threading
import time

import numpy as np

RING_SECONDS = 60.0
PUMP_WAIT_S = 0.02  # the pump's longest sleep: the rows of the job's shared ring are read at least at 50 Hz
JOB_CHECK_S = 0.2  # how often job.json is read (a new job, or the attached one gone)


class RowRing:
    """The last `capacity` rows (float64), numbered by a running sequence so readers can ask for 'rows since N'."""

    def __init__(self, capacity: int, n_columns: int):
        self.rows = np.full((capacity, n_columns), np.nan)
        self.capacity = capacity
        self.seq = 0  # rows ever appended; row k (0-based) sits at k % capacity while k >= seq - capacity
        self.lock = threading.Lock()

    def append(self, row: np.ndarray) -> None:
        with self.lock:
            self.rows[self.seq % self.capacity] = row
            self.seq += 1

    def since(self, seq: int, max_rows: int) -> tuple[np.ndarray, int, int]:
        """(rows after `seq`, at most max_rows of them evenly picked; the new cursor; the stride used)."""
        with self.lock:
            end = self.seq
            start = max(seq, end - self.capacity, 0)
            count = end - start
            stride = max(1, -(-count // max_rows)) if max_rows > 0 else 1
            picks = np.arange(end - 1, start - 1, -stride)[::-1] % self.capacity
            return self.rows[picks].copy(), end, stride

    def latest(self) -> np.ndarray | None:
        with self.lock:
            return None if self.seq == 0 else self.rows[(self.seq - 1) % self.capacity].copy()


def _fault_key(fault: dict) -> tuple:
    return (fault.get("tick"), fault.get("fault"), fault.get("cause"))


class JobView:
    """What the console knows of one attached job: job.json, the newest status, every transition and fault."""

    def __init__(self, job: dict):
        self.job = job
        self.columns = list(job.get("columns", []))
        self.index = {name: i for i, name in enumerate(self.columns)}
        tables = job.get("value_tables", {})
        self.state_names = {int(k): v for k, v in _table_values(tables.get("state")).items()}
        self.status: dict = {}
        self.transitions: list[dict] = []
        self.faults: list[dict] = []
        self.rows_received = 0
        self.rows_missed = 0  # rows the job's ring no longer held when the pump read it
        self.attached_utc = time.time()
        self.last_row_time = 0.0
        self.final_row: np.ndarray | None = None  # the newest row when the job ended

    def take_status(self, status: dict) -> None:
        seen = {(t.get("tick"), t.get("from"), t.get("to")) for t in self.transitions}
        for t in status.get("transitions") or []:
            if (t.get("tick"), t.get("from"), t.get("to")) not in seen:
                self.transitions.append(t)
        known = {_fault_key(f) for f in self.faults}
        self.faults += [f for f in status.get("faults") or [] if _fault_key(f) not in known]
        self.status = status

    def state_of_row(self, row: np.ndarray | None) -> str | None:
        if row is None or "state" not in self.index:
            return None
        value = row[self.index["state"]]
        return self.state_names.get(int(value), str(int(value))) if np.isfinite(value) else None


def _table_values(table) -> dict:
    """A value table as job.json or a run log carries it: {num: name} or {"kind", "values": {num: name}}."""
    if not isinstance(table, dict):
        return {}
    return table["values"] if isinstance(table.get("values"), dict) else table


class LiveFeed:
    """Pumps a bound controller.telemetry.ConsoleLink (.receive(), .read_job(), .send(), .fileno(), .close()).

    The link is bound before any job runs, so a job's first datagrams (its INIT -> READY -> RUNNING status)
    queue up for the console; a datagram or a new job.json attaches the job, a job.json that is gone or
    names another pid detaches it. `on_row(view, row)` sees every row (the PlotJuggler stream); it runs in
    the pump thread and must not block.
    """

    def __init__(self, link, on_row=None):
        self.link = link
        self.on_row = on_row
        self.view: JobView | None = None
        self.last_view: JobView | None = None  # the job that ended last (its final state and faults stay readable)
        self.ring: RowRing | None = None
        self.generation = 0  # bumped per attached job, so a reader knows its cursor belongs to an old ring
        self.errors, self.last_error = 0, ""
        self.lock = threading.Lock()
        self.stopping = threading.Event()
        self.thread = threading.Thread(target=self._pump, name="console-feed", daemon=True)

    def start(self) -> "LiveFeed":
        self.thread.start()
        return self

    def close(self) -> None:
        self.stopping.set()
        self.thread.join(timeout=2.0)
        self.link.close()

    # --- the pump thread ---------------------------------------------------------------------------

    def _pump(self) -> None:
        while not self.stopping.is_set():
            try:
                self._pump_until_stopped()
            except Exception as exc:  # noqa: BLE001 - a broken datagram must not end the console's view for good
                self.errors += 1
                self.last_error = f"{type(exc).__name__}: {exc}"
                self.stopping.wait(PUMP_WAIT_S)

    def _pump_until_stopped(self) -> None:
        next_check = 0.0
        while not self.stopping.is_set():
            self._wait_readable()
            items = self.link.receive()
            now = time.monotonic()
            if self.view is None and (items or now >= next_check):
                next_check = now + JOB_CHECK_S
                job = self.link.read_job()
                if job is not None:
                    self._attach(job)
            elif self.view is not None and now >= next_check:
                next_check = now + JOB_CHECK_S
                job = self.link.read_job()
                if job is None or job.get("pid") != self.view.job.get("pid"):
                    self._take(items + self.link.receive())
                    self._detach()
                    continue
            if self.view is not None:
                self._take(items)

    def _wait_readable(self) -> None:
        """Sleep until a status datagram waits or PUMP_WAIT_S has passed (the rows are read from the ring then)."""
        try:
            select.select([self.link], [], [], PUMP_WAIT_S)
        except (OSError, ValueError):
            self.stopping.wait(PUMP_WAIT_S)

    def _attach(self, job: dict) -> None:
        self.link.job = job
        view = JobView(job)
        capacity = int(round(RING_SECONDS / float(job.get("dt_s") or 0.01)))
        with self.lock:
            self.view = view
            self.ring = RowRing(max(capacity, 100), len(view.columns))
            self.generation += 1

    def _take(self, items: list) -> None:
        view, ring = self.view, self.ring
        view.rows_missed = int(getattr(self.link, "missed_rows", 0))
        for kind, payload in items:
            if kind == "R" and len(payload) == ring.rows.shape[1]:
                ring.append(payload)
                view.rows_received += 1
                view.last_row_time = time.time()
                if self.on_row is not None:
                    self.on_row(view, payload)
            elif kind == "S" and isinstance(payload, dict):
                view.take_status(payload)

    def _detach(self) -> None:
        with self.lock:
            if self.view is not None:
                self.view.final_row = self.ring.latest()
                self.last_view = self.view
            self.view = None
            self.link.job = None

    # --- readers (HTTP threads) --------------------------------------------------------------------

    def send(self, command: str) -> bool:
        """The command to the attached job; False without one."""
        with self.lock:
            attached = self.view is not None
        return attached and bool(self.link.send(command))

    def snapshot(self) -> tuple[JobView | None, RowRing | None, int]:
        with self.lock:
            return self.view, self.ring, self.generation
