"""The ports file is written atomically: a reader sees the old file or the whole new one, never a temporary left behind."""
import json
import os

import pytest

from hal import ports_file
from hal.ports_file import wait_for_ports_file, write_ports_file


def test_a_failed_replace_keeps_the_old_file_and_leaves_no_temporary(tmp_path, monkeypatch):
    path = tmp_path / "ports.json"
    write_ports_file(path, {"transport": "serial", "ports": {"1": "/dev/pts/1"}})

    def broken_replace(src, dst):
        raise OSError("disk gone")

    monkeypatch.setattr(ports_file.os, "replace", broken_replace)
    with pytest.raises(OSError, match="disk gone"):
        write_ports_file(path, {"transport": "serial", "ports": {"1": "/dev/pts/2"}})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ports.json"]
    assert json.loads(path.read_text())["ports"] == {"1": "/dev/pts/1"}


def test_the_new_file_appears_whole_through_a_temporary_in_the_same_directory(tmp_path, monkeypatch):
    path = tmp_path / "sub" / "ports.json"
    seen = []
    real_replace = os.replace

    def watching_replace(src, dst):
        seen.append((os.path.dirname(src), json.loads(open(src, encoding="utf-8").read())))
        real_replace(src, dst)

    monkeypatch.setattr(ports_file.os, "replace", watching_replace)
    write_ports_file(path, {"transport": "can", "interface": "slcan", "channel": "/dev/pts/4"})
    assert seen and seen[0][0] == str(path.parent) and seen[0][1]["channel"] == "/dev/pts/4"
    assert wait_for_ports_file(path, "can", 0.1)["channel"] == "/dev/pts/4"
    assert sorted(p.name for p in path.parent.iterdir()) == ["ports.json"]
