"""Host gone mid-run (the CLI killed with SIGKILL): every board's own watchdog zeroes its valves within its timeout."""
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from hil_runs import CONFIGS, platformd  # noqa: E402

from hal.backend import BoardStatus  # noqa: E402
from hal.ports_file import write_ports_file  # noqa: E402
from rig.config import load_config  # noqa: E402
from sim_backend.emulator import BoardEmulator, EmulatorThread, make_plant  # noqa: E402
from sim_backend.emulator_transport import PtyTransport  # noqa: E402

RESOLUTION_S = 0.002  # the emulator checks its watchdogs every 1 ms (sim_backend.emulator.IDLE_WAIT_S), plus a GIL hand-over
MARGIN_S = 0.010  # this test's thread shares the emulator's process: a stall's margin on a busy machine


def test_board_watchdogs_zero_the_valves_when_the_host_dies(tmp_path):
    config = CONFIGS["serial"]
    cfg = load_config(config)
    transport = PtyTransport([b.id for b in cfg.boards.board])
    emulator = BoardEmulator(cfg, make_plant(cfg), transport)
    emulator.warm_up()
    latches = []  # (board, bits, emulator time) of every latch
    for board_id, fw in emulator.boards.items():
        def record(bits, code, now, _fw=fw, _latch=fw._latch, _id=board_id):
            latches.append((_id, int(bits), now, _fw.last_command_t))
            return _latch(bits, code, now)
        fw._latch = record
    thread = EmulatorThread(emulator)
    thread.thread.start()
    write_ports_file(tmp_path / cfg.boards.ports_file, transport.ports_entry())
    host = platformd(["--config", str(config), "--duration", "20"], tmp_path)
    try:
        deadline = time.monotonic() + 60
        while not np.any(emulator.rig.dac_counts != emulator.rig.cal.zero_volt_counts) or emulator.commands_received < 150:
            assert host.poll() is None and time.monotonic() < deadline, host.communicate()[1][-2000:]
            time.sleep(0.01)
        os.kill(host.pid, signal.SIGKILL)
        host.wait(timeout=10)
        time.sleep(0.2)
    finally:
        if host.poll() is None:
            host.kill()
        thread.stop()
    trips = [(b, now - last) for b, bits, now, last in latches if bits & BoardStatus.WATCHDOG_TRIPPED]
    assert sorted(b for b, _ in trips) == [1, 2, 3], latches
    limit = cfg.safety.watchdog_timeout_s
    for board, silent_s in trips:
        assert limit < silent_s <= limit + RESOLUTION_S + MARGIN_S, f"board {board} tripped {1e3 * silent_s:.1f} ms after its last command"
    assert np.all(emulator.rig.dac_counts == emulator.rig.cal.zero_volt_counts)
    assert all(fw.status & BoardStatus.FAULT_LATCHED and fw.dio_out == 0 for fw in emulator.boards.values())
