"""Transport-independent half of the serial and CAN backends: the three boards' protocol state machine.

A subclass supplies the bytes: _open_transport, _close_transport, _send(index, type, values) and
_receive(deadline) -> [(index, Message, t_rx)]. Everything else (identify, configure, the tick's
round trip, link statistics, errors as values) lives here once.
"""
from __future__ import annotations

import numpy as np
import structlog

from hal.backend import (
    N_BOARDS,
    N_CYLINDERS,
    Backend,
    BackendError,
    BoardNotAnswering,
    BoardStatus,
    Command,
    Feedback,
    LinkError,
)
from hal.clock import SYSTEM_CLOCK, Clock
from hal.link_stats import BoardLinkStats
from hal.protocol import BOARD_TIME_UNIT_US, PROTOCOL_MAJOR, FaultCode, Message, MsgType
from rig.calibration import Calibration
from rig.config import RigConfig

log = structlog.get_logger("hal")

CHANNELS_PER_BOARD = 2
SEND_FAILURES_TO_DISCONNECT = 25  # consecutive failed writes (a quarter second at 100 Hz) mean the link is gone
STATUS_BITS = int(BoardStatus.WATCHDOG_TRIPPED | BoardStatus.FAULT_LATCHED | BoardStatus.ESTOP_LATCHED | BoardStatus.ADC_RAIL)


class BoardSetBackend(Backend):
    """Three dual-cylinder boards spoken to with hal.protocol; the transport is left to subclasses."""

    transport_name = "?"

    def __init__(self, cfg: RigConfig, raw_log_path: str | None = None, clock: Clock = SYSTEM_CLOCK, **options):
        if options:
            raise BackendError(f"{type(self).__name__}: unknown options {sorted(options)}")
        self.cfg = cfg
        self.boards = cfg.boards
        self.raw_log_path = raw_log_path
        self.clock = clock
        self.cal = Calibration(cfg.cylinders)
        self.board_ids = [b.id for b in cfg.boards.board]
        if len(self.board_ids) != N_BOARDS:
            raise BackendError(f"boards.board: expected {N_BOARDS} boards, got {len(self.board_ids)}")
        # cylinder index (0-5) of each board's channel 0 and 1
        self.channel_cyl = np.array([[c - 1 for c in b.cylinders] for b in cfg.boards.board])
        self.index_of_board = {bid: i for i, bid in enumerate(self.board_ids)}
        self.stats = [BoardLinkStats() for _ in self.board_ids]
        self.disconnected = [False] * N_BOARDS
        self._send_failures = [0] * N_BOARDS
        self.last_fault: list[dict | None] = [None] * N_BOARDS
        self.first_fault: list[dict | None] = [None] * N_BOARDS  # the report that latched (a watchdog report may follow it)
        self._latched_reports: dict[int, int] = {}  # board index -> status of a latched FAULT_REPORT in this exchange
        self.awaited: set[int] | tuple[int, ...] = ()  # boards whose reply _receive waits for (the likely source of an undecodable frame)
        self.watchdog_ms = max(1, min(65535, round(cfg.safety.watchdog_timeout_s * 1000)))
        self._seq = 0
        self._opened = False
        self._last = self._initial_feedback()
        self._time_raw = [None] * N_BOARDS
        self._time_us = np.zeros(N_BOARDS, dtype=np.int64)

    # --- transport primitives (subclasses) -------------------------------------------------
    def _open_transport(self) -> None:
        raise NotImplementedError

    def _close_transport(self) -> None:
        raise NotImplementedError

    def _send(self, index: int, mtype: MsgType, values: dict) -> bool:
        """Send one message to board `index`; never raises: calls _send_ok or _send_failed and returns which."""
        raise NotImplementedError

    def _receive(self, deadline: float) -> list[tuple[int, Message, float]]:
        """Messages that arrived, waiting until at least one did or `deadline` (perf_counter) passed."""
        raise NotImplementedError

    def _crc_errors(self, index: int) -> int:
        return 0

    def _missing_link(self, index: int) -> LinkError:
        """What a board that did not answer this tick counts as (CAN: DISCONNECTED while bus-off)."""
        return LinkError.MISS

    # --- Backend ---------------------------------------------------------------------------
    def open(self) -> list[dict]:
        self._open_transport()
        try:
            infos = [self._open_board(i) for i in range(N_BOARDS)]
        except BaseException:
            self._close_transport()
            raise
        self._opened = True
        log.info("boards_open", transport=self.transport_name, boards=infos)
        return infos

    def exchange(self, cmd: Command) -> Feedback:
        seq = self._next_seq()
        dac = self._dac_counts(cmd.valve_v)
        dio_out = np.asarray(cmd.dio_out, dtype=np.int64) & 0xFF
        t_sent = np.zeros(N_BOARDS)
        pending = set()
        link = np.full(N_BOARDS, LinkError.MISS, dtype=np.int64)
        for i in range(N_BOARDS):
            if self._send_command(i, seq, dac, int(dio_out[i])):
                t_sent[i] = self.clock.perf_counter()
                pending.add(i)
            elif self.disconnected[i]:
                link[i] = LinkError.DISCONNECTED
            else:
                self.stats[i].misses += 1  # the write failed: nothing to wait for this tick
        fb = self._copy_last(dac)
        deadline = self.clock.perf_counter() + self.boards.reply_timeout_s
        stale_seen = set()
        self._latched_reports.clear()
        self.awaited = pending  # the live set: no allocation per receive
        while pending and self.clock.perf_counter() < deadline:
            for i, msg, t_rx in self._receive(deadline):
                if self._is_current_feedback(i, msg, seq):
                    if i in pending:
                        pending.discard(i)
                        self.stats[i].add_rtt(t_rx - t_sent[i])
                        self._store_feedback(fb, i, msg)
                        link[i] = LinkError.FAULT if msg.values["status"] & BoardStatus.FAULT_LATCHED else LinkError.OK
                elif msg.type == MsgType.FEEDBACK:
                    self.stats[i].late_replies += 1
                    stale_seen.add(i)
        self._account_missing(pending, stale_seen, link)
        self._apply_latched_reports(fb, link)
        fb.link = link
        self._last = fb
        return fb

    def record_raw_traffic_to(self, path: str) -> bool:
        if self.raw_log_path is not None:
            return False
        self.raw_log_path = path
        return True

    def stop_now(self) -> None:
        """Zero valves and enables on every board without waiting for the replies."""
        seq = self._next_seq()
        zero = np.full(N_CYLINDERS, self.cal.zero_volt_counts, dtype=np.int64)
        for i in range(N_BOARDS):
            self._send_command(i, seq, zero, 0)

    def close(self) -> None:
        if not self._opened:
            return
        self._opened = False
        try:
            self.exchange(Command.safe())
        finally:
            self._close_transport()
            log.info("boards_closed", transport=self.transport_name, link=self.link_stats())

    def clear_faults(self) -> None:
        """Re-send the watchdog configuration (a board that reset has lost it), then clear-fault."""
        for i in range(N_BOARDS):
            if self.disconnected[i]:
                continue
            self._request(i, MsgType.CONFIGURE, {"watchdog_ms": self.watchdog_ms}, MsgType.CONFIGURE_ACK)
            reply = self._request(i, MsgType.CLEAR_FAULT, {}, MsgType.CLEAR_FAULT_ACK)
            status = int(reply.values["status"]) if reply is not None else None
            log.info("board_fault_clear", board=self.board_ids[i], answered=reply is not None, status=status)

    def link_stats(self) -> dict:
        out = {}
        for i, bid in enumerate(self.board_ids):
            entry = self.stats[i].as_dict()
            entry["crc_errors"] = self._crc_errors(i)
            if self.last_fault[i] is not None:
                entry["last_fault"] = self.last_fault[i]
                entry["first_fault"] = self.first_fault[i]
            out[f"board{bid}"] = entry
        return out

    # --- open sequence ---------------------------------------------------------------------
    def _open_board(self, i: int) -> dict:
        bid = self.board_ids[i]
        patience = max(self.boards.config_retries, int(self.boards.open_timeout_s / self.boards.config_reply_timeout_s))
        ident = self._request(i, MsgType.IDENTIFY, {}, MsgType.IDENTIFY_REPLY, attempts=patience)  # a board may still boot
        if ident is None:
            waited_s = patience * self.boards.config_reply_timeout_s
            raise BoardNotAnswering(
                f"board {bid}: no answer to IDENTIFY over {self.transport_name} on {self._where(i)} "
                f"({patience} attempts, {waited_s:g} s); check the board's power, its wiring and that the port is the right one"
            )
        self._check_identity(i, ident.values)
        ack = self._request(i, MsgType.CONFIGURE, {"watchdog_ms": self.watchdog_ms}, MsgType.CONFIGURE_ACK)
        if ack is None or ack.values["watchdog_ms"] != self.watchdog_ms:
            raise BackendError(f"board {bid}: watchdog configuration ({self.watchdog_ms} ms) not acknowledged ({self._where(i)})")
        status = int(ack.values["status"])
        info = {
            "board": bid,
            "firmware": f"{ident.values['fw_major']}.{ident.values['fw_minor']}",
            "channels": ident.values["channels"],
            "adc_bits": ident.values["adc_bits"],
            "dac_bits": ident.values["dac_bits"],
            "watchdog_ms": self.watchdog_ms,
            "status_at_open": status,
            "port": self._where(i),
        }
        if status & BoardStatus.FAULT_LATCHED and self.boards.clear_faults_on_open:
            cleared = self._request(i, MsgType.CLEAR_FAULT, {}, MsgType.CLEAR_FAULT_ACK)
            info["status"] = int(cleared.values["status"]) if cleared is not None else status
        else:
            info["status"] = status
        return info

    def _check_identity(self, i: int, v: dict) -> None:
        bid = self.board_ids[i]
        problems = []
        if v["board_id"] != bid:
            problems.append(f"reports board id {v['board_id']}, config says {bid}")
        if v["fw_major"] != PROTOCOL_MAJOR:
            problems.append(f"firmware {v['fw_major']}.{v['fw_minor']} speaks protocol {v['fw_major']}, host needs {PROTOCOL_MAJOR}.x")
        if v["channels"] != CHANNELS_PER_BOARD:
            problems.append(f"has {v['channels']} channels, expected {CHANNELS_PER_BOARD}")
        if v["adc_bits"] != self.cfg.cylinders.adc_bits:
            problems.append(f"ADC is {v['adc_bits']} bits, cylinders.adc_bits = {self.cfg.cylinders.adc_bits}")
        if v["dac_bits"] != self.cfg.cylinders.dac_bits:
            problems.append(f"DAC is {v['dac_bits']} bits, cylinders.dac_bits = {self.cfg.cylinders.dac_bits}")
        if problems:
            raise BackendError(f"board {bid} ({self._where(i)}): " + "; ".join(problems))

    def _request(self, i: int, mtype: MsgType, values: dict, reply_type: MsgType, attempts: int = 0) -> Message | None:
        """Acknowledged message: send, wait for the matching reply, retry; None if never answered."""
        self.awaited = (i,)
        for _attempt in range(attempts or self.boards.config_retries):
            seq = self._next_seq()
            if not self._send(i, mtype, dict(values, seq=seq)):
                if self.disconnected[i]:
                    return None
                continue
            deadline = self.clock.perf_counter() + self.boards.config_reply_timeout_s
            while self.clock.perf_counter() < deadline:
                for j, msg, _t in self._receive(deadline):
                    self.stats[j].frames_received += 1
                    self._note_unsolicited(j, msg)
                    if j == i and msg.type == reply_type and msg.seq == seq:
                        return msg
        return None

    # --- tick helpers ----------------------------------------------------------------------
    def _next_seq(self) -> int:
        self._seq = (self._seq + 1) & 0xFF
        return self._seq

    def _dac_counts(self, valve_v) -> np.ndarray:
        volts = np.asarray(valve_v, dtype=float)
        volts = np.where(np.isfinite(volts), volts, 0.0)  # a NaN command must never reach a valve
        limit = self.cfg.cylinders.valve_limit_v
        return self.cal.volts_to_counts(np.clip(volts, -limit, limit))

    def _send_command(self, i: int, seq: int, dac: np.ndarray, dio_out: int) -> bool:
        if self.disconnected[i]:
            return False
        ch0, ch1 = self.channel_cyl[i]
        return self._send(i, MsgType.COMMAND, {"seq": seq, "dac0": int(dac[ch0]), "dac1": int(dac[ch1]), "dio_out": dio_out})

    def _is_current_feedback(self, i: int, msg: Message, seq: int) -> bool:
        self.stats[i].frames_received += 1
        self._note_unsolicited(i, msg)
        return msg.type == MsgType.FEEDBACK and msg.seq == seq

    def _note_unsolicited(self, i: int, msg: Message) -> None:
        if msg.type != MsgType.FAULT_REPORT:
            return
        self.stats[i].faults_reported += 1
        code = msg.values["fault_code"]
        cause = FaultCode(code).name.lower() if code in FaultCode._value2member_map_ else f"code {code}"
        status = int(msg.values["status"])
        self.last_fault[i] = {"cause": cause, "status": status}
        if self.first_fault[i] is None:
            self.first_fault[i] = self.last_fault[i]
        if status & BoardStatus.FAULT_LATCHED:
            self._latched_reports[i] = status
        log.warning("board_fault", board=self.board_ids[i], cause=cause, status=status)

    def _apply_latched_reports(self, fb: Feedback, link: np.ndarray) -> None:
        """A FAULT_REPORT saying latched faults its board in the tick it arrives, whatever else came (safe side)."""
        for i, status in self._latched_reports.items():
            if link[i] != LinkError.DISCONNECTED:
                link[i] = LinkError.FAULT
            fb.status[i] |= status & STATUS_BITS

    def _store_feedback(self, fb: Feedback, i: int, msg: Message) -> None:
        v = msg.values
        ch0, ch1 = self.channel_cyl[i]
        fb.adc_counts[ch0] = v["adc0"]
        fb.adc_counts[ch1] = v["adc1"]
        fb.position_m[[ch0, ch1]] = self.cal.counts_to_m([v["adc0"], v["adc1"]])
        fb.dio_in[i] = v["dio_in"]
        fb.status[i] = v["status"]
        fb.seq_echo[i] = v["seq"]
        fb.board_time_us[i] = self._unwrap_time(i, v["time_100us"])

    def _unwrap_time(self, i: int, raw: int) -> int:
        last = self._time_raw[i]
        if last is not None:
            self._time_us[i] += ((raw - last) & 0xFFFF) * BOARD_TIME_UNIT_US
        else:
            self._time_us[i] = raw * BOARD_TIME_UNIT_US
        self._time_raw[i] = raw
        return int(self._time_us[i])

    def _account_missing(self, pending: set, stale_seen: set, link: np.ndarray) -> None:
        for i in pending:
            if self.disconnected[i]:
                link[i] = LinkError.DISCONNECTED
            elif i in stale_seen:
                link[i] = LinkError.STALE
                self.stats[i].stale += 1
            else:
                link[i] = self._missing_link(i)
                self.stats[i].misses += 1

    def _copy_last(self, dac: np.ndarray) -> Feedback:
        """This tick's feedback starts as the last one received (held through a miss)."""
        last = self._last
        return Feedback(
            position_m=last.position_m.copy(),
            adc_counts=last.adc_counts.copy(),
            dac_counts=np.asarray(dac, dtype=np.int64).copy(),
            dio_in=last.dio_in.copy(),
            status=last.status.copy(),
            seq_echo=last.seq_echo.copy(),
            board_time_us=last.board_time_us.copy(),
            link=last.link.copy(),
        )

    def _initial_feedback(self) -> Feedback:
        zero_counts = np.zeros(N_CYLINDERS, dtype=np.int64)
        return Feedback(
            position_m=self.cal.counts_to_m(zero_counts),
            adc_counts=zero_counts,
            dac_counts=np.full(N_CYLINDERS, self.cal.zero_volt_counts, dtype=np.int64),
            dio_in=np.zeros(N_BOARDS, dtype=np.int64),
            status=np.zeros(N_BOARDS, dtype=np.int64),
            seq_echo=np.zeros(N_BOARDS, dtype=np.int64),
            board_time_us=np.zeros(N_BOARDS, dtype=np.int64),
            link=np.full(N_BOARDS, LinkError.MISS, dtype=np.int64),
        )

    def _send_failed(self, i: int, reason: str, permanent: bool = False) -> None:
        """A write failed: a timeout is a miss this tick; a lasting or hard failure is a disconnect."""
        self.stats[i].send_errors += 1
        self._send_failures[i] += 1
        if permanent or self._send_failures[i] >= SEND_FAILURES_TO_DISCONNECT:
            self._mark_disconnected(i, reason)

    def _send_ok(self, i: int) -> None:
        self._send_failures[i] = 0
        self.stats[i].frames_sent += 1

    def _mark_disconnected(self, i: int, reason: str) -> None:
        if not self.disconnected[i]:
            self.disconnected[i] = True
            self.stats[i].disconnects += 1
            log.error("board_disconnected", board=self.board_ids[i], transport=self.transport_name, reason=reason)

    def _where(self, i: int) -> str:
        return ""
