"""Raw traffic recording: serial capture text format (spec in docs/protocol.md) and its reader; CAN uses can.Logger.

Also the decoders of both: the FEEDBACK frames each board sent, as the HAL decodes them live.

Serial capture, one line per chunk written to or read from a port:
    # platformd-serial-capture/1
    # start_unix_s: 1765630000.123456
    # port 1: /dev/pts/3
    0.001234 1 tx A5060103...
`t_s` counts seconds from the start line (monotonic clock), then the board id, the direction
(tx host->board, rx board->host) and the bytes in hex exactly as they crossed the port (rx chunks
may hold partial frames or garbage: feed them to hal.protocol.FrameDecoder to get the frames back).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from rig.errors import UserError

FORMAT = "platformd-serial-capture/1"


class CaptureError(UserError):
    """A serial capture file is not in the documented format."""


class SerialCapture:
    """Appends one line per chunk; buffered, flushed on close (and by the OS buffer as it fills)."""

    def __init__(self, path: str | Path, ports: dict[int, str]):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "w", encoding="ascii", buffering=1 << 16)
        self._t0 = time.perf_counter()
        self._file.write(f"# {FORMAT}\n# start_unix_s: {time.time():.6f}\n")
        for board, port in ports.items():
            self._file.write(f"# port {board}: {port}\n")

    def record(self, board: int, direction: str, data: bytes) -> None:
        self._file.write(f"{time.perf_counter() - self._t0:.6f} {board} {direction} {data.hex().upper()}\n")

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()


@dataclass(frozen=True)
class CaptureRecord:
    t_s: float
    board: int
    direction: str
    data: bytes


def read_serial_capture(path: str | Path) -> list[CaptureRecord]:
    path = Path(path)
    try:
        lines = path.read_text(encoding="ascii").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise CaptureError(f"{path}: cannot read serial capture: {exc}") from None
    if not lines or lines[0] != f"# {FORMAT}":
        raise CaptureError(f"{path}:1: not a serial capture (first line must be '# {FORMAT}')")
    return [_parse_line(path, n, line) for n, line in enumerate(lines, start=1) if line and not line.startswith("#")]


def _parse_line(path: Path, number: int, line: str) -> CaptureRecord:
    parts = line.split()
    try:
        t_s, board, direction, hexdata = float(parts[0]), int(parts[1]), parts[2], parts[3]
        if direction not in ("tx", "rx"):
            raise ValueError(f"direction {direction!r} is neither tx nor rx")
        return CaptureRecord(t_s, board, direction, bytes.fromhex(hexdata))
    except (IndexError, ValueError) as exc:
        raise CaptureError(f"{path}:{number}: bad capture line ({exc}): {line[:60]!r}") from None


def read_can_trace(path: str | Path) -> list:
    """The frames of a python-can trace (.blf, .asc, ...), in recorded order."""
    import can

    try:
        return list(can.LogReader(str(path)))
    except Exception as exc:  # python-can raises assorted errors for foreign or damaged traces
        raise CaptureError(f"{path}: not a readable CAN trace: {exc}") from None


def serial_feedback(path: str | Path) -> dict[int, list[dict]]:
    """Board id -> the FEEDBACK frames it sent in a serial capture, in order (hal.protocol framing)."""
    from hal.protocol import FrameDecoder, MsgType

    decoders: dict[int, FrameDecoder] = {}
    out: dict[int, list[dict]] = {}
    for record in read_serial_capture(path):
        if record.direction != "rx":
            continue
        for message in decoders.setdefault(record.board, FrameDecoder()).feed(record.data):
            if message.type == MsgType.FEEDBACK:
                out.setdefault(message.board, []).append(message.values)
    return out


def can_feedback(path: str | Path) -> dict[int, list[dict]]:
    """Board id -> the FEEDBACK frames it sent in a CAN trace, in order (decoded with hal/boards.dbc)."""
    from hal.dbc import load_dbc
    from hal.protocol import MsgType, split_can_id

    database = load_dbc()
    out: dict[int, list[dict]] = {}
    for frame in read_can_trace(path):
        board, mtype = split_can_id(frame.arbitration_id)
        if mtype == MsgType.FEEDBACK and frame.is_rx:
            out.setdefault(board, []).append(database.decode_message(frame.arbitration_id, bytes(frame.data), scaling=False))
    return out
