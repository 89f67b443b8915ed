"""Raw traffic vs run log: decode the recorded board replies (serial capture or CAN trace) and check the log saw exactly them."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from runlog.reader import LogError, RunLog

SHOWN = 10
SKIP_WINDOW = 4
FIELDS = ("adc0", "adc1", "dio_in", "status")  # what a FEEDBACK frame carries that the log records per board


@dataclass
class RawCheck:
    frames: int  # FEEDBACK frames decoded from the recording
    compared: int  # board-ticks of the log compared with a frame
    mismatches: int
    first: list[dict] = field(default_factory=list)


def decoded_feedback(path: str | Path) -> dict[int, list[dict]]:
    """Board id -> the FEEDBACK frames it sent, in order, decoded by the HAL (serial framing or the CAN DBC)."""
    path = Path(path)
    if path.suffix.lower() in (".blf", ".asc", ".log", ".trc"):
        return _can_feedback(path)
    return _serial_feedback(path)


def _serial_feedback(path: Path) -> dict[int, list[dict]]:
    from hal.protocol import FrameDecoder, MsgType
    from hal.raw_capture import read_serial_capture

    decoders: dict[int, FrameDecoder] = {}
    out: dict[int, list[dict]] = {}
    for record in read_serial_capture(path):
        if record.direction != "rx":
            continue
        for message in decoders.setdefault(record.board, FrameDecoder()).feed(record.data):
            if message.type == MsgType.FEEDBACK:
                out.setdefault(message.board, []).append(message.values)
    return out


def _can_feedback(path: Path) -> dict[int, list[dict]]:
    import can

    from hal.dbc import load_dbc
    from hal.protocol import MsgType, split_can_id

    database = load_dbc()
    out: dict[int, list[dict]] = {}
    try:
        frames = list(can.LogReader(str(path)))
    except Exception as exc:  # python-can raises assorted errors for foreign or damaged traces
        raise LogError(path, f"not a readable CAN trace: {exc}") from None
    for frame in frames:
        board, mtype = split_can_id(frame.arbitration_id)
        if mtype == MsgType.FEEDBACK and frame.is_rx:
            out.setdefault(board, []).append(database.decode_message(frame.arbitration_id, bytes(frame.data), scaling=False))
    return out


def check_raw_traffic(log: RunLog, raw_path: str | Path) -> RawCheck:
    """Every tick a board answered (link OK) must hold that board's next FEEDBACK frame, field for field."""
    frames = decoded_feedback(raw_path)
    result = RawCheck(frames=sum(len(v) for v in frames.values()), compared=0, mismatches=0)
    for index, entry in enumerate(_boards(log)):
        logged = _logged_feedback(log, index + 1, entry["cylinders"])
        recorded = np.array([[f[name] for name in FIELDS] for f in frames.get(entry["id"], [])], dtype=np.float64)
        _compare_board(result, entry["id"], logged, recorded)
    return result


def _boards(log: RunLog) -> list[dict]:
    boards = ((log.metadata.get("config") or {}).get("boards") or {}).get("board")
    if not boards:
        return [{"id": b, "cylinders": (2 * b - 1, 2 * b)} for b in (1, 2, 3)]
    return [{"id": int(b["id"]), "cylinders": tuple(b["cylinders"])} for b in boards]


def _logged_feedback(log: RunLog, slot: int, cylinders) -> tuple[np.ndarray, np.ndarray]:
    """(ticks, rows of FIELDS) of the ticks in which board slot `slot` (1..3) answered."""
    ok = log.column(f"link_{slot}") == 0
    rows = np.column_stack([log.column(f"adc_{cylinders[0]}"), log.column(f"adc_{cylinders[1]}"),
                            log.column(f"dio_in_{slot}"), log.column(f"status_{slot}")])
    return log.column("tick")[ok], rows[ok]


def _compare_board(result: RawCheck, board: int, logged, recorded: np.ndarray) -> None:
    """Walk the log's replies and the recorded frames together; frames the host did not use (start-up, late or
    stale replies) may be skipped, at most SKIP_WINDOW in a row, before a logged reply counts as a mismatch."""
    ticks, rows = logged
    result.compared += len(rows)
    cursor = 0
    for k, row in enumerate(rows):
        window = recorded[cursor:cursor + (len(recorded) if k == 0 else SKIP_WINDOW)]
        hits = np.flatnonzero(np.all(window == row, axis=1)) if len(window) else np.zeros(0, int)
        if hits.size:
            cursor += int(hits[0]) + 1
            continue
        result.mismatches += 1
        if len(result.first) < SHOWN:
            nearest = recorded[cursor].tolist() if cursor < len(recorded) else None
            result.first.append({"board": board, "tick": int(ticks[k]), "logged": row.tolist(), "recorded": nearest})
        cursor += 1
