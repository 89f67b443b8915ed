"""Fixtures for the HAL tests: in-process emulated boards on ptys or a virtual CAN bus."""
import itertools
import sys

import can
import pytest

from rig.config import merge_tables, parse_config
from sim_backend.emulator import BoardEmulator, EmulatorThread
from sim_backend.emulator_plant import IntegratorPlant
from sim_backend.emulator_transport import CanBusTransport, PtyTransport

BOARDS = ((1, (1, 2)), (2, (3, 4)), (3, (5, 6)))
_channels = itertools.count()


def _config(transport: str, extra: dict | None, board_ports=None):
    # generous reply timeout: emulator and host share one process (and the GIL) on a busy machine
    table = {"boards": {"transport": transport, "reply_timeout_s": 0.009, "emulator": {"plant": "integrator"}}}
    if board_ports:
        table["boards"]["board"] = [{"id": b, "cylinders": list(c), "port": board_ports[b]} for b, c in BOARDS]
    return parse_config("", "<test>", merge_tables(table, extra or {}))


@pytest.fixture(autouse=True)
def quick_gil_handoff():
    """Emulator thread and host share the GIL: hand it over every 0.5 ms instead of 5 ms."""
    before = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)
    yield
    sys.setswitchinterval(before)


@pytest.fixture
def pty_boards():
    """start(extra config) -> (cfg, emulator) with three boards on ptys, stopped after the test."""
    threads = []

    def start(extra=None, emulator_extra=None):
        transport = PtyTransport([b for b, _ in BOARDS])
        ports = {b: transport.ptys[b].path for b, _ in BOARDS}
        cfg = _config("serial", extra, ports)
        emu_cfg = _config("serial", merge_tables(extra or {}, emulator_extra or {}), ports)
        emulator = BoardEmulator(emu_cfg, IntegratorPlant(emu_cfg), transport)
        thread = EmulatorThread(emulator)
        thread.thread.start()
        threads.append(thread)
        return cfg, emulator

    yield start
    for thread in threads:
        thread.stop()


@pytest.fixture
def can_boards():
    """start(extra config) -> (cfg, emulator) with three boards on a private virtual CAN channel."""
    threads = []

    def start(extra=None, emulator_extra=None):
        channel = f"hal-test-{next(_channels)}"
        base = merge_tables({"boards": {"can": {"interface": "virtual", "channel": channel}}}, extra or {})
        cfg = _config("can", base)
        emu_cfg = _config("can", merge_tables(base, emulator_extra or {}))
        bus = can.Bus(interface="virtual", channel=channel)
        emulator = BoardEmulator(emu_cfg, IntegratorPlant(emu_cfg), CanBusTransport(bus, [b for b, _ in BOARDS]))
        thread = EmulatorThread(emulator)
        thread.thread.start()
        threads.append(thread)
        return cfg, emulator

    yield start
    for thread in threads:
        thread.stop()
