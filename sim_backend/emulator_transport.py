"""The emulator's end of the wire: one pseudo-terminal per board, a python-can bus, or an slcan adapter on a pty.

Every transport offers receive(wait_s) -> [(board_id, Message)], send(board_id, type, values, action),
encoded(board_id, type, values) (a reply's bytes as send encodes them, before any injected damage),
disconnect(board_id), close(), ports_entry() (what the ports file tells the host to open) and serial_line
(whether replies travel as hal.protocol serial frames, whose 8N1 line time [boards.emulator] line_baud adds).
hal.transports' descriptors name the one for each boards.transport (`emulator`).
`action` comes from the fault injector: 'ok', 'corrupt' (serial: one byte flipped; CAN: an error
frame instead of the reply; slcan: a truncated frame) or 'garbage' (serial: random bytes first; slcan: a noise
line first, see SLCAN_NOISE).
"""
from __future__ import annotations

import os
import select
import tty

import can
import numpy as np

from hal.dbc import load_dbc
from rig.config import RigConfig
from rig.errors import UserError

CAN_ERR_BUSOFF = 0x40  # linux/can/error.h: error class bit of an error frame's id
from hal.protocol import FrameDecoder, Message, MsgType, can_id, encode_frame, split_can_id


class Pty:
    """A pseudo-terminal whose slave end (path) the host opens; the emulator keeps both ends open."""

    def __init__(self):
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)  # no echo, no CR/LF translation until the host sets its own mode
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self.slave)

    def read(self) -> bytes:
        try:
            return os.read(self.master, 4096)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:  # EIO: no process has the slave open (and we closed ours)
            return b""

    def write(self, data: bytes) -> None:
        try:
            os.write(self.master, data)
        except (BlockingIOError, OSError):
            pass  # buffer full (nobody reading): the bytes are lost, as on a real line

    def close(self) -> None:
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass
        self.master = self.slave = -1


class PtyTransport:
    """Three boards, one pty each, speaking the serial framing of hal.protocol."""

    serial_line = True

    def __init__(self, board_ids: list[int], seed: int = 0):
        self.ptys = {bid: Pty() for bid in board_ids}
        self.decoders = {bid: FrameDecoder() for bid in board_ids}
        self.rng = np.random.default_rng(seed)

    def ports_entry(self) -> dict:
        return {"transport": "serial", "ports": {str(bid): p.path for bid, p in self.ptys.items()}}

    def receive(self, wait_s: float) -> list[tuple[int, Message]]:
        live = {p.master: bid for bid, p in self.ptys.items() if p.master >= 0}
        if not live:
            return []
        readable, _, _ = select.select(list(live), [], [], wait_s)
        out = []
        for fd in readable:
            bid = live[fd]
            for msg in self.decoders[bid].feed(self.ptys[bid].read()):
                if msg.board == bid:  # a board ignores frames addressed to another id
                    out.append((bid, msg))
        return out

    def send(self, board_id: int, mtype: MsgType, values: dict, action: str = "ok") -> None:
        pty = self.ptys[board_id]
        if pty.master < 0:
            return
        frame = bytearray(self.encoded(board_id, mtype, values))
        if action == "corrupt":
            pos = int(self.rng.integers(1, len(frame)))
            frame[pos] ^= 1 << int(self.rng.integers(0, 8))
        elif action == "garbage":
            frame[:0] = self.rng.integers(0, 256, int(self.rng.integers(1, 8)), dtype=np.uint8).tobytes()
        pty.write(bytes(frame))

    def encoded(self, board_id: int, mtype: MsgType, values: dict) -> bytes:
        return encode_frame(board_id, mtype, values)

    def disconnect(self, board_id: int) -> None:
        if board_id in self.ptys:
            self.ptys[board_id].close()

    def close(self) -> None:
        for pty in self.ptys.values():
            pty.close()


class CanBusTransport:
    """All boards on one python-can bus (e.g. `virtual` for in-process tests)."""

    serial_line = False

    def __init__(self, bus: can.BusABC, board_ids: list[int], interface: str = "virtual", channel: str = ""):
        self.bus = bus
        self.interface = interface
        self.channel = channel or str(bus.channel_info)
        self.board_ids = set(board_ids)
        self.db = load_dbc()
        self.unplugged: set[int] = set()
        self.bus_off = False

    def ports_entry(self) -> dict:
        return {"transport": "can", "interface": self.interface, "channel": self.channel}

    def set_bus_off(self, off: bool) -> None:
        """Bus-off: one error frame flagged CAN_ERR_BUSOFF (as socketcan reports it), then no traffic."""
        if off and not self.bus_off:
            self.bus.send(can.Message(is_error_frame=True, arbitration_id=CAN_ERR_BUSOFF, data=bytes(8)))
        self.bus_off = off

    def receive(self, wait_s: float) -> list[tuple[int, Message]]:
        out, timeout = [], wait_s
        while True:
            frame = self.bus.recv(timeout=timeout)
            if frame is None:
                return out
            if frame.is_extended_id or frame.is_remote_frame or frame.is_error_frame:
                timeout = 0.0  # not a board message (docs/protocol.md section 4): ignored, like a board must
                continue
            decoded = decode_can(self.db, frame.arbitration_id, bytes(frame.data), self.board_ids)
            if decoded is not None and decoded[0] not in self.unplugged and not self.bus_off:
                out.append(decoded)
            timeout = 0.0

    def send(self, board_id: int, mtype: MsgType, values: dict, action: str = "ok") -> None:
        if board_id in self.unplugged or self.bus_off:
            return
        if action == "corrupt":
            self.bus.send(can.Message(is_error_frame=True, arbitration_id=0, data=b""))
            return
        data = self.encoded(board_id, mtype, values)
        self.bus.send(can.Message(arbitration_id=can_id(board_id, mtype), data=data, is_extended_id=False))

    def encoded(self, board_id: int, mtype: MsgType, values: dict) -> bytes:
        return encode_can(self.db, board_id, mtype, values)

    def disconnect(self, board_id: int) -> None:
        self.unplugged.add(board_id)  # a node unplugged from the bus: silent, the bus lives on

    def close(self) -> None:
        self.bus.shutdown()


def encode_can(db, board_id: int, mtype: MsgType, values: dict) -> bytes:
    """A board's frame payload. Not strict: the firmware builds every value inside its field, and cantools'
    range check of each signal was a third of the emulator's time per reply."""
    return db.get_message_by_frame_id(can_id(board_id, mtype)).encode(values, scaling=False, strict=False)


def decode_can(db, frame_id: int, data: bytes, board_ids: set[int]) -> tuple[int, Message] | None:
    board, code = split_can_id(frame_id)
    if board not in board_ids or code not in MsgType._value2member_map_:
        return None
    try:
        values = db.get_message_by_frame_id(frame_id).decode(data, scaling=False)
    except Exception:  # noqa: BLE001 - a malformed frame is dropped, as a board's CAN driver would
        return None
    return board, Message(board, MsgType(code), values)


# what a noisy adapter line looks like to python-can's slcan parser (each a different exception there)
SLCAN_NOISE = (
    b"t1\r",  # a short line: no dlc
    b"t12B8ZZ00000000000000\r",  # non-hex data
    b"\xff",  # a non-ASCII byte, glued to the next line (that line is lost with it)
)


class SlcanTransport:
    """The emulator acting as a serial-line CAN adapter (Lawicel/slcan ASCII) on a pty.

    The host opens the pty with python-can's `slcan` interface; frames the host transmits are
    delivered to the emulated boards, and the boards' frames are written back as received frames.
    """

    serial_line = False

    def __init__(self, board_ids: list[int], seed: int = 0):
        self.pty = Pty()
        self.rng = np.random.default_rng(seed)
        self.board_ids = set(board_ids)
        self.db = load_dbc()
        self.line = bytearray()
        self.bus_open = False
        self.unplugged: set[int] = set()

    def ports_entry(self) -> dict:
        return {"transport": "can", "interface": "slcan", "channel": self.pty.path}

    def receive(self, wait_s: float) -> list[tuple[int, Message]]:
        if self.pty.master < 0:
            return []
        readable, _, _ = select.select([self.pty.master], [], [], wait_s)
        if not readable:
            return []
        self.line += self.pty.read()
        out = []
        while b"\r" in self.line:
            raw, _, rest = bytes(self.line).partition(b"\r")
            self.line = bytearray(rest)
            decoded = self._command(raw.decode("ascii", "replace"))
            if decoded is not None and decoded[0] not in self.unplugged:
                out.append(decoded)
        return out

    def _command(self, text: str) -> tuple[int, Message] | None:
        """Answer one slcan command line; a transmitted standard frame is returned decoded."""
        if not text:
            return None
        op = text[0]
        if op == "t":
            return self._transmit(text)
        if op in "OL":
            self.bus_open = True
        elif op == "C":
            self.bus_open = False
        elif op == "V":
            self.pty.write(b"V1013\r")
            return None
        elif op == "N":
            self.pty.write(b"NEMU1\r")
            return None
        elif op not in "SsFZXMm":
            self.pty.write(b"\a")
            return None
        self.pty.write(b"\r")
        return None

    def _transmit(self, text: str) -> tuple[int, Message] | None:
        try:
            frame_id, dlc = int(text[1:4], 16), int(text[4])
            data = bytes.fromhex(text[5 : 5 + 2 * dlc])
        except (ValueError, IndexError):
            self.pty.write(b"\a")
            return None
        self.pty.write(b"z\r")
        return decode_can(self.db, frame_id, data, self.board_ids) if self.bus_open else None

    def send(self, board_id: int, mtype: MsgType, values: dict, action: str = "ok") -> None:
        if board_id in self.unplugged or not self.bus_open:
            return
        frame_id = can_id(board_id, mtype)
        data = self.encoded(board_id, mtype, values)
        if action == "corrupt":
            data = data[:-1]  # a damaged frame: the host's decoder rejects the wrong length
        elif action == "garbage":
            self.pty.write(SLCAN_NOISE[int(self.rng.integers(len(SLCAN_NOISE)))])
        self.pty.write(f"t{frame_id:03X}{len(data)}{data.hex().upper()}\r".encode())

    def encoded(self, board_id: int, mtype: MsgType, values: dict) -> bytes:
        return encode_can(self.db, board_id, mtype, values)

    def disconnect(self, board_id: int) -> None:
        self.unplugged.add(board_id)

    def close(self) -> None:
        self.pty.close()


def pty_transport_for(cfg: RigConfig) -> PtyTransport:
    return PtyTransport([b.id for b in cfg.boards.board], seed=cfg.boards.emulator.faults.seed)


def can_transport_for(cfg: RigConfig) -> CanBusTransport | SlcanTransport:
    """The emulated slcan adapter, or the boards on a bus of a python-can interface another process can reach."""
    ids = [b.id for b in cfg.boards.board]
    interface = cfg.boards.can.interface
    if interface == "slcan":
        return SlcanTransport(ids, seed=cfg.boards.emulator.faults.seed)
    if interface == "virtual":
        raise UserError(
            f"{cfg.source}: boards.can.interface = 'virtual' only reaches buses in the same process; "
            "for a separate sim-boards process use interface = 'slcan' (the emulator acts as the adapter)"
        )
    try:
        bus = can.Bus(interface=interface, channel=cfg.boards.can.channel, bitrate=cfg.boards.can.bitrate, **cfg.boards.can.options)
    except (can.CanError, OSError, ValueError, TypeError, ImportError) as exc:
        raise UserError(f"{cfg.source}: boards.can: cannot open {interface!r} channel {cfg.boards.can.channel!r}: {exc}") from None
    return CanBusTransport(bus, ids, interface, cfg.boards.can.channel)

