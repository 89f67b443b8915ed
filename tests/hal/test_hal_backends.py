"""SerialBackend and CanBackend against in-process emulated boards: open, exchange, errors as values, records."""
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest

from hal.backend import BackendError, BoardStatus, LinkError
from hal.can_backend import CanBackend
from hal.raw_capture import read_serial_capture
from hal.protocol import FrameDecoder, MsgType
from hal.serial_backend import SerialBackend
from rig.config import parse_config

sys.path.insert(0, str(Path(__file__).parent))
from hal_helpers import enabled, run_ticks  # noqa: E402

BACKENDS = {"serial": SerialBackend, "can": CanBackend}


def first_ok(backend, cmd, ticks=10):
    """The first all-OK feedback within a few ticks (a single late reply on a loaded machine is allowed)."""
    for fb in run_ticks(backend, cmd, ticks):
        if fb.all_ok:
            return fb
    raise AssertionError(f"no tick with every board OK in {ticks} ticks")


@pytest.fixture(params=["serial", "can"])
def boards(request, pty_boards, can_boards):
    start = pty_boards if request.param == "serial" else can_boards
    return request.param, start


def test_open_identifies_and_configures_every_board(boards):
    kind, start = boards
    cfg, emulator = start({"safety": {"watchdog_timeout_s": 0.05}})
    backend = BACKENDS[kind](cfg)
    infos = backend.open()
    backend.close()
    assert [(i["board"], i["watchdog_ms"], i["channels"], i["adc_bits"]) for i in infos] == [(b, 50, 2, 12) for b in (1, 2, 3)]
    assert all(fw.watchdog_s == pytest.approx(0.05) for fw in emulator.boards.values())


def test_exchange_maps_cylinders_and_moves_the_plant(boards):
    kind, start = boards
    cfg, emulator = start()
    backend = BACKENDS[kind](cfg)
    infos = backend.open()
    assert [i["board"] for i in infos] == [1, 2, 3] and all(i["firmware"] == "1.0" for i in infos)
    cmd = enabled(np.array([2.0, -2.0, 2.0, -2.0, 2.0, -2.0]))
    start_m = emulator.rig.plant.position_m.copy()
    fbs = run_ticks(backend, cmd, 31)
    backend.close()
    last = next(fb for fb in reversed(fbs) if fb.all_ok)
    np.testing.assert_allclose(last.position_m, backend.cal.counts_to_m(last.adc_counts))
    moved = last.position_m - start_m
    assert np.all(moved[0::2] > 0.002) and np.all(moved[1::2] < -0.002)  # expanding / retracting cylinders
    np.testing.assert_allclose(emulator.rig.plant.position_m, last.position_m, atol=0.003)
    assert list(last.dac_counts) == list(backend.cal.volts_to_counts(cmd.valve_v))
    stats = backend.link_stats()
    assert set(stats) == {"board1", "board2", "board3"}
    for s in stats.values():  # a reply may be late on a loaded machine, but none is lost or damaged
        assert s["crc_errors"] == 0 and s["misses"] <= 2
        assert s["frames_received"] >= s["frames_sent"] - 1
        assert s["rtt_us"]["p50"] > 0 and s["rtt_us"]["samples"] >= 28


def test_watchdog_trip_is_seen_by_the_host_as_fault_and_cleared_explicitly(boards):
    kind, start = boards
    cfg, emulator = start()
    backend = BACKENDS[kind](cfg)
    backend.open()
    run_ticks(backend, enabled(1.0), 5)
    time.sleep(0.1)  # the host goes quiet: every board's watchdog trips
    fb = backend.exchange(enabled(1.0))
    assert np.all(fb.link == LinkError.FAULT)
    assert np.all(fb.status & BoardStatus.WATCHDOG_TRIPPED)
    assert np.all(emulator.rig.dac_counts == backend.cal.zero_volt_counts)
    assert backend.exchange(enabled(1.0)).link.tolist() == [LinkError.FAULT] * 3  # still latched
    backend.clear_faults()
    fb = first_ok(backend, enabled(1.0))
    assert np.all(fb.status == 0)
    assert all(s["last_fault"]["cause"] == "watchdog" for s in backend.link_stats().values())
    backend.close()


def test_close_zeroes_the_valves_and_disables(boards):
    kind, start = boards
    cfg, emulator = start()
    backend = BACKENDS[kind](cfg)
    backend.open()
    run_ticks(backend, enabled(3.0), 3)
    backend.close()
    time.sleep(0.01)
    assert np.all(emulator.rig.dac_counts == backend.cal.zero_volt_counts)
    assert all(fw.dio_out == 0 for fw in emulator.boards.values())
    backend.close()  # safe twice


def test_dropped_and_corrupted_replies_are_counted_not_raised(boards):
    kind, start = boards
    faults = {"boards": {"emulator": {"faults": {"drop_rate": 0.2, "corrupt_rate": 0.2, "seed": 5}}}}
    cfg, _emulator = start(emulator_extra=faults)
    backend = BACKENDS[kind](cfg)
    backend.open()
    fbs = run_ticks(backend, enabled(0.5), 60)
    stats = backend.link_stats()
    backend.close()
    links = np.array([fb.link for fb in fbs])
    misses = sum(s["misses"] for s in stats.values())
    assert misses == np.count_nonzero(links == LinkError.MISS) > 20
    if kind == "serial":
        assert sum(s["crc_errors"] for s in stats.values()) > 5
    else:
        assert stats["board1"]["bus_error_frames"] > 5


def test_wrong_firmware_is_refused_with_a_clear_message(boards):
    kind, start = boards
    cfg, _emulator = start(emulator_extra={"boards": {"emulator": {"fw_version": [2, 1]}}})
    with pytest.raises(BackendError, match=r"board 1 .*firmware 2\.1"):
        BACKENDS[kind](cfg).open()


def test_adc_bits_mismatch_is_refused(pty_boards):
    cfg, _emulator = pty_boards(extra={"cylinders": {"adc_bits": 14}}, emulator_extra={"cylinders": {"adc_bits": 12}})
    with pytest.raises(BackendError, match="ADC is 12 bits, cylinders.adc_bits = 14"):
        SerialBackend(cfg).open()


def test_silent_board_is_a_miss_and_nan_commands_never_reach_a_valve(pty_boards):
    cfg, emulator = pty_boards()
    backend = SerialBackend(cfg)
    backend.open()
    emulator.faults.silent.add(2)
    cmd = enabled(np.array([np.nan, 1.0, 1.0, 1.0, 1.0, 1.0]))
    fbs = run_ticks(backend, cmd, 5)
    assert all(fb.link[1] == LinkError.MISS for fb in fbs)
    assert any(fb.link[0] == fb.link[2] == LinkError.OK for fb in fbs)
    assert all(fb.dac_counts[0] == backend.cal.zero_volt_counts for fb in fbs)
    assert backend.link_stats()["board2"]["misses"] == 5
    backend.close()


def test_loop_url_opens_and_exchange_reports_misses_without_raising():
    table = {"boards": {"transport": "serial", "board": [{"id": b, "cylinders": [2 * b - 1, 2 * b], "port": "loop://"} for b in (1, 2, 3)]}}
    cfg = parse_config("", "<test>", table)
    backend = SerialBackend(cfg)
    backend._open_transport()  # no board behind loop://: our own frames come back and are ignored
    fb = backend.exchange(enabled(1.0))
    assert fb.link.tolist() == [LinkError.MISS] * 3
    backend._close_transport()


def test_missing_port_is_a_user_error():
    table = {"boards": {"transport": "serial", "board": [{"id": b, "cylinders": [2 * b - 1, 2 * b], "port": f"/dev/nonexistent{b}"} for b in (1, 2, 3)]}}
    with pytest.raises(BackendError, match=r"boards.board\[0\].port = '/dev/nonexistent1'"):
        SerialBackend(parse_config("", "<test>", table)).open()


def test_serial_raw_capture_holds_every_frame(pty_boards, tmp_path):
    cfg, _emulator = pty_boards()
    path = tmp_path / "raw.cap"
    backend = SerialBackend(cfg, raw_log_path=str(path))
    backend.open()
    run_ticks(backend, enabled(0.0), 10)
    backend.close()
    records = read_serial_capture(path)
    tx = [r for r in records if r.direction == "tx" and r.board == 1]
    rx = FrameDecoder().feed(b"".join(r.data for r in records if r.direction == "rx" and r.board == 1))
    commands = [m for m in FrameDecoder().feed(b"".join(r.data for r in tx)) if m.type == MsgType.COMMAND]
    assert len(commands) == 11 and sum(m.type == MsgType.FEEDBACK for m in rx) == 11
    assert all(b.t_s >= a.t_s for a, b in zip(records, records[1:]))


@pytest.mark.parametrize("suffix", [".asc", ".blf"])
def test_can_raw_log_is_readable_by_python_can(can_boards, tmp_path, suffix):
    cfg, _emulator = can_boards()
    path = tmp_path / f"raw{suffix}"
    backend = CanBackend(cfg, raw_log_path=str(path))
    backend.open()
    run_ticks(backend, enabled(0.0), 10)
    backend.close()
    frames = list(can.LogReader(str(path)))
    ids = [f.arbitration_id for f in frames]
    assert ids.count(0x113) == 11 and ids.count(0x11B) == 11  # board 1 COMMAND and FEEDBACK


def test_line_baud_holds_replies_back_by_the_wire_time(pty_boards):
    cfg, _emulator = pty_boards(emulator_extra={"boards": {"emulator": {"line_baud": 115200}}})
    backend = SerialBackend(cfg)
    backend.open()
    run_ticks(backend, enabled(0.0), 20)
    stats = backend.link_stats()
    backend.close()
    wire_us = 10 * (12 + 14) / 115200 * 1e6  # COMMAND + FEEDBACK frames, 8N1
    for s in stats.values():
        assert wire_us <= s["rtt_us"]["p50"] < wire_us + 3000


def test_a_second_host_cannot_open_the_same_ports(pty_boards):
    cfg, _emulator = pty_boards()
    first = SerialBackend(cfg)
    first.open()
    with pytest.raises(BackendError, match="cannot open"):
        SerialBackend(cfg).open()
    first.close()
