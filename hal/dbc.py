"""hal/boards.dbc: generated from hal.protocol.MESSAGES (python -m hal.dbc) and loaded with cantools."""
from __future__ import annotations

import sys
from functools import lru_cache
from pathlib import Path

import cantools
from cantools.database.can import Database, Message, Node, Signal

from hal.protocol import MESSAGES, MsgType, can_id

DBC_PATH = Path(__file__).with_name("boards.dbc")
BOARD_IDS = range(1, 16)  # every id the [boards] config accepts


def message_name(board: int, mtype: MsgType) -> str:
    return f"{mtype.name}_B{board}"


def build_database() -> Database:
    messages = []
    for board in BOARD_IDS:
        for spec in MESSAGES.values():
            signals = [
                Signal(
                    name=s.name,
                    start=s.start,
                    length=s.bits,
                    byte_order="little_endian",
                    is_signed=False,
                    unit=s.unit or None,
                    comment=s.comment or None,
                    minimum=0,
                    maximum=(1 << s.bits) - 1,
                )
                for s in spec.signals
            ]
            sender = "HOST" if spec.sender == "host" else f"BOARD{board}"
            messages.append(
                Message(
                    frame_id=can_id(board, spec.type),
                    name=message_name(board, spec.type),
                    length=spec.length,
                    signals=signals,
                    senders=[sender],
                    comment=spec.comment,
                )
            )
    nodes = [Node("HOST", "platformd host")] + [Node(f"BOARD{b}", f"motion board {b}") for b in BOARD_IDS]
    return Database(messages=messages, nodes=nodes, version="platformd-boards-1")


def dbc_text() -> str:
    return build_database().as_dbc_string()


@lru_cache(maxsize=1)
def load_dbc(path: str = str(DBC_PATH)) -> Database:
    return cantools.database.load_file(path)


def main() -> int:
    DBC_PATH.write_text(dbc_text(), encoding="utf-8")
    print(f"wrote {DBC_PATH} ({len(BOARD_IDS) * len(MESSAGES)} messages)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
