"""Conformance checks of one board's firmware against docs/protocol.md section 5 (`platformd board-check`).

Speaks the protocol to one board over a serial port or a python-can bus and grades each clause of
section 5 pass / FAIL / not checked, with what was measured. Every COMMAND it sends asks for 0 V with
valve and pump enable off, so nothing moves; the last message is always that command again.
"""
from __future__ import annotations

import os
import select
import time
from dataclasses import dataclass, field

import can
import numpy as np
import serial

from hal.backend import BackendError, BoardStatus, DioIn
from hal.dbc import load_dbc
from hal.protocol import (
    CAN_ID_BASE,
    CRC_LEN,
    PROTOCOL_MAJOR,
    SYNC,
    FaultCode,
    FrameDecoder,
    Message,
    MsgType,
    can_id,
    crc16,
    encode_frame,
    frame_length,
    pack_body,
    split_can_id,
)

PASS, FAIL, NOT_CHECKED = "pass", "FAIL", "not checked"
CLAUSE_NAMES = {
    1: "power-on / reset",
    2: "IDENTIFY",
    3: "CONFIGURE",
    4: "COMMAND / FEEDBACK",
    5: "watchdog and its latch",
    6: "e-stop latch",
    7: "CLEAR_FAULT",
    8: "frames to ignore",
    9: "sequence numbers",
    10: "timing",
    11: "FAULT_REPORT",
    12: "reserved bits and inputs",
}
TURNAROUND_SPEC_S = 0.0002  # docs/protocol.md section 5 clause 10
WATCHDOG_LATE_SPEC_S = 0.002  # clause 5: trips at most this long after the timeout
SESSION_SEQ_TOP = 98  # the session's own requests use seq 1..98
IGNORED_SEQ = 99  # carried by the frames a board must ignore: a FEEDBACK with it means one was answered
SEQ_PROBES = (126, 127, 128, 129, 253, 254, 255, 0, 1, 2, 77, 200, 3)  # 7-bit counters, the wrap, jumps
LATCHED = int(BoardStatus.FAULT_LATCHED)
WATCHDOG_LATCH = int(BoardStatus.WATCHDOG_TRIPPED | BoardStatus.FAULT_LATCHED)
STATUS_DEFINED = 0x0F
ACK_STATUS_DEFINED = int(BoardStatus.WATCHDOG_TRIPPED | BoardStatus.FAULT_LATCHED | BoardStatus.ESTOP_LATCHED)
DIO_IN_DEFINED = int(DioIn.ESTOP | DioIn.LIMIT_SWITCH | DioIn.VALVE_POWER_OK)


@dataclass
class Clause:
    """One clause of section 5: what was checked, what was wrong, what was measured."""

    number: int
    name: str
    checked: bool = False
    problems: list[str] = field(default_factory=list)
    figures: list[str] = field(default_factory=list)
    reason: str = ""  # why it was not checked

    def expect(self, ok: bool, problem: str) -> bool:
        self.checked = True
        if not ok and problem not in self.problems:
            self.problems.append(problem)
        return ok

    def skip(self, reason: str) -> None:
        if not self.reason:
            self.reason = reason

    @property
    def result(self) -> str:
        if self.problems:
            return FAIL
        return PASS if self.checked else NOT_CHECKED

    def as_dict(self) -> dict:
        return {"clause": self.number, "name": self.name, "result": self.result, "measured": "; ".join(self.figures),
                "problems": self.problems, "reason": "" if self.checked else self.reason}


@dataclass
class CheckOptions:
    """Limits of one run: pacing, patience, and the allowances for what the host itself adds to a measurement."""

    watchdog_ms: int = 30
    period_s: float = 0.01
    ack_timeout_s: float = 0.05
    retries: int = 5
    identify_attempts: int = 5  # a board may still be booting
    reply_timeout_s: float = 0.004
    adc_bits: int = 12
    dac_bits: int = 12
    zero_counts: int = 2048
    command_ticks: int = 100
    latency_allowance_s: float = 0.0015  # USB adapter and host scheduling on top of the spec's turnaround
    slack_s: float = 0.005  # host-side timing slack on the watchdog trip window
    estop_wait_s: float = 0.0
    other_board_id: int = 15  # an id no board on this link has (wrong-id frame)


# --- links ---------------------------------------------------------------------------------------
class SerialLink:
    """One board on its own serial port, frames of hal.protocol."""

    def __init__(self, port_name: str, board_id: int, baud: int):
        try:
            self.port = serial.serial_for_url(port_name, baudrate=baud, timeout=0, write_timeout=0.05, exclusive=True)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise BackendError(f"board-check: cannot open serial port {port_name!r}: {exc}") from None
        self.port.reset_input_buffer()
        self.name = port_name
        self.board_id = board_id
        self.decoder = FrameDecoder()
        self.foreign = 0
        is_pty = os.path.realpath(port_name).startswith("/dev/pts/")
        # a pseudo-terminal carries bytes at memory speed; a real line takes 10 bit times per byte
        self.wire_s = 0.0 if is_pty else 10 * (frame_length(MsgType.COMMAND) + frame_length(MsgType.FEEDBACK)) / baud

    def send(self, mtype: MsgType, values: dict) -> float:
        return self.write(encode_frame(self.board_id, mtype, values))

    def write(self, data: bytes) -> float:
        self.port.write(data)
        return time.perf_counter()

    def receive(self, deadline: float) -> list[tuple[Message, float]]:
        while True:
            data = self.port.read(4096)
            if data:
                t_rx = time.perf_counter()
                out = []
                for msg in self.decoder.feed(data):
                    if msg.board == self.board_id:
                        out.append((msg, t_rx))
                    else:
                        self.foreign += 1
                if out:
                    return out
            remaining = deadline - time.perf_counter()
            if remaining <= 0:
                return []
            select.select([self.port.fileno()], [], [], remaining)

    def frames_to_ignore(self, seq: int, other_id: int) -> dict[str, bytes]:
        """Invalid or foreign frames, each carrying `seq`: a board that answers one breaks clause 8."""
        command = {"seq": seq, "dac0": 2048, "dac1": 2048, "dio_out": 0}
        good = bytearray(encode_frame(self.board_id, MsgType.COMMAND, command))
        bad_crc = bytes(good[:-CRC_LEN]) + bytes(b ^ 0xFF for b in good[-CRC_LEN:])
        body = pack_body(MsgType.COMMAND, command)
        return {
            "COMMAND with a bad CRC": bad_crc,
            "COMMAND for another board id": encode_frame(other_id, MsgType.COMMAND, command),
            "COMMAND with a wrong LEN": _raw_frame(self.board_id, int(MsgType.COMMAND), body[:-1]),
            "unknown type 0x5": _raw_frame(self.board_id, 0x5, body),
            "a board-side type (FEEDBACK)": _raw_frame(self.board_id, int(MsgType.FEEDBACK), body + b"\0\0"),
        }

    def send_raw(self, data: bytes) -> None:
        self.write(data)

    def close(self) -> None:
        try:
            self.port.close()
        except (serial.SerialException, OSError):
            pass


def _raw_frame(board: int, code: int, body: bytes) -> bytes:
    head = bytes((len(body), board, code))
    return bytes((SYNC,)) + head + body + crc16(head + body).to_bytes(CRC_LEN, "little")


class CanLink:
    """One board on a python-can bus (other boards may share it; their frames are left alone)."""

    def __init__(self, interface: str, channel: str, bitrate: int, options: dict, board_id: int):
        try:
            self.bus = can.Bus(interface=interface, channel=channel, bitrate=bitrate, **options)
        except (can.CanError, OSError, ValueError, TypeError, ImportError) as exc:
            raise BackendError(f"board-check: cannot open CAN interface {interface!r} channel {channel!r}: {exc}") from None
        self.name = f"{interface}:{channel}"
        self.board_id = board_id
        self.db = load_dbc()
        self.foreign = 0
        self.undecodable = 0
        bits = 47 + 8 * 6 + 47 + 8 * 8  # COMMAND and FEEDBACK frames without stuffing
        self.wire_s = bits / bitrate

    def send(self, mtype: MsgType, values: dict) -> float:
        frame_id = can_id(self.board_id, mtype)
        return self._send_frame(frame_id, self.db.get_message_by_frame_id(frame_id).encode(values, scaling=False))

    def _send_frame(self, frame_id: int, data: bytes) -> float:
        self.bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False), timeout=0.05)
        return time.perf_counter()

    def receive(self, deadline: float) -> list[tuple[Message, float]]:
        while True:
            timeout = deadline - time.perf_counter()
            if timeout <= 0:
                return []
            try:
                frame = self.bus.recv(timeout=timeout)
            except (can.CanError, ValueError, IndexError):  # an adapter line python-can cannot parse
                self.undecodable += 1
                continue
            if frame is None:
                return []
            decoded = self._decode(frame)
            if decoded is not None:
                return [(decoded, time.perf_counter())]

    def _decode(self, frame: can.Message) -> Message | None:
        if frame.is_error_frame or frame.is_extended_id:
            return None
        board, code = split_can_id(frame.arbitration_id)
        if board != self.board_id or code not in MsgType._value2member_map_:
            self.foreign += 1
            return None
        try:
            values = self.db.get_message_by_frame_id(frame.arbitration_id).decode(bytes(frame.data), scaling=False)
        except Exception:  # noqa: BLE001 - a frame of the wrong length: counted, as the host does
            self.undecodable += 1
            return None
        return Message(board, MsgType(code), values)

    def frames_to_ignore(self, seq: int, other_id: int) -> dict[str, tuple[int, bytes]]:
        body = pack_body(MsgType.COMMAND, {"seq": seq, "dac0": 2048, "dac1": 2048, "dio_out": 0})
        return {
            "COMMAND for another board id": (can_id(other_id, MsgType.COMMAND), body),
            "COMMAND with a wrong length": (can_id(self.board_id, MsgType.COMMAND), body[:-1]),
            "unknown type 0x5": (CAN_ID_BASE + (self.board_id << 4) + 0x5, body),
            "a board-side type (FEEDBACK)": (can_id(self.board_id, MsgType.FEEDBACK), body + b"\0\0"),
        }

    def send_raw(self, frame: tuple[int, bytes]) -> None:
        self._send_frame(*frame)

    def close(self) -> None:
        try:
            self.bus.shutdown()
        except (can.CanError, OSError):
            pass


# --- the session: paced exchanges, everything received kept --------------------------------------
class Session:
    """Requests and zero/off COMMANDs to one board; every message received is kept for the later clauses."""

    def __init__(self, link, opts: CheckOptions):
        self.link = link
        self.opts = opts
        self.seq = 0
        self.received: list[tuple[Message, float]] = []
        self.rtt_s: list[float] = []
        self.last_command: tuple[int, float] | None = None  # (seq, time sent) of the last COMMAND
        self.paced = False  # whether the gap before the next COMMAND is meant to be one period
        self.stalls_s: list[float] = []  # paced gaps longer than the watchdog timeout: the checker itself was late

    def next_seq(self) -> int:
        self.seq = self.seq % SESSION_SEQ_TOP + 1  # 1..98: clear of IGNORED_SEQ (clause 9 probes the rest)
        return self.seq

    def collect(self, deadline: float, want=None) -> Message | None:
        """Keep what arrives until `deadline`, or until a message `want(msg)` accepts (returned)."""
        while True:
            batch = self.link.receive(deadline)
            if not batch:
                return None
            self.received.extend(batch)
            for msg, _t in batch:
                if want is not None and want(msg):
                    return msg

    def request(self, mtype: MsgType, values: dict, reply: MsgType, attempts: int = 0) -> Message | None:
        for _ in range(attempts or self.opts.retries):
            seq = self.next_seq()
            self.link.send(mtype, dict(values, seq=seq))
            msg = self.collect(time.perf_counter() + self.opts.ack_timeout_s, lambda m: m.type == reply and m.seq == seq)
            if msg is not None:
                return msg
        return None

    def command(self, seq: int | None = None) -> Message | None:
        """One zero/off COMMAND and its FEEDBACK (waiting up to the ack timeout); None if unanswered."""
        seq = self.next_seq() if seq is None else seq
        t_tx = self.link.send(MsgType.COMMAND, self.zero_command(seq))
        self.last_command = (seq, t_tx)
        start = len(self.received)
        msg = self.collect(t_tx + self.opts.ack_timeout_s, lambda m: m.type == MsgType.FEEDBACK and m.seq == seq)
        if msg is not None:
            t_rx = next(t for m, t in self.received[start:] if m is msg)
            self.rtt_s.append(t_rx - t_tx)
        return msg

    def tick(self, seq: int | None = None) -> Message | None:
        """A COMMAND paced like the host's loop (one per period)."""
        start = time.perf_counter()
        if self.paced and self.last_command is not None and start - self.last_command[1] > self.opts.watchdog_ms / 1000:
            self.stalls_s.append(start - self.last_command[1])
        fb = self.command(seq)
        self.paced = True
        self.idle_until(start + self.opts.period_s)
        return fb

    def idle_until(self, deadline: float) -> None:
        if deadline > time.perf_counter():
            self.collect(deadline)

    def zero_command(self, seq: int) -> dict:
        return {"seq": seq, "dac0": self.opts.zero_counts, "dac1": self.opts.zero_counts, "dio_out": 0}

    def since(self, index: int, mtype: MsgType) -> list[tuple[Message, float]]:
        return [(m, t) for m, t in self.received[index:] if m.type == mtype]

    def stop(self) -> None:
        """The zero/off COMMAND, not waiting for its reply (the last thing sent, also on errors and Ctrl-C)."""
        try:
            self.link.send(MsgType.COMMAND, self.zero_command(self.next_seq()))
        except Exception:  # noqa: BLE001 - the port may be gone; the board's watchdog then stops it
            pass


# --- the clauses ------------------------------------------------------------------------------------
class BoardChecker:
    """Runs the clause checks in an order where each leaves the board unlatched for the next."""

    def __init__(self, link, board_id: int, opts: CheckOptions, prompt=None):
        self.s = Session(link, opts)
        self.board_id = board_id
        self.opts = opts
        self.prompt = prompt or (lambda text: None)
        self.c = {n: Clause(n, name) for n, name in CLAUSE_NAMES.items()}

    def run(self) -> list[Clause]:
        try:
            self._run()
        finally:
            self.s.stop()
        return list(self.c.values())

    def _run(self) -> None:
        self.c[1].skip("needs a power cycle: after power-on the first reply must show FAULT_LATCHED and the status at connect says so")
        if not self.identify():
            for clause in self.c.values():
                clause.skip("no answer to IDENTIFY")
            return
        if not self.configure() or not self.clear_at_start():
            for clause in self.c.values():
                clause.skip("the board could not be configured and cleared")
            return
        self.commands()
        self.sequence()
        self.ignored_frames()
        self.watchdog()
        self.estop()
        self.timing()
        self.reserved_bits()

    def identify(self) -> bool:
        c, o = self.c[2], self.opts
        reply = self.s.request(MsgType.IDENTIFY, {}, MsgType.IDENTIFY_REPLY, attempts=o.identify_attempts)
        if not c.expect(reply is not None, f"no IDENTIFY_REPLY in {o.identify_attempts} attempts of {o.ack_timeout_s * 1e3:g} ms"):
            return False
        v = reply.values
        c.figures.append(f"fw {v['fw_major']}.{v['fw_minor']}, id {v['board_id']}, {v['channels']} ch, ADC {v['adc_bits']} / DAC {v['dac_bits']} bit")
        c.expect(v["fw_major"] == PROTOCOL_MAJOR, f"firmware major {v['fw_major']}, protocol needs {PROTOCOL_MAJOR}")
        c.expect(v["board_id"] == self.board_id, f"reports board id {v['board_id']}, expected {self.board_id}")
        c.expect(v["channels"] == 2, f"reports {v['channels']} channels, expected 2")
        c.expect(v["adc_bits"] == o.adc_bits, f"ADC {v['adc_bits']} bits, config says {o.adc_bits}")
        c.expect(v["dac_bits"] == o.dac_bits, f"DAC {v['dac_bits']} bits, config says {o.dac_bits}")
        return True

    def configure(self) -> bool:
        c, ms = self.c[3], self.opts.watchdog_ms
        ack = self.s.request(MsgType.CONFIGURE, {"watchdog_ms": ms}, MsgType.CONFIGURE_ACK)
        if not c.expect(ack is not None, "no CONFIGURE_ACK"):
            return False
        c.expect(ack.values["watchdog_ms"] == ms, f"CONFIGURE {ms} ms acknowledged as {ack.values['watchdog_ms']} ms")
        keep = self.s.request(MsgType.CONFIGURE, {"watchdog_ms": 0}, MsgType.CONFIGURE_ACK)
        if c.expect(keep is not None, "no CONFIGURE_ACK to watchdog_ms = 0"):
            c.expect(keep.values["watchdog_ms"] == ms, f"watchdog_ms = 0 changed the timeout to {keep.values['watchdog_ms']} ms (must keep {ms})")
        c.figures.append(f"{ack.values['watchdog_ms']} ms in force, status at connect 0x{int(ack.values['status']):02x}")
        return ack.values["watchdog_ms"] == ms

    def clear_at_start(self) -> bool:
        ack = self.s.request(MsgType.CLEAR_FAULT, {}, MsgType.CLEAR_FAULT_ACK)
        c = self.c[7]
        if not c.expect(ack is not None, "no CLEAR_FAULT_ACK"):
            return False
        if ack.values["status"] & LATCHED:
            fb = self.s.command()
            pressed = fb is not None and fb.values["dio_in"] & DioIn.ESTOP
            c.expect(bool(pressed), f"CLEAR_FAULT at start left status 0x{int(ack.values['status']):02x} with the e-stop released")
            return False
        return True

    def commands(self) -> None:
        c, o = self.c[4], self.opts
        start = len(self.s.received)
        answered = [fb for fb in (self.s.tick() for _ in range(o.command_ticks)) if fb is not None]
        c.expect(len(answered) == o.command_ticks, f"{o.command_ticks - len(answered)} of {o.command_ticks} COMMANDs unanswered")
        feedbacks = self.s.since(start, MsgType.FEEDBACK)
        top = (1 << o.adc_bits) - 1
        for fb in answered:
            v = fb.values
            c.expect(not v["status"] & LATCHED, f"FEEDBACK shows a latched fault (status 0x{int(v['status']):x}) with nothing wrong")
            c.expect(v["adc0"] <= top and v["adc1"] <= top, f"ADC counts {v['adc0']}, {v['adc1']} beyond {o.adc_bits} bits")
        c.figures.append(f"{len(answered)}/{o.command_ticks} answered")
        self._board_clock(c, feedbacks)

    def _board_clock(self, c: Clause, feedbacks: list[tuple[Message, float]]) -> None:
        """time_100us must count 100 us ticks: compared with the host clock over the run (1 % + 5 ms)."""
        if len(feedbacks) < 2:
            return
        raw = np.array([m.values["time_100us"] for m, _ in feedbacks], dtype=np.int64)
        board_s = float(np.sum(np.diff(raw) & 0xFFFF)) * 1e-4
        host_s = feedbacks[-1][1] - feedbacks[0][1]
        c.figures.append(f"board clock {100 * board_s / host_s:.1f} % of host time" if host_s > 0 else "")
        c.expect(abs(board_s - host_s) <= 0.01 * host_s + 0.005 + self.opts.slack_s,
                 f"board clock advanced {board_s * 1e3:.1f} ms in {host_s * 1e3:.1f} ms of host time")

    def sequence(self) -> None:
        c = self.c[9]
        wrong = []
        for seq in SEQ_PROBES:
            start = len(self.s.received)
            fb = self.s.tick(seq)
            if fb is None:
                echoed = [m.seq for m, _ in self.s.since(start, MsgType.FEEDBACK)]
                wrong.append(f"{seq} -> {echoed[0] if echoed else 'no reply'}")
        c.expect(not wrong, "FEEDBACK does not echo the COMMAND's seq: " + ", ".join(wrong))
        c.figures.append(f"{len(SEQ_PROBES) - len(wrong)}/{len(SEQ_PROBES)} echoed (incl. 255 -> 0)")

    def ignored_frames(self) -> None:
        c = self.c[8]
        bad_seq = IGNORED_SEQ
        answered = []
        frames = self.s.link.frames_to_ignore(bad_seq, self.opts.other_board_id)
        for what, frame in frames.items():
            start = len(self.s.received)
            self.s.tick()
            self.s.link.send_raw(frame)
            follow_up = [self.s.tick() for _ in range(3)]
            if any(m.seq == bad_seq for m, _ in self.s.since(start, MsgType.FEEDBACK)):
                answered.append(what)
            c.expect(all(fb is not None for fb in follow_up), f"valid COMMANDs after {what} were not all answered (no resync?)")
        c.expect(not answered, "answered " + ", ".join(answered))
        c.figures.append(f"{len(frames) - len(answered)}/{len(frames)} ignored")

    def watchdog(self) -> None:
        c5, c11, o = self.c[5], self.c[11], self.opts
        timeout_s = o.watchdog_ms / 1000
        self._recover()  # start unlatched whatever the clauses before left
        for _ in range(3):
            self.s.tick()
        self.s.paced = False  # the silence below is meant
        last_seq, t_last = self.s.last_command
        start = len(self.s.received)
        report = self.s.collect(t_last + 4 * timeout_s + 0.1, lambda m: m.type == MsgType.FAULT_REPORT)
        if not c5.expect(report is not None, f"no FAULT_REPORT within {4 * o.watchdog_ms + 100} ms of the last COMMAND (watchdog {o.watchdog_ms} ms)"):
            c11.skip("no watchdog trip to report")
            self.c[7].skip("no latch to clear")
            self._recover()
            return
        t_trip = next(t for m, t in self.s.received[start:] if m is report) - t_last
        c5.figures.append(f"trip {t_trip * 1e3:.1f} ms (timeout {o.watchdog_ms} ms)")
        late = timeout_s + WATCHDOG_LATE_SPEC_S + o.latency_allowance_s + o.slack_s
        c5.expect(timeout_s - 0.001 <= t_trip <= late, f"tripped {t_trip * 1e3:.1f} ms after the last COMMAND, spec {o.watchdog_ms}..{o.watchdog_ms + 2} ms")
        c11.expect(report.values["fault_code"] == FaultCode.WATCHDOG, f"watchdog FAULT_REPORT has code {report.values['fault_code']}, expected 1")
        c11.expect(report.seq == last_seq, f"FAULT_REPORT seq {report.seq}, expected the last COMMAND's {last_seq}")
        c11.expect(report.values["status"] & WATCHDOG_LATCH == WATCHDOG_LATCH, f"FAULT_REPORT status 0x{int(report.values['status']):02x} lacks WATCHDOG_TRIPPED | FAULT_LATCHED")
        self._latch_holds(c5)
        reports = self.s.since(start, MsgType.FAULT_REPORT)
        c11.expect(len(reports) == 1, f"{len(reports)} FAULT_REPORTs for one watchdog trip (one per latched cause)")
        c11.figures.append(f"{len(reports)} report, code {report.values['fault_code']}, seq {report.seq}")
        self._clear_after_trip()

    def _latch_holds(self, c5: Clause) -> None:
        """Commands resumed: every FEEDBACK keeps the latch; CONFIGURE under the latch works and keeps it."""
        statuses = [fb.values["status"] for fb in (self.s.tick() for _ in range(5)) if fb is not None]
        c5.expect(len(statuses) == 5, "COMMANDs under the latch were not all answered with FEEDBACK")
        held = c5.expect(all(st & WATCHDOG_LATCH == WATCHDOG_LATCH for st in statuses),
                         f"the latch did not hold while commands resumed (statuses {', '.join(f'0x{s:x}' for s in statuses)})")
        if not held:
            return  # no latch left to configure under
        c3 = self.c[3]
        ack = self.s.request(MsgType.CONFIGURE, {"watchdog_ms": self.opts.watchdog_ms}, MsgType.CONFIGURE_ACK)
        if c3.expect(ack is not None, "no CONFIGURE_ACK while a fault is latched"):
            c3.expect(ack.values["status"] & WATCHDOG_LATCH == WATCHDOG_LATCH, "CONFIGURE under a latch changed the latch")
            c3.expect(ack.values["watchdog_ms"] == self.opts.watchdog_ms, "CONFIGURE under a latch not applied")

    def _clear_after_trip(self) -> None:
        c7, o = self.c[7], self.opts
        ack = self.s.request(MsgType.CLEAR_FAULT, {}, MsgType.CLEAR_FAULT_ACK)
        if not c7.expect(ack is not None, "no CLEAR_FAULT_ACK after the watchdog trip"):
            return
        c7.expect(ack.values["status"] & ACK_STATUS_DEFINED == 0, f"CLEAR_FAULT_ACK status 0x{int(ack.values['status']):02x}: the latch was not cleared")
        start = len(self.s.received)
        self.s.paced = False
        self.s.idle_until(time.perf_counter() + 2 * o.watchdog_ms / 1000 + o.slack_s)
        c7.expect(not self.s.since(start, MsgType.FAULT_REPORT), "the watchdog tripped after CLEAR_FAULT without a COMMAND (must be disarmed)")
        fb = self.s.tick()
        c7.expect(fb is not None and not fb.values["status"] & LATCHED, "the first FEEDBACK after CLEAR_FAULT is still latched")
        c7.figures.append(f"status after clear 0x{int(ack.values['status']):02x}")

    def _recover(self) -> None:
        self.s.request(MsgType.CLEAR_FAULT, {}, MsgType.CLEAR_FAULT_ACK)

    def estop(self) -> None:
        c6, o = self.c[6], self.opts
        seen = self._first_estop_feedback()
        self.s.paced = False  # an operator prompt may take a while
        if seen is None and o.estop_wait_s > 0:
            self.prompt(f"press the e-stop now (waiting {o.estop_wait_s:g} s)")
            seen = self._tick_until(lambda fb: fb.values["dio_in"] & DioIn.ESTOP, o.estop_wait_s)
        if seen is None:
            c6.skip("needs the e-stop pressed (--estop-wait S asks for it)")
            return
        fb, index = seen
        c6.expect(fb.values["status"] & (BoardStatus.ESTOP_LATCHED | LATCHED) == BoardStatus.ESTOP_LATCHED | LATCHED,
                  f"the first FEEDBACK showing the e-stop input has status 0x{int(fb.values['status']):x} (needs ESTOP_LATCHED | FAULT_LATCHED)")
        before = [m for m, _ in self.s.received[:index] if m.type == MsgType.FAULT_REPORT and m.values["fault_code"] == FaultCode.ESTOP]
        self.c[11].expect(bool(before), "no FAULT_REPORT (code 2) before the first FEEDBACK showing the e-stop latched")
        ack = self.s.request(MsgType.CLEAR_FAULT, {}, MsgType.CLEAR_FAULT_ACK)
        if c6.expect(ack is not None, "no CLEAR_FAULT_ACK while the e-stop is pressed"):
            c6.expect(ack.values["status"] & LATCHED, "CLEAR_FAULT cleared the latch while the e-stop is pressed")
        c6.figures.append("latched on the input")
        self.s.paced = False
        self.prompt(f"release the e-stop now (waiting {max(o.estop_wait_s, 0.5):g} s)")
        released = self._tick_until(lambda fb: not fb.values["dio_in"] & DioIn.ESTOP, max(o.estop_wait_s, 0.5))
        if released is None:
            c6.figures.append("release not checked (input still active)")
            return
        ack = self.s.request(MsgType.CLEAR_FAULT, {}, MsgType.CLEAR_FAULT_ACK)
        if c6.expect(ack is not None, "no CLEAR_FAULT_ACK after the release"):
            c6.expect(ack.values["status"] & ACK_STATUS_DEFINED == 0, f"CLEAR_FAULT after the release left status 0x{int(ack.values['status']):02x}")
            c6.figures.append("cleared after release")

    def _first_estop_feedback(self):
        for index, (m, _t) in enumerate(self.s.received):
            if m.type == MsgType.FEEDBACK and m.values["dio_in"] & DioIn.ESTOP:
                return m, index
        return None

    def _tick_until(self, condition, wait_s: float):
        end = time.perf_counter() + wait_s
        while time.perf_counter() < end:
            index = len(self.s.received)
            fb = self.s.tick()
            if fb is not None and condition(fb):
                return fb, next(i for i in range(index, len(self.s.received)) if self.s.received[i][0] is fb)
        return None

    def timing(self) -> None:
        c, o = self.c[10], self.opts
        if not self.s.rtt_s:
            c.skip("no round trips")
            return
        p50, p99 = (float(v) for v in np.percentile(self.s.rtt_s, [50, 99]))
        turnaround = max(0.0, p50 - self.s.link.wire_s)
        c.figures.append(f"rtt p50 {p50 * 1e3:.2f} ms, p99 {p99 * 1e3:.2f} ms ({len(self.s.rtt_s)}), turnaround {turnaround * 1e3:.2f} ms "
                         f"(rtt - {self.s.link.wire_s * 1e3:.2f} ms wire)")
        limit = TURNAROUND_SPEC_S + o.latency_allowance_s
        c.expect(turnaround <= limit, f"turnaround {turnaround * 1e3:.2f} ms (p50), spec 0.2 ms + {o.latency_allowance_s * 1e3:g} ms allowance")
        c.expect(p99 <= o.reply_timeout_s, f"rtt p99 {p99 * 1e3:.2f} ms beyond the host's reply deadline boards.reply_timeout_s = {o.reply_timeout_s * 1e3:g} ms")

    def reserved_bits(self) -> None:
        c, o = self.c[12], self.opts
        top = (1 << o.adc_bits) - 1
        power_off = 0
        feedbacks = 0
        for m, _t in self.s.received:
            v = m.values
            if m.type == MsgType.FEEDBACK:
                feedbacks += 1
                c.expect(not v["dio_in"] & ~DIO_IN_DEFINED & 0xF, f"FEEDBACK dio_in 0x{int(v['dio_in']):x}: reserved bit 3 set")
                rail = v["adc0"] in (0, top) or v["adc1"] in (0, top)
                c.expect(bool(v["status"] & BoardStatus.ADC_RAIL) == rail,
                         f"status bit 3 (ADC at a rail) {'set' if not rail else 'clear'} with ADC counts {v['adc0']}, {v['adc1']}")
                power_off += not v["dio_in"] & DioIn.VALVE_POWER_OK
            elif "status" in v:
                c.expect(not v["status"] & ~ACK_STATUS_DEFINED & 0xFF,
                         f"{m.type.name} status 0x{int(v['status']):02x}: reserved bits set (bit 3 belongs to FEEDBACK only)")
        c.expect(power_off == 0, f"valve power ok clear in {power_off} of {feedbacks} FEEDBACKs with valve enable off: it must be measured "
                                 "before the enable relay (or the valve supply is off); the host faults VALVE_POWER on it")
        c.figures.append(f"{feedbacks} FEEDBACKs, {len(self.s.received) - feedbacks} other replies")


def check_board(link, board_id: int, opts: CheckOptions, prompt=None, note=None) -> list[Clause]:
    """The clause table; run again once when the checker itself stalled past the watchdog and something failed.

    A host stall longer than the watchdog timeout makes a correct board trip, which would be blamed
    on the board; a second run tells the board's fault from the host's.
    """
    note = note or (lambda text: None)
    checker = BoardChecker(link, board_id, opts, prompt)
    clauses = checker.run()
    stalls = checker.s.stalls_s
    if stalls and any(c.result == FAIL for c in clauses):
        note(f"the checker itself stalled {max(stalls) * 1e3:.0f} ms between COMMANDs (watchdog {opts.watchdog_ms} ms): running once more")
        checker = BoardChecker(link, board_id, opts, prompt)
        clauses = checker.run()
        if checker.s.stalls_s:
            note(f"stalled again ({max(checker.s.stalls_s) * 1e3:.0f} ms): the results below may blame the board for the host")
    return clauses
