"""Serial transport: three boards, one pyserial port each (real adapters, pseudo-terminals, loop://)."""
from __future__ import annotations

import select
import time

import serial

from hal.backend import N_BOARDS, BackendError
from hal.board_set import BoardSetBackend
from hal.ports_file import wait_for_ports_file
from hal.protocol import FrameDecoder, Message, MsgType, encode_frame
from hal.raw_capture import SerialCapture

POLL_SLEEP_S = 0.0002  # for ports without a file descriptor (loop://)


class SerialBackend(BoardSetBackend):
    """Backend over pyserial: frames of hal.protocol, all three commands written before any reply is awaited."""

    transport_name = "serial"

    def __init__(self, cfg, raw_log_path: str | None = None, **options):
        super().__init__(cfg, raw_log_path=raw_log_path, **options)
        self.ports: list[serial.SerialBase | None] = [None] * N_BOARDS
        self.decoders = [FrameDecoder() for _ in range(N_BOARDS)]
        self.port_names = [b.port for b in cfg.boards.board]
        self.capture: SerialCapture | None = None
        self.low_latency = [False] * N_BOARDS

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
            port = serial.serial_for_url(name, baudrate=self.boards.baud, timeout=0, write_timeout=0.005, exclusive=True)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise BackendError(f"boards.board[{i}].port = {name!r}: cannot open: {exc}") from None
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
            port.write(frame)
        except serial.SerialTimeoutException as exc:
            self._send_failed(index, str(exc))
            return False
        except (serial.SerialException, OSError) as exc:
            self._send_failed(index, str(exc), permanent=True)
            return False
        self._send_ok(index)
        if self.capture is not None:
            self.capture.record(self.board_ids[index], "tx", frame)
        return True

    def _receive(self, deadline: float) -> list[tuple[int, Message, float]]:
        out = self._drain()
        while not out:
            remaining = deadline - time.perf_counter()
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
            t_rx = time.perf_counter()
            if self.capture is not None:
                self.capture.record(self.board_ids[i], "rx", data)
            for msg in self.decoders[i].feed(data):
                if msg.board == self.board_ids[i]:
                    out.append((i, msg, t_rx))
        return out

    def _wait_readable(self, remaining: float) -> None:
        fds = []
        for i, port in enumerate(self.ports):
            if port is None or self.disconnected[i]:
                continue
            try:
                fds.append(port.fileno())
            except (AttributeError, NotImplementedError, OSError, ValueError, serial.SerialException):
                time.sleep(min(remaining, POLL_SLEEP_S))
                return
        if not fds:
            time.sleep(remaining)
            return
        try:
            select.select(fds, [], [], remaining)
        except (OSError, ValueError):
            time.sleep(min(remaining, POLL_SLEEP_S))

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
        return out
