"""Stand-ins for the serial ports and the CAN bus that play a recorded capture back to the HAL and check what it writes.

A ReplayPort stands in for each board's serial port (a ReplayBus for the CAN bus): the n-th frame the
HAL writes is compared byte for byte with the n-th recorded tx frame, and releases what was received
after it (before the next tx), which the HAL then decodes as it did live. The backends built here wait
on the VirtualClock they are given, which the stand-ins move past every deadline once the recording
has nothing left for now.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from hal.clock import VirtualClock
from hal.raw_capture import read_can_trace, read_serial_capture
from rig.config import RigConfig

SHOWN = 10


@dataclass
class FrameTally:
    """Frames the HAL wrote against the recorded ones."""

    frames_written: int = 0
    frames_recorded: int = 0
    frame_mismatches: int = 0  # written frames differing from the recorded one, plus frames missing or extra
    first: list[dict] = field(default_factory=list)

    def count_written(self, differs: bool) -> bool:
        """Count one written frame; whether to show it (a mismatch, while fewer than SHOWN are shown)."""
        self.frames_written += 1
        self.frame_mismatches += differs
        return differs and len(self.first) < SHOWN


class ReplayPort:
    """Duck-typed pyserial port playing one board's side of a capture."""

    def __init__(self, board: int, tx: list[bytes], rx_after: list[list[bytes]], rx_before: list[bytes], tally: FrameTally,
                 clock: VirtualClock):
        self.board, self.tx, self.rx_after, self.tally, self.clock = board, tx, rx_after, tally, clock
        self.pending = bytearray(b"".join(rx_before))
        self.written = 0

    def write(self, frame: bytes) -> int:
        n = self.written
        self.written += 1
        if self.tally.count_written(n >= len(self.tx) or bytes(frame) != self.tx[n]):
            recorded = self.tx[n].hex() if n < len(self.tx) else None
            self.tally.first.append({"board": self.board, "frame": n, "recorded": recorded, "written": bytes(frame).hex()})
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
            self.tally.frame_mismatches += missing


class ReplayBus:
    """Duck-typed python-can bus playing the boards' side of a CAN trace (tx and rx frames in recorded order)."""

    def __init__(self, frames, tally: FrameTally, clock: VirtualClock):
        self.tx, self.rx_after, self.tally, self.clock = [], [], tally, clock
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
        written = (msg.arbitration_id, bytes(msg.data))
        if self.tally.count_written(n >= len(self.tx) or written != self.tx[n]):
            recorded = f"{self.tx[n][0]:03x}#{self.tx[n][1].hex()}" if n < len(self.tx) else None
            self.tally.first.append({"frame": n, "recorded": recorded, "written": f"{written[0]:03x}#{written[1].hex()}"})
        if n < len(self.rx_after):
            self.pending.extend(self.rx_after[n])

    def recv(self, timeout=None):
        if self.pending:
            return self.pending.pop(0)
        self.clock.nothing_left()  # nothing more was recorded: a miss, as it was live
        return None

    def shutdown(self) -> None:
        self.tally.frame_mismatches += max(0, len(self.tx) - self.sent)


def board_scripts(capture_path: str | Path) -> dict[int, tuple[list[bytes], list[list[bytes]], list[bytes]]]:
    """Board -> (tx frames in order, rx chunks after each tx, rx chunks before the first tx)."""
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


def serial_on_recording(cfg: RigConfig, raw_path: Path, tally: FrameTally, clock: VirtualClock):
    """A SerialBackend on `clock` whose ports play the serial capture at raw_path."""
    from hal.serial_backend import SerialBackend

    scripts = board_scripts(raw_path)
    tally.frames_recorded = sum(len(s[0]) for s in scripts.values())

    class SerialCaptureBackend(SerialBackend):
        def _open_transport(self) -> None:
            for i, bid in enumerate(self.board_ids):
                self.ports[i] = ReplayPort(bid, *scripts.get(bid, ([], [], [])), tally, clock)
                self.port_names[i] = f"{raw_path}#board{bid}"

    return SerialCaptureBackend(cfg, clock=clock)


def can_on_recording(cfg: RigConfig, raw_path: Path, tally: FrameTally, clock: VirtualClock):
    """A CanBackend on `clock` whose bus plays the CAN trace at raw_path."""
    from hal.can_backend import CanBackend

    bus = ReplayBus(read_can_trace(raw_path), tally, clock)
    tally.frames_recorded = len(bus.tx)

    class CanTraceBackend(CanBackend):
        def _open_transport(self) -> None:
            self.bus = bus

    return CanTraceBackend(cfg, clock=clock)
