"""Raw traffic vs run log: decode the recorded board replies (serial capture or CAN trace) and check the log saw exactly them."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hal.transports import WIRE_TRANSPORTS, capture_transport
from runlog.reader import RunLog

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
    return capture_transport(path).recorded_feedback(Path(path))


def sibling_raw_traffic(log: RunLog) -> str | None:
    """The raw traffic recorded beside the log ([logging] raw_traffic = true), if there is one."""
    if log.source_format != "arrow":
        return None
    for transport in WIRE_TRANSPORTS.values():
        candidate = log.path.with_suffix(transport.raw_suffix)
        if candidate.exists():
            return str(candidate)
    return None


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
