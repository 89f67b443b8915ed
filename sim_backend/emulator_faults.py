"""Fault injection on the emulator's side of the wire: per-reply faults at a rate, one-shot events at a time.

Event times count from the first COMMAND the emulator receives (so "reset_at_s = 3" means three
seconds into the host's run, however long the host took to start).
"""
from __future__ import annotations

import numpy as np

from hal.protocol import CRC_LEN, HEADER_LEN, MESSAGES, SYNC, FrameDecoder, MsgType, crc16
from rig.cfg_hal import EmulatorFaults


class FaultInjector:
    """Decides, per reply, whether it is sent, dropped, corrupted, preceded by garbage or delayed."""

    def __init__(self, faults: EmulatorFaults, reply_delay_s: float = 0.0):
        self.f = faults
        self.reply_delay_s = reply_delay_s
        self.rng = np.random.default_rng(faults.seed)
        self.t_start: float | None = None
        self.silent: set[int] = set()
        self._pending = self._scheduled_events()

    def _scheduled_events(self) -> list[tuple[float, str, int]]:
        f = self.f
        events = []
        if f.reset_board:
            events.append((f.reset_at_s, "reset", f.reset_board))
        if f.disconnect_board:
            events.append((f.disconnect_at_s, "disconnect", f.disconnect_board))
        if f.silent_board:
            events.append((f.silent_at_s, "silent", f.silent_board))
        if f.estop_at_s > 0:
            events.append((f.estop_at_s, "estop", 0))
        if f.bus_off_at_s > 0:
            events.append((f.bus_off_at_s, "bus_off", 0))
            events.append((f.bus_off_at_s + f.bus_off_s, "bus_on", 0))
        return sorted(events)

    def start(self, now: float) -> None:
        if self.t_start is None:
            self.t_start = now

    def due_events(self, now: float) -> list[tuple[str, int]]:
        if self.t_start is None or not self._pending:
            return []
        elapsed = now - self.t_start
        due = [(kind, board) for at, kind, board in self._pending if at <= elapsed]
        self._pending = [e for e in self._pending if e[0] > elapsed]
        for kind, board in due:
            if kind in ("silent", "disconnect"):
                self.silent.add(board)
        return due

    def is_silent(self, board: int) -> bool:
        return board in self.silent

    def route(self, board: int, mtype: MsgType, now: float) -> tuple[str, float]:
        """(action, send time): action is 'ok', 'drop', 'corrupt' or 'garbage'."""
        f = self.f
        send_at = now + self.reply_delay_s
        if mtype == MsgType.FAULT_REPORT or self.t_start is None:
            return "ok", send_at  # the open sequence and fault reports are never disturbed
        if f.drop_rate and self.rng.random() < f.drop_rate:
            return "drop", send_at
        if f.delay_rate and self.rng.random() < f.delay_rate:
            send_at += f.delay_s
        if f.corrupt_rate and self.rng.random() < f.corrupt_rate:
            return "corrupt", send_at
        if f.garbage_rate and self.rng.random() < f.garbage_rate:
            return "garbage", send_at
        return "ok", send_at


class CrcBlindDecoder(FrameDecoder):
    """Fault accept_bad_crc: a firmware that skips the CRC check (the frame at the first SYNC gets its CRC rewritten)."""

    def _next(self):
        buf = self.buffer
        start = buf.find(SYNC)
        if start >= 0 and len(buf) >= start + HEADER_LEN:
            spec = MESSAGES.get(buf[start + 3])
            end = start + HEADER_LEN + buf[start + 1] + CRC_LEN
            if spec is not None and spec.length == buf[start + 1] and len(buf) >= end:
                buf[end - CRC_LEN : end] = crc16(bytes(buf[start + 1 : end - CRC_LEN])).to_bytes(CRC_LEN, "little")
        return super()._next()
