"""Injected transport faults (issue 9, transport side) reach the host as values: counted, never raised."""
import sys
from pathlib import Path

import numpy as np

from hal.backend import BoardStatus, LinkError
from hal.can_backend import CanBackend
from hal.serial_backend import SerialBackend

sys.path.insert(0, str(Path(__file__).parent))
from hal_helpers import enabled, run_ticks  # noqa: E402


def faults(**values):
    return {"boards": {"emulator": {"faults": values}}}


def open_serial(pty_boards, **fault_values):
    cfg, emulator = pty_boards(emulator_extra=faults(**fault_values))
    backend = SerialBackend(cfg)
    backend.open()
    return backend, emulator


def test_board_reset_mid_run_is_a_fault_until_cleared_and_reconfigured(pty_boards):
    backend, emulator = open_serial(pty_boards, reset_board=2, reset_at_s=0.1)
    fbs = run_ticks(backend, enabled(1.0), 30)
    assert fbs[-1].link[1] == LinkError.FAULT and fbs[-1].link[0] == LinkError.OK
    assert backend.link_stats()["board2"]["last_fault"]["cause"] == "board_reset"
    assert np.all(emulator.rig.dac_counts[[2, 3]] == backend.cal.zero_volt_counts)
    backend.clear_faults()
    fb = run_ticks(backend, enabled(1.0), 3)[-1]
    assert fb.link[1] == LinkError.OK
    assert emulator.boards[2].watchdog_s == backend.watchdog_ms / 1000  # configuration restored
    backend.close()


def test_disconnected_port_reads_as_disconnected(pty_boards):
    backend, _emulator = open_serial(pty_boards, disconnect_board=3, disconnect_at_s=0.05)
    fbs = run_ticks(backend, enabled(0.0), 20)
    assert fbs[-1].link[2] == LinkError.DISCONNECTED
    assert fbs[-1].link[0] == LinkError.OK
    assert backend.link_stats()["board3"]["disconnects"] == 1
    backend.close()


def test_delayed_replies_are_late_not_current(pty_boards):
    backend, _emulator = open_serial(pty_boards, delay_rate=0.3, delay_s=0.015, seed=2)
    fbs = run_ticks(backend, enabled(0.0), 60)
    stats = backend.link_stats()
    backend.close()
    late = sum(s["late_replies"] for s in stats.values())
    assert late > 10
    assert all(np.all(fb.seq_echo[fb.link == LinkError.OK] == fb.seq_echo[fb.link == LinkError.OK][0]) for fb in fbs if np.any(fb.link == LinkError.OK))


def test_garbage_between_frames_is_skipped_without_losing_replies(pty_boards):
    backend, _emulator = open_serial(pty_boards, garbage_rate=0.5, seed=4)
    run_ticks(backend, enabled(0.0), 40)
    stats = backend.link_stats()
    backend.close()
    assert sum(s["garbage_bytes"] for s in stats.values()) > 20
    for s in stats.values():
        assert s["frames_received"] >= s["frames_sent"] - 1  # nothing lost to the garbage


def test_estop_latches_every_board_and_clear_is_refused_while_pressed(can_boards):
    cfg, emulator = can_boards(emulator_extra=faults(estop_at_s=0.05))
    backend = CanBackend(cfg)
    backend.open()
    fb = run_ticks(backend, enabled(2.0), 15)[-1]
    assert np.all(fb.link == LinkError.FAULT)
    assert np.all(fb.status & BoardStatus.ESTOP_LATCHED)
    assert np.all(emulator.rig.dac_counts == backend.cal.zero_volt_counts)
    backend.clear_faults()
    assert np.all(run_ticks(backend, enabled(2.0), 2)[-1].link == LinkError.FAULT)
    backend.close()


def test_can_bus_off_reads_as_disconnected_then_recovers_to_latched_faults(can_boards):
    cfg, _emulator = can_boards(emulator_extra=faults(bus_off_at_s=0.05, bus_off_s=0.2))
    backend = CanBackend(cfg)
    backend.open()
    fbs = run_ticks(backend, enabled(0.0), 40)
    links = np.array([fb.link for fb in fbs])
    assert np.any(np.all(links == LinkError.DISCONNECTED, axis=1))  # during bus-off
    assert np.all(links[-1] == LinkError.FAULT)  # after: the boards' watchdogs tripped meanwhile
    assert backend.link_stats()["board1"]["bus_off_events"] == 1
    backend.clear_faults()
    assert np.all(run_ticks(backend, enabled(0.0), 2)[-1].link == LinkError.OK)
    backend.close()


def test_slcan_adapter_gone_reads_as_disconnected():
    from rig.config import parse_config
    from sim_backend.emulator import BoardEmulator, EmulatorThread
    from sim_backend.emulator_plant import IntegratorPlant
    from sim_backend.emulator_transport import SlcanTransport

    transport = SlcanTransport([1, 2, 3])
    table = {"boards": {"transport": "can", "reply_timeout_s": 0.009, "emulator": {"plant": "integrator"},
                        "can": {"interface": "slcan", "channel": transport.pty.path, "options": {"sleep_after_open": 0}}}}
    cfg = parse_config("", "<test>", table)
    thread = EmulatorThread(BoardEmulator(cfg, IntegratorPlant(cfg), transport))
    thread.thread.start()
    backend = CanBackend(cfg)
    backend.open()
    assert any(fb.all_ok for fb in run_ticks(backend, enabled(0.0), 5))
    thread.stop()  # the adapter's pty closes, as when a USB-CAN adapter is unplugged
    fb = run_ticks(backend, enabled(0.0), 3)[-1]
    assert fb.link.tolist() == [LinkError.DISCONNECTED] * 3
    assert all(s["disconnects"] == 1 for s in backend.link_stats().values())
    backend.close()
