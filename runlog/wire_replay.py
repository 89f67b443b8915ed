"""Replay on the wire: run the loop with the serial or CAN HAL on recorded raw traffic and compare every frame it sends.

A ReplayPort stands in for each board's serial port (a ReplayBus for the CAN bus): the n-th frame the
HAL writes is compared byte for byte with the n-th recorded tx frame, and releases what was received
after it (before the next tx), which the HAL then decodes as it did live. The loop runs ControlCore through controller.loop.run_ticks
on the recorded tick numbers, so the HAL (framing, CRC, sequence numbers, feedback decoding,
calibration) and the controller are both checked against the recording.

The HAL waits for replies against perf_counter() deadlines. Live, the replies came in time or not at
all; in a replay on a busy machine a pause could pass a deadline and turn a recorded reply into a
miss. So during the replay the HAL modules see a VirtualClock instead of the time module: it only
moves when the HAL sleeps or when a port or the bus has nothing left of the recording to give (then it
jumps past any deadline: the reply was missing live too). That makes the replay exact and fast.
"""
from __future__ import annotations

import sys
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from runlog.reader import LogError, RunLog

SHOWN = 10


@dataclass
class WireResult:
    frames_written: int = 0
    frames_recorded: int = 0
    frame_mismatches: int = 0  # written frames differing from the recorded one, plus frames missing or extra
    ticks: int = 0
    command_mismatches: int = 0  # logged u vs the u the replayed loop computed
    first: list[dict] = field(default_factory=list)

    @property
    def mismatches(self) -> int:
        return self.frame_mismatches + self.command_mismatches


class VirtualClock:
    """Stands in for the `time` module inside the HAL modules during a replay (see the module docstring)."""

    JUMP_S = 10.0

    def __init__(self):
        self.now = 0.0

    def perf_counter(self) -> float:
        self.now += 1e-7  # every wait loop terminates even if it never sleeps
        return self.now

    monotonic = perf_counter

    def time(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += max(0.0, seconds)

    def nothing_left(self) -> None:
        self.now += self.JUMP_S


HAL_MODULES = ("hal.board_set", "hal.serial_backend", "hal.can_backend")


@contextmanager
def hal_on_virtual_time(clock: VirtualClock):
    import importlib

    modules = [importlib.import_module(name) for name in HAL_MODULES]
    saved = [m.time for m in modules]
    for m in modules:
        m.time = clock
    try:
        yield clock
    finally:
        for m, original in zip(modules, saved):
            m.time = original


class ReplayPort:
    """Duck-typed pyserial port playing one board's side of a capture."""

    def __init__(self, board: int, tx: list[bytes], rx_after: list[list[bytes]], rx_before: list[bytes], result: WireResult,
                 clock: VirtualClock):
        self.board, self.tx, self.rx_after, self.result, self.clock = board, tx, rx_after, result, clock
        self.pending = bytearray(b"".join(rx_before))
        self.written = 0

    def write(self, frame: bytes) -> int:
        n = self.written
        self.written += 1
        self.result.frames_written += 1
        if n >= len(self.tx) or bytes(frame) != self.tx[n]:
            self.result.frame_mismatches += 1
            if len(self.result.first) < SHOWN:
                recorded = self.tx[n].hex() if n < len(self.tx) else None
                self.result.first.append({"board": self.board, "frame": n, "recorded": recorded, "written": bytes(frame).hex()})
        if n < len(self.rx_after):
            self.pending.extend(b"".join(self.rx_after[n]))
        return len(frame)

    def read(self, size: int = 1) -> bytes:
        if not self.pending:
            self.clock.nothing_left()
            return b""
        data = bytes(self.pending[:size])
        del self.pending[:size]
        return data

    def reset_input_buffer(self) -> None:
        pass  # what the board sent before the first write was recorded after the live reset

    def close(self) -> None:
        missing = len(self.tx) - self.written
        if missing > 0:
            self.result.frame_mismatches += missing


class ReplayBus:
    """Duck-typed python-can bus playing the boards' side of a CAN trace (tx and rx frames in recorded order)."""

    def __init__(self, frames, result: WireResult, clock: VirtualClock):
        self.tx, self.rx_after, self.result, self.clock = [], [], result, clock
        self.pending: list = []
        for frame in frames:
            if frame.is_rx:
                (self.rx_after[-1] if self.rx_after else self.pending).append(frame)
            else:
                self.tx.append((frame.arbitration_id, bytes(frame.data)))
                self.rx_after.append([])
        self.sent = 0

    def send(self, msg, timeout=None) -> None:
        n = self.sent
        self.sent += 1
        self.result.frames_written += 1
        written = (msg.arbitration_id, bytes(msg.data))
        if n >= len(self.tx) or written != self.tx[n]:
            self.result.frame_mismatches += 1
            if len(self.result.first) < SHOWN:
                recorded = f"{self.tx[n][0]:03x}#{self.tx[n][1].hex()}" if n < len(self.tx) else None
                self.result.first.append({"frame": n, "recorded": recorded, "written": f"{written[0]:03x}#{written[1].hex()}"})
        if n < len(self.rx_after):
            self.pending.extend(self.rx_after[n])

    def recv(self, timeout=None):
        if self.pending:
            return self.pending.pop(0)
        self.clock.nothing_left()  # nothing more was recorded: a miss, as it was live
        return None

    def shutdown(self) -> None:
        self.result.frame_mismatches += max(0, len(self.tx) - self.sent)


def board_scripts(capture_path: str | Path) -> dict[int, tuple[list[bytes], list[list[bytes]], list[bytes]]]:
    """Board -> (tx frames in order, rx chunks after each tx, rx chunks before the first tx)."""
    from hal.raw_capture import read_serial_capture

    scripts: dict[int, tuple[list, list, list]] = {}
    for record in read_serial_capture(capture_path):
        tx, rx_after, rx_before = scripts.setdefault(record.board, ([], [], []))
        if record.direction == "tx":
            tx.append(record.data)
            rx_after.append([])
        elif rx_after:
            rx_after[-1].append(record.data)
        else:
            rx_before.append(record.data)
    return scripts


class ReplayClock:
    """The recorded tick numbers (gaps where the live loop skipped ticks), without waiting."""

    def __init__(self, ticks: np.ndarray):
        self.following = {int(a): int(b) for a, b in zip(ticks[:-1], ticks[1:])}
        self.last = int(ticks[-1]) if len(ticks) else 0
        self.skipped = 0

    def wait(self, tick: int) -> int:
        return 0

    def next_tick(self, tick: int) -> int:
        return self.following.get(tick, self.last + 1)


class RowCollector:
    """Stands in for the run-log writer: keeps a copy of every row."""

    def __init__(self):
        self.rows: list[np.ndarray] = []

    def append(self, row: np.ndarray) -> None:
        self.rows.append(row.copy())


def replay_on_wire(log: RunLog, raw_path: str | Path, overrides: dict | None = None,
                   stop_requested_at: int | None = None) -> WireResult:
    """Run the loop with the HAL of the log's transport on the run's raw traffic; compare frames and commands."""
    from controller.commands.replay import config_of, main_reference
    from controller.tick import ControlCore
    from controller.loop import StatusLine, run_ticks
    from runlog.schema import COLUMN_INDEX

    cfg = config_of(log, overrides)
    result = WireResult()
    clock = VirtualClock()
    backend = _capture_backend(log, cfg, Path(raw_path), result, clock)
    core = ControlCore(cfg, main_reference(cfg, log)[0], log.controller)
    collector = RowCollector()
    ticks = log.column("tick").astype(np.int64)
    stop = (lambda: False) if stop_requested_at is None else (lambda: core.row[COLUMN_INDEX["tick"]] >= stop_requested_at - 1)
    with hal_on_virtual_time(clock):
        backend.open()
        try:
            run_ticks(backend, core, collector, ReplayClock(ticks), int(ticks[-1]) + 1 if len(ticks) else 0, stop,
                      StatusLine(False, stream=sys.stderr))
        finally:
            backend.close()
    _compare_commands(result, log, collector.rows)
    return result


def _capture_backend(log: RunLog, cfg, raw_path: Path, result: WireResult, clock: VirtualClock):
    """The log's own HAL backend class, its port or bus replaced by the recording."""
    transport = cfg.boards.transport
    if transport == "serial":
        from hal.serial_backend import SerialBackend

        scripts = board_scripts(raw_path)
        result.frames_recorded = sum(len(s[0]) for s in scripts.values())

        class SerialCaptureBackend(SerialBackend):
            def _open_transport(self) -> None:
                for i, bid in enumerate(self.board_ids):
                    self.ports[i] = ReplayPort(bid, *scripts.get(bid, ([], [], [])), result, clock)
                    self.port_names[i] = f"{raw_path}#board{bid}"

        return SerialCaptureBackend(cfg)
    if transport == "can":
        import can

        from hal.can_backend import CanBackend

        try:
            bus = ReplayBus(list(can.LogReader(str(raw_path))), result, clock)
        except Exception as exc:  # python-can raises assorted errors for foreign or damaged traces
            raise LogError(raw_path, f"not a readable CAN trace: {exc}") from None
        result.frames_recorded = len(bus.tx)

        class CanTraceBackend(CanBackend):
            def _open_transport(self) -> None:
                self.bus = bus

        return CanTraceBackend(cfg)
    raise LogError(log.path, f"replay on the wire needs a serial or CAN run; this log's transport is {transport!r}")


def _compare_commands(result: WireResult, log: RunLog, rows: list[np.ndarray]) -> None:
    from runlog.schema import COLUMN_INDEX

    result.ticks = len(rows)
    u_cols = [COLUMN_INDEX[f"u_{c}"] for c in range(1, 7)]
    logged = np.column_stack([log.u(c) for c in range(1, 7)])
    n = min(len(rows), len(logged))
    got = np.array([r[u_cols] for r in rows[:n]]).reshape(n, 6)
    differ = np.argwhere(got != logged[:n])
    result.command_mismatches = len(differ) + 6 * abs(len(rows) - len(logged))
    for k, c in differ[: max(0, SHOWN - len(result.first))]:
        result.first.append({"tick": int(log.column("tick")[k]), "cylinder": int(c) + 1,
                             "expected": float(logged[k, c]), "got": float(got[k, c])})
