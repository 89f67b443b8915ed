"""docs/protocol.md matches the code; the ports file handshake of sim-boards."""
import json
import os
from pathlib import Path

import pytest

from hal.backend import BackendError
from hal.ports_file import remove_ports_file, wait_for_ports_file, write_ports_file
from hal.protocol_doc import message_tables

ROOT = Path(__file__).resolve().parents[2]


def test_protocol_doc_holds_the_generated_message_tables():
    doc = (ROOT / "docs" / "protocol.md").read_text(encoding="utf-8")
    assert message_tables() in doc, "regenerate with `python -m hal.protocol_doc` and paste into docs/protocol.md"


def test_protocol_doc_example_capture_lines_decode():
    from hal.protocol import FrameDecoder, MsgType

    doc = (ROOT / "docs" / "protocol.md").read_text(encoding="utf-8")
    lines = [line.split() for line in doc.splitlines() if line.startswith("0.00")]
    frames = [FrameDecoder().feed(bytes.fromhex(parts[3])) for parts in lines]
    assert [f[0].type for f in frames] == [MsgType.COMMAND, MsgType.FEEDBACK]


def test_ports_file_round_trip_and_removal(tmp_path):
    path = tmp_path / "ports.json"
    write_ports_file(path, {"transport": "serial", "ports": {"1": "/dev/pts/9"}})
    assert wait_for_ports_file(path, "serial", 0.1)["ports"] == {"1": "/dev/pts/9"}
    remove_ports_file(path)
    assert not path.exists()


def test_stale_or_foreign_ports_file_is_refused_with_advice(tmp_path):
    path = tmp_path / "ports.json"
    path.write_text(json.dumps({"pid": 2**22 + 12345, "transport": "serial", "ports": {}}))
    with pytest.raises(BackendError, match="which is gone.*platformd sim-boards"):
        wait_for_ports_file(path, "serial", 0.1)
    path.write_text(json.dumps({"pid": os.getpid(), "transport": "can"}))
    with pytest.raises(BackendError, match="is for transport 'can'"):
        wait_for_ports_file(path, "serial", 0.1)
    with pytest.raises(BackendError, match="does not exist"):
        wait_for_ports_file(tmp_path / "missing.json", "serial", 0.1)


def test_config_doc_shows_real_defaults_and_the_default_board_table():
    from rig.config_doc import render

    doc = render()
    assert "PydanticUndefined" not in doc
    assert "| `boards.board.id` | int | required |" in doc
    assert "`{id = 1, cylinders = [1, 2], port = ''}`; `{id = 2, cylinders = [3, 4], port = ''}`" in doc
    assert "| `boards.can.options` | dict | `{}` |" in doc
    assert "one of 'sim', 'serial', 'can', 'replay'" in doc


def test_board_check_clauses_are_the_numbered_clauses_of_protocol_section_5():
    import re

    from hal.conformance import CLAUSE_NAMES

    doc = (ROOT / "docs" / "protocol.md").read_text(encoding="utf-8")
    section = doc[doc.index("## 5. Board behaviour") : doc.index("### Host side")]
    numbers = [int(n) for n in re.findall(r"^(\d+)\. \*\*", section, flags=re.M)]
    assert numbers == sorted(CLAUSE_NAMES) == list(range(1, 13))
    assert "platformd board-check" in doc[doc.index("## 9."):]
