"""Board wire protocol: message set, bit-exact payload layouts, serial framing with CRC-16/CCITT and resync.

The same message bodies travel on both transports: on serial inside a frame
(SYNC LEN BOARD TYPE body CRC), on CAN as the data of one frame whose id names board and type.
docs/protocol.md is the human-readable spec; hal/boards.dbc is generated from MESSAGES below.
"""
from __future__ import annotations

import binascii
import functools
import enum
from dataclasses import dataclass

SYNC = 0xA5
HEADER_LEN = 4  # SYNC, LEN, BOARD, TYPE
CRC_LEN = 2
PROTOCOL_MAJOR = 1  # boards must report this firmware major version
CAN_ID_BASE = 0x100  # CAN id = CAN_ID_BASE + (board_id << 4) + message type
BOARD_TIME_UNIT_US = 100  # board timestamps count 100 us ticks (16 bits, wraps every 6.5536 s)


class MsgType(enum.IntEnum):
    IDENTIFY = 0x1
    CONFIGURE = 0x2
    COMMAND = 0x3
    CLEAR_FAULT = 0x4
    IDENTIFY_REPLY = 0x9
    CONFIGURE_ACK = 0xA
    FEEDBACK = 0xB
    CLEAR_FAULT_ACK = 0xC
    FAULT_REPORT = 0xD


class FaultCode(enum.IntEnum):
    WATCHDOG = 1  # no valid command within the watchdog timeout
    ESTOP = 2  # e-stop input went active
    BOARD_RESET = 3  # the board (re)booted; outputs were off until cleared


@dataclass(frozen=True)
class Signal:
    """One field of a message body: little-endian (Intel) bit field starting at `start` bit."""

    name: str
    start: int
    bits: int
    unit: str = ""
    comment: str = ""


@dataclass(frozen=True)
class MessageSpec:
    type: MsgType
    sender: str  # "host" or "board"
    signals: tuple[Signal, ...]
    comment: str

    @functools.cached_property
    def length(self) -> int:
        """Body length in bytes (sequence number included); cached: it sits on the per-tick path."""
        return max(s.start + s.bits for s in self.signals) // 8


def _sig(*specs) -> tuple[Signal, ...]:
    """Signals laid out back to back from bit 0: specs are (name, bits, unit, comment)."""
    out, start = [], 0
    for name, bits, unit, comment in specs:
        out.append(Signal(name, start, bits, unit, comment))
        start += bits
    assert start % 8 == 0 and start <= 64, "bodies fill whole bytes and fit one classic CAN frame"
    return tuple(out)


SEQ = ("seq", 8, "", "sequence number: host counter; replies echo the request's")
MESSAGES: dict[MsgType, MessageSpec] = {
    m.type: m
    for m in (
        MessageSpec(MsgType.IDENTIFY, "host", _sig(SEQ), "ask the board who it is"),
        MessageSpec(
            MsgType.CONFIGURE,
            "host",
            _sig(SEQ, ("watchdog_ms", 16, "ms", "watchdog timeout; 1..65535")),
            "set the watchdog timeout (acknowledged by CONFIGURE_ACK)",
        ),
        MessageSpec(
            MsgType.COMMAND,
            "host",
            _sig(
                SEQ,
                ("dac0", 16, "counts", "valve DAC channel 0"),
                ("dac1", 16, "counts", "valve DAC channel 1"),
                ("dio_out", 8, "", "bit0 valve enable, bit1 pump enable"),
            ),
            "this tick's setpoint; kicks the watchdog; answered by FEEDBACK",
        ),
        MessageSpec(MsgType.CLEAR_FAULT, "host", _sig(SEQ), "clear a latched fault if its cause is gone"),
        MessageSpec(
            MsgType.IDENTIFY_REPLY,
            "board",
            _sig(
                SEQ,
                ("fw_major", 8, "", "firmware major version (protocol major)"),
                ("fw_minor", 8, "", "firmware minor version"),
                ("board_id", 8, "", "board id (rotary switch)"),
                ("channels", 8, "", "cylinder channels (2)"),
                ("adc_bits", 8, "bit", "LVDT ADC resolution"),
                ("dac_bits", 8, "bit", "valve DAC resolution"),
            ),
            "answer to IDENTIFY",
        ),
        MessageSpec(
            MsgType.CONFIGURE_ACK,
            "board",
            _sig(SEQ, ("watchdog_ms", 16, "ms", "timeout now in force"), ("status", 8, "", "BoardStatus bits")),
            "answer to CONFIGURE",
        ),
        MessageSpec(
            MsgType.FEEDBACK,
            "board",
            _sig(
                SEQ,
                ("adc0", 16, "counts", "LVDT ADC channel 0, sampled as the command was applied"),
                ("adc1", 16, "counts", "LVDT ADC channel 1"),
                ("dio_in", 4, "", "bit0 e-stop, bit1 limit switch, bit2 valve power ok"),
                ("status", 4, "", "bit0 watchdog tripped, bit1 fault latched, bit2 e-stop latched, bit3 ADC at a rail"),
                ("time_100us", 16, "100us", "board clock, wraps every 6.5536 s"),
            ),
            "answer to COMMAND",
        ),
        MessageSpec(
            MsgType.CLEAR_FAULT_ACK,
            "board",
            _sig(SEQ, ("status", 8, "", "BoardStatus bits after the clear")),
            "answer to CLEAR_FAULT",
        ),
        MessageSpec(
            MsgType.FAULT_REPORT,
            "board",
            _sig(
                ("seq", 8, "", "sequence number of the last valid command"),
                ("fault_code", 8, "", "1 watchdog, 2 e-stop, 3 board reset"),
                ("status", 8, "", "BoardStatus bits"),
                ("time_100us", 16, "100us", "board clock when the fault latched"),
            ),
            "sent unsolicited when a fault latches",
        ),
    )
}
MAX_BODY = max(m.length for m in MESSAGES.values())


class ProtocolError(ValueError):
    """A body does not match its message layout (wrong length, value out of range)."""


@dataclass(frozen=True)
class Message:
    """A decoded message: which board, which type, and its signal values (seq included)."""

    board: int
    type: MsgType
    values: dict

    @property
    def seq(self) -> int:
        return self.values["seq"]


def pack_body(mtype: MsgType, values: dict) -> bytes:
    spec = MESSAGES[mtype]
    word = 0
    for sig in spec.signals:
        value = int(values[sig.name])
        if not 0 <= value < (1 << sig.bits):
            raise ProtocolError(f"{mtype.name}.{sig.name} = {value} does not fit {sig.bits} bits")
        word |= value << sig.start
    return word.to_bytes(spec.length, "little")


def unpack_body(mtype: MsgType, body: bytes) -> dict:
    spec = MESSAGES[mtype]
    if len(body) != spec.length:
        raise ProtocolError(f"{mtype.name} body is {len(body)} bytes, expected {spec.length}")
    word = int.from_bytes(body, "little")
    return {sig.name: (word >> sig.start) & ((1 << sig.bits) - 1) for sig in spec.signals}


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final xor."""
    return binascii.crc_hqx(data, 0xFFFF)


def encode_frame(board: int, mtype: MsgType, values: dict) -> bytes:
    body = pack_body(mtype, values)
    head = bytes((len(body), board, int(mtype)))
    return bytes((SYNC,)) + head + body + crc16(head + body).to_bytes(2, "little")


def frame_length(mtype: MsgType) -> int:
    return HEADER_LEN + MESSAGES[mtype].length + CRC_LEN


class FrameDecoder:
    """Streaming serial frame decoder: feed any byte chunks, get whole valid messages; resyncs after garbage.

    A candidate frame starts at a SYNC byte; its header must name a known type with the matching
    length, and its CRC must match. On any failure one byte is dropped and the search restarts,
    so a frame right after garbage (or after a false SYNC inside garbage) is still found.
    """

    def __init__(self):
        self.buffer = bytearray()
        self.crc_errors = 0
        self.garbage_bytes = 0

    def feed(self, data: bytes) -> list[Message]:
        self.buffer += data
        out: list[Message] = []
        while True:
            msg = self._next()
            if msg is None:
                return out
            out.append(msg)

    def _next(self) -> Message | None:
        buf = self.buffer
        while True:
            start = buf.find(SYNC)
            if start < 0:
                self.garbage_bytes += len(buf)
                buf.clear()
                return None
            if start:
                self.garbage_bytes += start
                del buf[:start]
            if len(buf) < HEADER_LEN:
                return None
            length, board, code = buf[1], buf[2], buf[3]
            spec = MESSAGES.get(code)
            if spec is None or spec.length != length:
                self._drop_one()
                continue
            total = HEADER_LEN + length + CRC_LEN
            if len(buf) < total:
                return None
            if crc16(bytes(buf[1 : HEADER_LEN + length])) != int.from_bytes(buf[total - 2 : total], "little"):
                self.crc_errors += 1
                self._drop_one()
                continue
            body = bytes(buf[HEADER_LEN : HEADER_LEN + length])
            del buf[:total]
            return Message(board, MsgType(code), unpack_body(MsgType(code), body))

    def _drop_one(self) -> None:
        self.garbage_bytes += 1
        del self.buffer[:1]


def can_id(board: int, mtype: MsgType) -> int:
    return CAN_ID_BASE + (board << 4) + int(mtype)


def split_can_id(arbitration_id: int) -> tuple[int, int]:
    """(board, type code) of a CAN id; board 0 means the id is outside the protocol's range."""
    offset = arbitration_id - CAN_ID_BASE
    if not 0 <= offset < 0x100:
        return 0, 0
    return offset >> 4, offset & 0xF
