"""Link trouble from firmware and adapters written elsewhere (issue 13): noisy slcan lines, write timeouts, fault reports, foreign frames, silent boards."""
import os
import subprocess
import sys
import time
import tty
from pathlib import Path

import can
import numpy as np
import pytest
import serial

from hal.backend import BackendError, BoardNotAnswering, BoardStatus, LinkError
from hal.can_backend import CanBackend
from hal.protocol import FaultCode, MsgType, encode_frame, frame_length
from hal.ports_file import write_ports_file
from hal.raw_capture import read_serial_capture
from hal.serial_backend import SerialBackend
from rig.config import parse_config
from rig.errors import RuntimeFault
from sim_backend.emulator import BoardEmulator, EmulatorThread
from sim_backend.emulator_plant import IntegratorPlant
from sim_backend.emulator_transport import SlcanTransport

sys.path.insert(0, str(Path(__file__).parent))
from hal_helpers import enabled, run_ticks  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
# the emulated boards share this process (and its GIL): their watchdog gets a stall's margin, these tests are about the link
PATIENT = {"safety": {"watchdog_timeout_s": 0.2}}
PLATFORMD = str(ROOT / ".venv" / "bin" / "platformd")


# --- D6: a noisy slcan adapter line ---------------------------------------------------------------------------

class NoisySlcan(SlcanTransport):
    """The emulated slcan adapter, which puts one noise line before (or instead of) board 2's next FEEDBACK when armed."""

    def __init__(self, board_ids):
        super().__init__(board_ids)
        self.noise: bytes | None = None
        self.replace = False
        self.injected = 0

    def arm(self, noise: bytes, replace: bool) -> None:
        self.replace, self.noise = replace, noise

    def send(self, board_id, mtype, values, action="ok"):
        noise = self.noise
        if noise is not None and board_id == 2 and mtype == MsgType.FEEDBACK:
            self.noise = None
            self.pty.write(noise)
            self.injected += 1
            if self.replace:
                return
        super().send(board_id, mtype, values, action)


@pytest.fixture
def slcan_boards():
    """() -> (backend opened on an emulated slcan adapter, its NoisySlcan transport)."""
    started = []

    def start():
        transport = NoisySlcan([1, 2, 3])
        table = {"boards": {"transport": "can", "reply_timeout_s": 0.009, "emulator": {"plant": "integrator"},
                            "can": {"interface": "slcan", "channel": transport.pty.path, "options": {"sleep_after_open": 0}}},
                 **PATIENT}
        cfg = parse_config("", "<test>", table)
        thread = EmulatorThread(BoardEmulator(cfg, IntegratorPlant(cfg), transport))
        thread.thread.start()
        backend = CanBackend(cfg)
        started.append((backend, thread))
        backend.open()
        return backend, transport

    yield start
    for backend, thread in started:
        backend.close()
        thread.stop()


NOISE = {
    "short line": b"t1\r",  # python-can: IndexError reading the dlc
    "non-hex data": b"t12B8ZZ00000000000000\r",  # python-can: ValueError from bytearray.fromhex
    "non-ascii byte": b"t12B\xff\r",  # python-can: CanOperationError (UnicodeDecodeError), line left in its buffer
    "lone 0xff": b"\xff",  # glued to the next (valid) line: that whole line is undecodable
}


def _ride_through_noise(backend, transport, noise: bytes, replace: bool, events: int = 3):
    fbs = run_ticks(backend, enabled(0.0), 5)
    for _ in range(events):
        transport.arm(noise, replace)
        fbs += run_ticks(backend, enabled(0.0), 8)
    return fbs


@pytest.mark.parametrize("replace", [False, True], ids=["between frames", "instead of a reply"])
@pytest.mark.parametrize("name", list(NOISE))
def test_slcan_noise_line_is_counted_and_ridden_through(slcan_boards, name, replace):
    backend, transport = slcan_boards()
    fbs = _ride_through_noise(backend, transport, NOISE[name], replace)  # old code: IndexError / ValueError here
    links = np.array([fb.link for fb in fbs])
    stats = backend.link_stats()
    assert not np.any(links == LinkError.DISCONNECTED), f"{name}: noise read as a lost adapter"
    assert transport.injected == 3
    assert sum(s["crc_errors"] for s in stats.values()) >= 3, f"{name}: noise not counted"
    assert stats["board1"]["bus_undecodable_frames"] >= 3
    assert all(s["disconnects"] == 0 for s in stats.values())
    # ridden through: no board goes without a reply for as long as the miss limit (a kept bad line would make it every tick)
    assert _longest_bad_run(links) < backend.cfg.safety.comms_miss_limit
    assert np.any(np.all(links[-5:] == LinkError.OK, axis=1))


def _longest_bad_run(links: np.ndarray) -> int:
    longest = 0
    for board in links.T:
        run = 0
        for link in board:
            run = run + 1 if link != LinkError.OK else 0
            longest = max(longest, run)
    return longest


def test_bus_whose_recv_keeps_failing_is_disconnected(slcan_boards):
    backend, _transport = slcan_boards()
    assert run_ticks(backend, enabled(0.0), 3)[-1].all_ok

    def broken_recv(timeout=None):
        raise can.CanOperationError("adapter firmware crashed")

    backend.bus.recv = broken_recv
    fb = run_ticks(backend, enabled(0.0), 2)[-1]
    assert fb.link.tolist() == [LinkError.DISCONNECTED] * 3
    assert all(s["disconnects"] == 1 for s in backend.link_stats().values())


def test_one_failing_recv_on_any_interface_is_a_miss_not_a_disconnect(can_boards):
    cfg, _emulator = can_boards(PATIENT)  # python-can `virtual` bus: the guard is not slcan-specific
    backend = CanBackend(cfg)
    backend.open()
    real_recv, failures = backend.bus.recv, iter([ValueError("bad frame"), IndexError("short frame")])

    def flaky_recv(timeout=None):
        exc = next(failures, None)
        if exc is not None:
            raise exc
        return real_recv(timeout=timeout)

    run_ticks(backend, enabled(0.0), 2)
    backend.bus.recv = flaky_recv
    fbs = run_ticks(backend, enabled(0.0), 6)
    stats = backend.link_stats()
    backend.close()
    assert not any(LinkError.DISCONNECTED in fb.link for fb in fbs)
    assert fbs[-1].all_ok
    assert stats["board1"]["bus_undecodable_frames"] == 2
    assert sum(s["crc_errors"] for s in stats.values()) == 2


# --- D7: a serial write that times out after (part of) the frame went out ------------------------------------

class LoadedPort:
    """A real port whose write behaves like pyserial's posix write on a loaded machine.

    With a write timeout set, pyserial raises SerialTimeoutException once the time is up, even when
    os.write already took the whole frame (serialposix.py: the expiry check after the loop); with
    write_timeout = 0 it returns the count of one os.write. `share` of each frame gets out while armed,
    then the OS buffer stays full until disarmed.
    """

    def __init__(self, port, share: float):
        self._port = port
        self.share = share
        self.armed = False
        self.full = False

    def __getattr__(self, name):
        return getattr(self._port, name)

    def write(self, data):
        data = bytes(data)
        if not self.armed:
            return self._port.write(data)
        taken = 0 if self.full else max(1, int(len(data) * self.share))
        if taken:
            self._port.write(data[:taken])
            self.full = taken < len(data)
        if self._port.write_timeout:
            raise serial.SerialTimeoutException("Write timeout")
        return taken


def _serial_with_loaded_port(pty_boards, tmp_path, share):
    cfg, _emulator = pty_boards(PATIENT)
    capture = tmp_path / "raw.cap"
    backend = SerialBackend(cfg, raw_log_path=str(capture))
    backend.open()
    loaded = LoadedPort(backend.ports[1], share)
    backend.ports[1] = loaded
    run_ticks(backend, enabled(0.0), 3)
    return backend, loaded, capture


def _tx_lengths_of_board2(capture):
    return [len(r.data) for r in read_serial_capture(capture) if r.board == 2 and r.direction == "tx"]


def test_serial_write_timeout_after_a_complete_write_is_a_sent_frame(pty_boards, tmp_path):
    backend, loaded, capture = _serial_with_loaded_port(pty_boards, tmp_path, share=1.0)
    before = backend.link_stats()["board2"]
    loaded.armed = True
    fb = backend.exchange(enabled(0.0))
    loaded.armed = False
    after = backend.link_stats()["board2"]
    fbs = run_ticks(backend, enabled(0.0), 3)
    backend.close()
    assert after["send_errors"] == before["send_errors"]  # old code: one send error ...
    assert after["frames_sent"] == before["frames_sent"] + 1
    assert fb.link[1] == LinkError.OK  # ... and a miss for a command the board applied
    assert fbs[-1].all_ok
    sent = _tx_lengths_of_board2(capture)
    assert sent.count(frame_length(MsgType.COMMAND)) == 3 + 1 + 3 + 1  # every command, the one that timed out included (+1: close)
    assert set(sent) == {frame_length(t) for t in (MsgType.IDENTIFY, MsgType.CONFIGURE, MsgType.COMMAND)}


def test_serial_write_timeout_after_half_a_frame_is_a_send_error_with_the_half_captured(pty_boards, tmp_path):
    backend, loaded, capture = _serial_with_loaded_port(pty_boards, tmp_path, share=0.5)
    before = backend.link_stats()["board2"]
    loaded.armed = True
    fb = backend.exchange(enabled(0.0))
    loaded.armed = loaded.full = False
    after = backend.link_stats()["board2"]
    fbs = run_ticks(backend, enabled(0.0), 4)
    backend.close()
    assert after["send_errors"] == before["send_errors"] + 1
    assert after["frames_sent"] == before["frames_sent"]
    assert fb.link[1] == LinkError.MISS and after["misses"] == before["misses"] + 1
    assert fbs[-1].all_ok  # the board resynchronises on the next frame
    sent = _tx_lengths_of_board2(capture)
    whole = frame_length(MsgType.COMMAND)
    assert sent.count(whole // 2) == 1  # exactly what went out, once
    assert sent.count(whole) == 3 + 4 + 1  # the other commands (+1: close)


# --- D3: a FAULT_REPORT saying latched is a fault in the tick it is received -------------------------------

def _fault_report(emulator, board_id, status):
    values = {"seq": 0, "fault_code": int(FaultCode.WATCHDOG), "status": int(status), "time_100us": 0}
    emulator.transport.send(board_id, MsgType.FAULT_REPORT, values)


@pytest.mark.parametrize("transport", ["serial", "can"])
def test_latched_fault_report_faults_its_board_in_that_tick(pty_boards, can_boards, transport):
    cfg, emulator = (pty_boards if transport == "serial" else can_boards)(PATIENT)
    backend = (SerialBackend if transport == "serial" else CanBackend)(cfg)
    backend.open()
    assert run_ticks(backend, enabled(0.0), 3)[-1].all_ok
    _fault_report(emulator, 2, BoardStatus.WATCHDOG_TRIPPED | BoardStatus.FAULT_LATCHED)
    time.sleep(0.005)  # the report is in the host's receive buffer before the next exchange
    fb = backend.exchange(enabled(0.0))
    stats = backend.link_stats()
    _fault_report(emulator, 3, BoardStatus.WATCHDOG_TRIPPED)  # not latched: counted only
    time.sleep(0.005)
    fb_unlatched = backend.exchange(enabled(0.0))
    stats_after = backend.link_stats()
    backend.close()
    assert fb.link[1] == LinkError.FAULT  # old code: OK (counted only)
    assert LinkError.FAULT not in fb.link[[0, 2]]
    assert fb.status[1] & BoardStatus.FAULT_LATCHED
    assert stats["board2"]["faults_reported"] == 1
    assert stats["board2"]["last_fault"] == {"cause": "watchdog", "status": 3}
    assert LinkError.FAULT not in fb_unlatched.link
    assert stats_after["board3"]["faults_reported"] == 1


# --- D4: well-formed frames that are not this board's replies (serial) -------------------------------------

def test_serial_frames_of_another_board_or_of_host_type_are_counted_foreign(pty_boards):
    cfg, emulator = pty_boards(PATIENT)
    backend = SerialBackend(cfg)
    backend.open()
    run_ticks(backend, enabled(0.0), 3)
    before = backend.link_stats()["board2"]
    feedback = {"seq": 1, "adc0": 100, "adc1": 100, "dio_in": 4, "status": 0, "time_100us": 0}
    emulator.transport.ptys[2].write(encode_frame(3, MsgType.FEEDBACK, feedback))  # another board's id
    emulator.transport.ptys[2].write(encode_frame(2, MsgType.COMMAND, {"seq": 1, "dac0": 0, "dac1": 0, "dio_out": 0}))  # host-side type
    time.sleep(0.005)
    fbs = run_ticks(backend, enabled(0.0), 3)
    stats = backend.link_stats()
    backend.close()
    assert stats["board2"]["foreign_frames"] == 2
    assert stats["board1"]["foreign_frames"] == stats["board3"]["foreign_frames"] == 0
    assert stats["board2"]["frames_received"] == before["frames_received"] + 3  # only its own replies
    assert stats["board2"]["crc_errors"] == 0
    assert any(fb.all_ok for fb in fbs)  # the replies still get through


# --- D5: a board that never answers IDENTIFY is a runtime fault, not a configuration error ------------------

def _silent_ptys(count):
    ptys = [os.openpty() for _ in range(count)]
    for _master, slave in ptys:
        tty.setraw(slave)
    return ptys, [os.ttyname(slave) for _master, slave in ptys]


@pytest.mark.parametrize("named_in", ["config", "ports file"])
def test_silent_board_at_open_is_a_runtime_fault_naming_board_and_port(tmp_path, named_in):
    ptys, paths = _silent_ptys(3)
    table = {"boards": {"transport": "serial", "open_timeout_s": 0.2, "config_reply_timeout_s": 0.02,
                        "board": [{"id": b, "cylinders": [2 * b - 1, 2 * b], "port": paths[b - 1]} for b in (1, 2, 3)]}}
    if named_in == "ports file":  # as `platformd sim-boards` names them (config ports then unused)
        ports_file = write_ports_file(tmp_path / "ports.json", {"transport": "serial", "ports": {str(b): paths[b - 1] for b in (1, 2, 3)}})
        table["boards"]["ports_file"] = str(ports_file)
        for entry in table["boards"]["board"]:
            entry["port"] = "/dev/not-this-one"
    try:
        with pytest.raises(BoardNotAnswering) as caught:
            SerialBackend(parse_config("", "<test>", table)).open()
    finally:
        for fd in (fd for pair in ptys for fd in pair):
            os.close(fd)
    assert isinstance(caught.value, RuntimeFault) and not isinstance(caught.value, BackendError)
    assert caught.value.exit_code == 1
    assert "board 1" in str(caught.value) and paths[0] in str(caught.value)


def test_platformd_with_a_silent_board_exits_1_naming_board_and_port(tmp_path):
    ptys, paths = _silent_ptys(3)
    boards = "".join(f'\n[[boards.board]]\nid = {b}\ncylinders = [{2 * b - 1}, {2 * b}]\nport = "{paths[b - 1]}"\n' for b in (1, 2, 3))
    config = tmp_path / "silent.toml"
    config.write_text(f'[boards]\ntransport = "serial"\nopen_timeout_s = 0.3\nconfig_reply_timeout_s = 0.02\n'
                      f'{boards}\n[controller]\nrealtime = false\n\n[logging]\ndir = "{tmp_path}"\n')
    try:
        done = subprocess.run([PLATFORMD, "--config", str(config), "--duration", "1"], capture_output=True, text=True,
                              timeout=120, cwd=tmp_path)
    finally:
        for fd in (fd for pair in ptys for fd in pair):
            os.close(fd)
    assert done.returncode == 1, done.stderr
    assert "Traceback" not in done.stderr
    assert "board 1" in done.stderr and paths[0] in done.stderr and "IDENTIFY" in done.stderr
