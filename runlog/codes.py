"""The run log's coded columns: supervisor states, fault flags (used by controller.safety), and their value tables."""
from __future__ import annotations

import enum

from hal.backend import BoardStatus, DioIn, LinkError
from runlog.schema import SEGMENTS


class State(enum.IntEnum):
    """The supervisor's state, as the `state` column stores it."""

    INIT = 0
    READY = 1
    RUNNING = 2
    STOPPING = 3
    SAFE = 4
    FAULT = 5


class FaultFlag(enum.IntFlag):
    """The supervisor's fault bits, as the `fault_flags` column stores them (OR of every flag raised so far)."""

    ESTOP = 1
    COMMS = 2
    BOARD_FAULT = 4
    LVDT_RAIL = 8
    LVDT_JUMP = 16
    LVDT_FROZEN = 32
    VALVE_POWER = 64
    SOFT_LIMIT = 128  # informational: a command was cut at a soft stroke limit
    VELOCITY_LIMIT = 256  # informational: a command was cut at the velocity limit
    LIMIT_SWITCH = 512  # an end-of-stroke switch reported by a board (dio_in bit 1)
    OPERATOR_STOP = 1024  # the operator's "stop now" (valves to zero at once, no move home; controller/safety.py)


def _table(kind: str, columns: list[str], values: dict[int, str]) -> dict:
    """One value table as JSON holds it: number keys as text ("2": "RUNNING"); kind 'enum' or 'bits'."""
    return {"kind": kind, "columns": columns, "values": {str(number): name for number, name in values.items()}}


def value_tables() -> dict:
    """Every coded column's table: an enum column holds one of `values`, a bits column an OR of them."""
    boards = (1, 2, 3)
    return {
        "state": _table("enum", ["state"], {s.value: s.name for s in State}),
        "segment": _table("enum", ["segment"], {0: "none", **{code: name for name, code in SEGMENTS.items()}}),
        "fault_flags": _table("bits", ["fault_flags"], {f.value: f.name for f in FaultFlag}),
        "link": _table("enum", [f"link_{b}" for b in boards], {e.value: e.name for e in LinkError}),
        "dio_in": _table("bits", [f"dio_in_{b}" for b in boards], {f.value: f.name for f in DioIn}),
        "status": _table("bits", [f"status_{b}" for b in boards], {f.value: f.name for f in BoardStatus}),
    }


def tables_of(metadata: dict) -> dict:
    """The value tables a log carries, over today's for any it lacks (a log written before they were recorded)."""
    tables = metadata.get("value_tables")
    return {**value_tables(), **(tables if isinstance(tables, dict) else {})}


def enum_name(table: dict, value: float) -> str:
    """The name of an enum column's value; an unknown number reads as its digits."""
    number = int(value)
    return table["values"].get(str(number), str(number))


def bit_names(table: dict, value: float) -> list[str]:
    """The names of the bits set in a bits column's value, lowest bit first; unknown bits as 'bit N'."""
    number = int(value)
    names = []
    for bit in range(number.bit_length()):
        if number >> bit & 1:
            names.append(table["values"].get(str(1 << bit), f"bit {bit}"))
    return names
