"""hal.slcan_bus: the bulk line reader gives python-can's frames, in order, however the adapter's bytes arrive."""
from __future__ import annotations

import os
import time
import tty

import can
import pytest

from hal.slcan_bus import BulkReadSlcanBus


@pytest.fixture()
def adapter():
    """A pty whose master end plays the adapter; the bus under test opens the slave end."""
    master, slave = os.openpty()
    tty.setraw(slave)
    bus = BulkReadSlcanBus(channel=os.ttyname(slave), bitrate=None, sleep_after_open=0)
    os.read(master, 4096)  # what the bus said when it opened (close/open commands)
    yield master, bus
    bus.shutdown()
    os.close(master)
    os.close(slave)


def frames(bus: can.BusABC, count: int, timeout_s: float = 0.5) -> list[can.Message]:
    out, deadline = [], time.monotonic() + timeout_s
    while len(out) < count and time.monotonic() < deadline:
        frame = bus.recv(timeout=0.05)
        if frame is not None:
            out.append(frame)
    return out


def test_several_lines_in_one_write_come_out_as_frames_in_order(adapter):
    master, bus = adapter
    os.write(master, b"z\rt1118" + b"01" * 8 + b"\rt1228AABBCCDDEEFF0011\rt1332BEEF\r")
    got = frames(bus, 3)
    assert [f.arbitration_id for f in got] == [0x111, 0x122, 0x133]
    assert bytes(got[2].data) == b"\xbe\xef" and bytes(got[1].data) == bytes.fromhex("AABBCCDDEEFF0011")


def test_a_line_split_across_writes_is_one_frame(adapter):
    master, bus = adapter
    os.write(master, b"t12")
    assert bus.recv(timeout=0.01) is None  # half a line is not a frame
    os.write(master, b"34DEADBEEF\r")
    got = frames(bus, 1)
    assert len(got) == 1 and got[0].arbitration_id == 0x123 and bytes(got[0].data) == b"\xde\xad\xbe\xef"


def test_a_refusal_bell_ends_a_line_like_cr(adapter):
    master, bus = adapter
    os.write(master, b"\at1011FF\r")
    got = frames(bus, 1)
    assert [f.arbitration_id for f in got] == [0x101]


def test_a_non_ascii_line_is_dropped_alone_and_said(adapter):
    master, bus = adapter
    os.write(master, b"t1\xff11FF\rt1021AA\r")
    with pytest.raises(can.CanOperationError, match="not ASCII"):
        bus.recv(timeout=0.2)
    got = frames(bus, 1)
    assert [f.arbitration_id for f in got] == [0x102]  # the next line is not lost behind the bad one


def test_nothing_waiting_returns_none_within_the_timeout(adapter):
    _master, bus = adapter
    start = time.monotonic()
    assert bus.recv(timeout=0.02) is None
    assert time.monotonic() - start < 0.5
