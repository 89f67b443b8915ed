"""CAN transport: three boards on one python-can bus (any interface), messages encoded with hal/boards.dbc."""
from __future__ import annotations

import errno

import can
import cantools

from hal.backend import N_BOARDS, BackendError, LinkError
from hal.board_set import BoardSetBackend, log
from hal.dbc import load_dbc
from hal.ports_file import wait_for_ports_file
from hal.protocol import Message, MsgType, can_id, split_can_id
from hal.slcan_bus import BulkReadSlcanBus


SEND_TIMEOUT_S = 0.003
RECV_FAILURES_TO_DISCONNECT = 50  # recv() errors in a row, not one frame or quiet timeout between: the adapter is gone
CAN_ERR_BUSOFF = 0x40  # linux/can/error.h: error class bit in an error frame's id (socketcan reports bus-off so)


GONE_ERRNOS = {errno.EIO, errno.ENXIO, errno.ENODEV, errno.EBADF, errno.ENETDOWN}
GONE_MESSAGES = ("Input/output error", "device reports readiness to read but returned no data")


def device_gone(exc: BaseException) -> bool:
    """Whether an error (python-can wraps the OS error it met) says the device or bus no longer exists."""
    seen = 0
    while exc is not None and seen < 8:
        if isinstance(exc, OSError) and exc.errno in GONE_ERRNOS:
            return True
        if isinstance(exc, OSError) and exc.args and any(text in str(exc.args[0]) for text in GONE_MESSAGES):
            return True  # pyserial re-raises EIO as SerialException with the message only, and says so for a hang-up
        exc = exc.__cause__ or exc.__context__
        seen += 1
    return False


class CanBackend(BoardSetBackend):
    """Backend over python-can: one frame per message, id = 0x100 + board << 4 + type (see the DBC)."""

    transport_name = "can"

    def __init__(self, cfg, **options):
        super().__init__(cfg, **options)  # raw_log_path=, clock=: see BoardSetBackend
        self.db = load_dbc()
        for bid in self.board_ids:
            try:
                self.db.get_message_by_frame_id(can_id(bid, MsgType.COMMAND))
            except KeyError:
                raise BackendError(f"board id {bid} has no messages in hal/boards.dbc") from None
        self.bus: can.BusABC | None = None
        self.recorder: can.Listener | None = None
        self.channel = cfg.boards.can.channel
        self.error_frames = 0
        self.foreign_frames = 0
        self.decode_errors = [0] * N_BOARDS
        self.undecodable_frames = 0
        self._recv_failures = 0
        self._recv_failure_logged = False
        self.bus_off = False
        self.bus_off_events = 0

    def _open_transport(self) -> None:
        bus_cfg = self.boards.can
        interface = bus_cfg.interface
        if self.boards.ports_file:
            entry = wait_for_ports_file(self.boards.ports_file, "can", self.boards.open_timeout_s)
            self.channel = entry.get("channel", self.channel)
            interface = entry.get("interface", interface)
        try:  # no acceptance filter: error frames must come through; other ids are counted as foreign
            if interface == "slcan":  # python-can's own slcan reads one byte per system call
                self.bus = BulkReadSlcanBus(channel=self.channel, bitrate=bus_cfg.bitrate, **bus_cfg.options)
            else:
                self.bus = can.Bus(interface=interface, channel=self.channel, bitrate=bus_cfg.bitrate, **bus_cfg.options)
        except (can.CanError, OSError, ValueError, TypeError, ImportError) as exc:
            raise BackendError(f"boards.can: cannot open interface {interface!r} channel {self.channel!r}: {exc}") from None
        if self.raw_log_path:
            self.recorder = can.Logger(self.raw_log_path)

    def _close_transport(self) -> None:
        if self.bus is not None:
            try:
                self.bus.shutdown()
            except (can.CanError, OSError):
                pass
            self.bus = None
        if self.recorder is not None:
            self.recorder.stop()
            self.recorder = None

    def _send(self, index: int, mtype: MsgType, values: dict) -> bool:
        if self.bus is None or self.disconnected[index]:
            return False
        frame_id = can_id(self.board_ids[index], mtype)
        data = self.db.get_message_by_frame_id(frame_id).encode(values, scaling=False)
        msg = can.Message(arbitration_id=frame_id, data=data, is_extended_id=False, is_rx=False, timestamp=self.clock.time())
        try:
            self.bus.send(msg, timeout=SEND_TIMEOUT_S)
        except Exception as exc:  # noqa: BLE001 - whatever an interface raises is link trouble, never out of exchange()
            # a full tx queue or a slow adapter is a miss; a device that is gone (EIO, ENODEV...) is a disconnect
            self._send_failed(index, str(exc), permanent=device_gone(exc))
            return False
        self._send_ok(index)
        if self.recorder is not None:
            self.recorder.on_message_received(msg)
        return True

    def _receive(self, deadline: float) -> list[tuple[int, Message, float]]:
        """At most one protocol frame per call: the caller loops until its replies are in or the deadline.

        No zero-timeout drain after a frame: some interfaces (slcan) block for their serial timeout on
        an empty read, which would add that much latency to every reply.
        """
        if self.bus is None:
            return []
        while True:
            timeout = deadline - self.clock.perf_counter()
            if timeout <= 0:
                return []
            try:
                frame = self.bus.recv(timeout=timeout)
            except Exception as exc:  # noqa: BLE001 - interfaces' parsers raise IndexError, ValueError, CanOperationError...
                if self._recv_failed(exc):
                    return []
                continue
            self._recv_failures = 0
            if frame is None:
                return []
            t_rx = self.clock.perf_counter()
            if self.recorder is not None:
                self.recorder.on_message_received(frame)
            decoded = self._decode(frame)
            if decoded is not None:
                return [(*decoded, t_rx)]

    def _recv_failed(self, exc: Exception) -> bool:
        """One recv() error: a gone device, or a long run of errors, disconnects every board; anything else is one undecodable frame.

        Returns whether the bus is now disconnected.
        """
        self._recv_failures += 1
        if device_gone(exc) or self._recv_failures >= RECV_FAILURES_TO_DISCONNECT:
            for i in range(N_BOARDS):
                self._mark_disconnected(i, f"{type(exc).__name__}: {exc}")
            return True
        self.undecodable_frames += 1
        self.decode_errors[min(self.awaited, default=0)] += 1  # most likely a reply still awaited (the frame names no board)
        if not self._recv_failure_logged:  # warn once: the loop does not log per tick
            self._recv_failure_logged = True
            log.warning("can_undecodable_frame", interface=self.boards.can.interface, error=f"{type(exc).__name__}: {exc}")
        return False

    def _decode(self, frame: can.Message) -> tuple[int, Message] | None:
        if frame.is_error_frame:
            self.error_frames += 1
            if frame.arbitration_id & CAN_ERR_BUSOFF and not self.bus_off:
                self.bus_off = True
                self.bus_off_events += 1
                log.error("can_bus_off", interface=self.boards.can.interface, channel=self.channel)
            return None
        self.bus_off = False  # any frame received: the bus is back
        board, code = split_can_id(frame.arbitration_id)
        index = self.index_of_board.get(board)
        if index is None or frame.is_extended_id or code not in MsgType._value2member_map_:
            self.foreign_frames += 1
            return None
        try:
            values = self.db.get_message_by_frame_id(frame.arbitration_id).decode(bytes(frame.data), scaling=False)
        except (KeyError, cantools.database.DecodeError, ValueError):
            self.decode_errors[index] += 1
            return None
        return index, Message(board, MsgType(code), values)

    def _missing_link(self, index: int) -> LinkError:
        """While the bus is off, a board without a reply is unreachable, not merely late."""
        return LinkError.DISCONNECTED if self.bus_off else LinkError.MISS

    def _crc_errors(self, index: int) -> int:
        return self.decode_errors[index]

    def _where(self, i: int) -> str:
        return f"{self.boards.can.interface}:{self.channel}"

    def link_stats(self) -> dict:
        out = super().link_stats()
        for entry in out.values():  # bus-wide counters, repeated so every entry has the same keys
            entry["bus_error_frames"] = self.error_frames
            entry["bus_foreign_frames"] = self.foreign_frames
            entry["bus_off_events"] = self.bus_off_events
            entry["bus_undecodable_frames"] = self.undecodable_frames
        return out
