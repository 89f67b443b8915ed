"""Serial transport: three boards, one pyserial port each (real adapters, pseudo-terminals, loop://)."""
from __future__ import annotations

import select

import serial

from hal.backend import N_BOARDS, BackendError
from hal.board_set import BoardSetBackend
from hal.ports_file import wait_for_ports_file
from hal.protocol import MESSAGES, FrameDecoder, Message, MsgType, encode_frame
from hal.raw_capture import SerialCapture

POLL_SLEEP_S = 0.0002  # for ports without a file descriptor (loop://)
WRITE_BUDGET_S = 0.005  # how long one frame may take to go out before the rest of it is given up
BOARD_TYPES = frozenset(t for t, spec in MESSAGES.items() if spec.sender == "board")


class SerialBackend(BoardSetBackend):
    """Backend over pyserial: frames of hal.protocol, all three commands written before any reply is awaited."""

    transport_name = "serial"

    def __init__(self, cfg, **options):
        super().__init__(cfg, **options)  # raw_log_path=, clock=: see BoardSetBackend
        self.ports: list[serial.SerialBase | None] = [None] * N_BOARDS
        self.decoders = [FrameDecoder() for _ in range(N_BOARDS)]
        self.port_names = [b.port for b in cfg.boards.board]
        self.capture: SerialCapture | None = None
        self.low_latency = [False] * N_BOARDS
        self.tx_fd: list[int | None] = [None] * N_BOARDS
        self.foreign_frames = [0] * N_BOARDS

    def _open_transport(self) -> None:
        if self.boards.ports_file:
            entry = wait_for_ports_file(self.boards.ports_file, "serial", self.boards.open_timeout_s)
            self.port_names = [self._port_from_entry(entry, bid) for bid in self.board_ids]
        for i, name in enumerate(self.port_names):
            if not name:
                raise BackendError(f"boards.board[{i}].port: empty; name the serial device of board {self.board_ids[i]} (or set boards.ports_file)")
            self.ports[i] = self._open_port(name, i)
        if self.raw_log_path:
            self.capture = SerialCapture(self.raw_log_path, dict(zip(self.board_ids, self.port_names)))

    def _port_from_entry(self, entry: dict, bid: int) -> str:
        port = entry.get("ports", {}).get(str(bid))
        if not port:
            raise BackendError(f"boards.ports_file = {self.boards.ports_file!r}: no port for board {bid}")
        return port

    def _open_port(self, name: str, i: int) -> serial.SerialBase:
        try:
            # exclusive: a second host on the same boards would be a hazard, so its open() fails
            port = serial.serial_for_url(name, baudrate=self.boards.baud, timeout=0, write_timeout=WRITE_BUDGET_S, exclusive=True)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise BackendError(f"boards.board[{i}].port = {name!r}: cannot open: {exc}") from None
        self.tx_fd[i] = _fileno(port)
        if self.tx_fd[i] is not None:
            # pyserial's posix write can raise its write timeout after the whole frame went out, and never says
            # how much did; non-blocking, it returns what the OS took, and _write_frame waits for room itself
            port.write_timeout = 0
        self.low_latency[i] = False
        if self.boards.low_latency:
            try:
                port.set_low_latency_mode(True)
                self.low_latency[i] = True
            except (AttributeError, OSError, ValueError, NotImplementedError):
                pass  # ptys and loop:// have no such mode; USB adapters with ASYNC_LOW_LATENCY do
        port.reset_input_buffer()
        return port

    def _close_transport(self) -> None:
        for i, port in enumerate(self.ports):
            if port is not None:
                try:
                    port.close()
                except (serial.SerialException, OSError):
                    pass
                self.ports[i] = None
        if self.capture is not None:
            self.capture.close()
            self.capture = None

    def _send(self, index: int, mtype: MsgType, values: dict) -> bool:
        port = self.ports[index]
        if port is None or self.disconnected[index]:
            return False
        frame = encode_frame(self.board_ids[index], mtype, values)
        try:
            sent = self._write_frame(index, port, frame)
        except (serial.SerialException, OSError) as exc:
            self._send_failed(index, str(exc), permanent=True)
            return False
        if self.capture is not None and sent:
            self.capture.record(self.board_ids[index], "tx", frame[:sent])  # exactly what the board may have seen
        if sent < len(frame):
            self._send_failed(index, f"write timeout: {sent} of {len(frame)} bytes went out")
            return False
        self._send_ok(index)
        return True

    def _write_frame(self, index: int, port, frame: bytes) -> int:
        """How many bytes of `frame` went out within WRITE_BUDGET_S; the rest is given up (never sent later)."""
        fd = self.tx_fd[index]
        if fd is None:  # loop:// and other handlers without a descriptor: all or nothing
            try:
                return port.write(frame) or 0
            except serial.SerialTimeoutException:
                return 0  # loop:// raises before it writes anything
        sent, deadline = 0, self.clock.perf_counter() + WRITE_BUDGET_S
        while sent < len(frame):
            remaining = deadline - self.clock.perf_counter()
            if remaining <= 0 or not _writable(fd, remaining):
                break
            try:
                sent += port.write(frame[sent:]) or 0  # write_timeout = 0: the count of one os.write
            except serial.SerialTimeoutException:
                break  # not raised by a non-blocking pyserial port; if a handler does, its count is unknown
        return sent

    def _receive(self, deadline: float) -> list[tuple[int, Message, float]]:
        out = self._drain()
        while not out:
            remaining = deadline - self.clock.perf_counter()
            if remaining <= 0:
                break
            self._wait_readable(remaining)
            out = self._drain()
        return out

    def _drain(self) -> list[tuple[int, Message, float]]:
        out = []
        for i, port in enumerate(self.ports):
            if port is None or self.disconnected[i]:
                continue
            try:
                data = port.read(4096)
            except (serial.SerialException, OSError) as exc:
                self._mark_disconnected(i, str(exc))
                continue
            if not data:
                continue
            t_rx = self.clock.perf_counter()
            if self.capture is not None:
                self.capture.record(self.board_ids[i], "rx", data)
            for msg in self.decoders[i].feed(data):
                if msg.board == self.board_ids[i] and msg.type in BOARD_TYPES:
                    out.append((i, msg, t_rx))
                else:  # another board's frame or a host-side type (an echo, a second host): not a reply
                    self.foreign_frames[i] += 1
        return out

    def _wait_readable(self, remaining: float) -> None:
        fds = []
        for i, port in enumerate(self.ports):
            if port is None or self.disconnected[i]:
                continue
            try:
                fds.append(port.fileno())
            except (AttributeError, NotImplementedError, OSError, ValueError, serial.SerialException):
                self.clock.sleep(min(remaining, POLL_SLEEP_S))
                return
        if not fds:
            self.clock.sleep(remaining)
            return
        try:
            select.select(fds, [], [], remaining)
        except (OSError, ValueError):
            self.clock.sleep(min(remaining, POLL_SLEEP_S))

    def _crc_errors(self, index: int) -> int:
        return self.decoders[index].crc_errors

    def _where(self, i: int) -> str:
        return self.port_names[i]

    def _open_board(self, i: int) -> dict:
        info = super()._open_board(i)
        info["low_latency"] = self.low_latency[i]
        return info

    def link_stats(self) -> dict:
        out = super().link_stats()
        for i, bid in enumerate(self.board_ids):
            out[f"board{bid}"]["garbage_bytes"] = self.decoders[i].garbage_bytes
            out[f"board{bid}"]["foreign_frames"] = self.foreign_frames[i]
        return out


def _fileno(port) -> int | None:
    try:
        return port.fileno()
    except (AttributeError, NotImplementedError, OSError, ValueError, serial.SerialException):
        return None


def _writable(fd: int, timeout_s: float) -> bool:
    """Whether the OS has room for more bytes on `fd` within timeout_s (a bad descriptor: let write() say so)."""
    try:
        return bool(select.select([], [fd], [], timeout_s)[1])
    except (OSError, ValueError):
        return True
