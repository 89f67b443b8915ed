"""Board firmware emulator: three boards speaking hal.protocol, driving the plant in real (wall-clock) time.

BoardFirmware is one board's firmware as docs/protocol.md specifies it (identify, configure, command
with watchdog kick, clear-fault, latched faults, DIO, ADC quantisation). BoardEmulator runs three of
them on one transport (ptys, a python-can bus, slcan over a pty; see emulator_transport.py) and
advances the shared plant to the wall clock in whole integration steps between messages.
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np
import structlog

from hal.backend import N_BOARDS, BoardStatus, DioIn, DioOut
from rig.calibration import Calibration
from hal.protocol import BOARD_TIME_UNIT_US, FaultCode, Message, MsgType, frame_length
from rig.config import RigConfig
from sim_backend.emulator_faults import CrcBlindDecoder, FaultInjector

log = structlog.get_logger("emulator")

DEFAULT_WATCHDOG_MS = 30
IDLE_WAIT_S = 0.001  # longest wait for input while a watchdog runs (its resolution)
QUIET_WAIT_S = 0.005  # longest wait while no watchdog runs (no host, or every board latched): less idle CPU
CHANNELS = 2
STALL_S = 0.005  # an iteration this much longer than its planned wait counts as an emulator stall
DIO_IN_DEFINED = int(DioIn.ESTOP | DioIn.LIMIT_SWITCH | DioIn.VALVE_POWER_OK)
ESTOP_IN = int(DioIn.ESTOP)  # a plain int: enum arithmetic costs microseconds per reply


class EmulatedRig:
    """The plant shared by the three boards, kept in step with the wall clock."""

    def __init__(self, cfg: RigConfig, plant, clock=time.monotonic):
        self.plant = plant
        self.dt_s = cfg.sim.dt_s
        self.clock = clock
        self.t0 = clock()
        self.steps = 0
        self.cal = Calibration(cfg.cylinders)
        self.dac_counts = np.full(6, self.cal.zero_volt_counts, dtype=np.int64)
        self.extra_dio_in = 0  # bits forced on every board's inputs (fault injection: e-stop)
        self.max_advance_s = 0.0  # longest single plant.advance call (diagnostics of emulator stalls)
        self._dio_steps = -1
        self._adc_steps = -1
        self._adc: list[int] = [0] * 6  # plain ints: a board's reply reads two of them, numpy would cost more than it saves
        self._dio: list[int] = [0] * N_BOARDS
        plant.set_dac_counts(self.dac_counts)

    def warm_up(self, now: float) -> None:
        """Run every plant call once (JIT compilation, first allocations), then restart the clock at `now`.

        Without it the first command after start-up stalls the boards for tens of milliseconds.
        """
        for _ in range(2):
            self.plant.set_dac_counts(self.dac_counts.copy())
            self.plant.advance(self.dt_s)
            self.plant.adc_counts()
            self.plant.dio_in()
            self.steps += 1
        self.t0 = now - self.steps * self.dt_s

    def sync(self, now: float) -> None:
        """Advance the plant to `now` in whole steps of dt (never backwards, never partial)."""
        due = int((now - self.t0) / self.dt_s) - self.steps
        if due > 0:
            start = time.perf_counter()
            self.plant.advance(due * self.dt_s)
            self.steps += due
            self.max_advance_s = max(self.max_advance_s, time.perf_counter() - start)

    def adc(self, cylinders) -> tuple[list[int], bool]:
        """Quantised, range-limited ADC counts of the given cylinders and whether one sits at a rail."""
        full = self.cal.adc_full_scale
        if self._adc_steps != self.steps:  # the plant only changes at its steps: read it once per step
            self._adc = [min(max(int(c), 0), full) for c in self.plant.adc_counts()]
            self._adc_steps = self.steps
        counts = [self._adc[c] for c in cylinders]
        return counts, any(c == 0 or c == full for c in counts)

    def dio_in(self, index: int) -> int:
        """Digital inputs of board `index`, read from the plant once per integration step."""
        if self._dio_steps != self.steps:
            self._dio = [int(d) for d in self.plant.dio_in()]
            self._dio_steps = self.steps
        return (self._dio[index] | self.extra_dio_in) & DIO_IN_DEFINED  # reserved bit 3 is sent as zero

    def apply(self, cylinders, counts) -> None:
        for cylinder, count in zip(cylinders, counts):
            self.dac_counts[cylinder] = count
        self.plant.set_dac_counts(self.dac_counts.copy())  # the plant keeps what it is given


class BoardFirmware:
    """One dual-cylinder board: protocol handling, watchdog, latched faults."""

    def __init__(self, board_id: int, index: int, cylinders, rig: EmulatedRig, cfg: RigConfig, now: float):
        self.board_id = board_id
        self.index = index
        self.cylinders = [c - 1 for c in cylinders]
        self.rig = rig
        self.fw_version = cfg.boards.emulator.fw_version
        self.adc_bits = cfg.cylinders.adc_bits
        self.dac_bits = cfg.cylinders.dac_bits
        self.zero_counts = rig.cal.zero_volt_counts
        self.dac_full_scale = rig.cal.dac_full_scale
        self.defects = cfg.boards.emulator.faults  # seq_echo_7bit, no_watchdog, latch_self_clears (board-check tests)
        self.boot(now)  # its FAULT_REPORT goes nowhere: no host listens yet

    def boot(self, now: float) -> list[tuple[MsgType, dict]]:
        """Power-on (or reset) state: outputs off, BOARD_RESET latched until the host clears it."""
        self.boot_time = now
        self.watchdog_s = DEFAULT_WATCHDOG_MS / 1000
        self.armed = False
        self.last_command_t = now
        self.last_seq = 0
        self.dio_out = 0
        self.status = BoardStatus(0)
        self.rig.apply(self.cylinders, [self.zero_counts] * CHANNELS)
        return self._latch(BoardStatus.FAULT_LATCHED, FaultCode.BOARD_RESET, now)

    @property
    def watching(self) -> bool:
        """The watchdog is armed and has not tripped yet."""
        return self.armed and not self.status & BoardStatus.WATCHDOG_TRIPPED

    def handle(self, msg: Message, now: float) -> list[tuple[MsgType, dict]]:
        handler = {
            MsgType.IDENTIFY: self._identify,
            MsgType.CONFIGURE: self._configure,
            MsgType.COMMAND: self._command,
            MsgType.CLEAR_FAULT: self._clear_fault,
        }.get(msg.type)
        return handler(msg.values, now) if handler else []  # board->host types are ignored

    def poll(self, now: float) -> list[tuple[MsgType, dict]]:
        """Checks a firmware runs from its timer interrupt: watchdog expiry and the e-stop input."""
        out = self._check_estop(now)
        if self.watching and now - self.last_command_t > self.watchdog_s and not self.defects.no_watchdog:
            out += self._latch(BoardStatus.WATCHDOG_TRIPPED | BoardStatus.FAULT_LATCHED, FaultCode.WATCHDOG, now)
        return out

    def _identify(self, v: dict, now: float):
        major, minor = self.fw_version
        return [(MsgType.IDENTIFY_REPLY, {
            "seq": v["seq"], "fw_major": major, "fw_minor": minor, "board_id": self.board_id,
            "channels": CHANNELS, "adc_bits": self.adc_bits, "dac_bits": self.dac_bits,
        })]

    def _configure(self, v: dict, now: float):
        if v["watchdog_ms"] >= 1:
            self.watchdog_s = v["watchdog_ms"] / 1000
        ms = round(self.watchdog_s * 1000)
        return [(MsgType.CONFIGURE_ACK, {"seq": v["seq"], "watchdog_ms": ms, "status": int(self.status)})]

    def _command(self, v: dict, now: float):
        self.armed = True
        self.last_command_t = now
        self.last_seq = v["seq"]
        out = self._check_estop(now)
        if self.defects.latch_self_clears and self.status & BoardStatus.WATCHDOG_TRIPPED:
            self.status = BoardStatus(0)
        adc, rail = self.rig.adc(self.cylinders)  # sampled as the command is applied
        dio_in = self.rig.dio_in(self.index)
        if self.status & BoardStatus.FAULT_LATCHED:
            self.dio_out = 0
            dac = [self.zero_counts] * CHANNELS
        else:
            self.dio_out = v["dio_out"] & (DioOut.VALVE_ENABLE | DioOut.PUMP_ENABLE)
            dac = [min(v["dac0"], self.dac_full_scale), min(v["dac1"], self.dac_full_scale)]
            if not self.dio_out & DioOut.VALVE_ENABLE:
                dac = [self.zero_counts] * CHANNELS  # the enable relay cuts the valve amplifier
        self.rig.apply(self.cylinders, dac)
        status = self.status | (BoardStatus.ADC_RAIL if rail else 0)
        out.append((MsgType.FEEDBACK, {
            "seq": v["seq"] & 0x7F if self.defects.seq_echo_7bit else v["seq"], "adc0": adc[0], "adc1": adc[1], "dio_in": dio_in,
            "status": int(status), "time_100us": self._board_time(now),
        }))
        return out

    def _clear_fault(self, v: dict, now: float):
        if not self.rig.dio_in(self.index) & ESTOP_IN:
            self.status = BoardStatus(0)
            self.armed = False  # re-armed by the next command
        return [(MsgType.CLEAR_FAULT_ACK, {"seq": v["seq"], "status": int(self.status)})]

    def _check_estop(self, now: float):
        if self.rig.dio_in(self.index) & ESTOP_IN and not self.status & BoardStatus.ESTOP_LATCHED:
            return self._latch(BoardStatus.ESTOP_LATCHED | BoardStatus.FAULT_LATCHED, FaultCode.ESTOP, now)
        return []

    def _latch(self, bits: BoardStatus, code: FaultCode, now: float):
        self.status |= bits
        self.dio_out = 0
        self.rig.apply(self.cylinders, [self.zero_counts] * CHANNELS)
        if code != FaultCode.BOARD_RESET:
            log.warning("emulated_board_fault", board=self.board_id, cause=code.name.lower())
        return [(MsgType.FAULT_REPORT, {
            "seq": self.last_seq, "fault_code": int(code), "status": int(self.status),
            "time_100us": self._board_time(now),
        })]

    def _board_time(self, now: float) -> int:
        return int((now - self.boot_time) * 1e6 / BOARD_TIME_UNIT_US) & 0xFFFF


@dataclass
class SelfCheck:
    """The outcome of BoardEmulator.self_check: whether `streak` probes in a row answered within budget_s."""

    ready: bool
    streak: int
    probes: int
    worst_s: float  # the latest in-time answer of the final streak (due time to every board's reply encoded)
    seconds: float

    def describe(self, budget_s: float) -> str:
        return (f"{self.streak} probe ticks in a row answered by every board within {budget_s * 1e3:.1f} ms "
                f"(worst {self.worst_s * 1e3:.2f} ms; {self.probes} probes in {self.seconds:.1f} s)")


class BoardEmulator:
    """Three emulated boards on one transport, with optional fault injection."""

    def __init__(self, cfg: RigConfig, plant, transport, clock=time.monotonic):
        self.cfg = cfg
        self.clock = clock
        self.transport = transport
        self.rig = EmulatedRig(cfg, plant, clock)
        now = clock()
        self.boards = {
            b.id: BoardFirmware(b.id, i, b.cylinders, self.rig, cfg, now) for i, b in enumerate(cfg.boards.board)
        }
        assert len(self.boards) == N_BOARDS
        self.faults = FaultInjector(cfg.boards.emulator.faults, cfg.boards.emulator.reply_delay_s)
        if cfg.boards.emulator.faults.accept_bad_crc and hasattr(transport, "decoders"):
            transport.decoders = {bid: CrcBlindDecoder() for bid in transport.decoders}  # serial only: CAN has no body CRC
        self._delayed: list[tuple[float, int, MsgType, dict, str]] = []
        self.commands_received = 0
        self.max_loop_gap_s = 0.0
        self.stalls = 0

    def warm_up(self) -> None:
        self.rig.warm_up(self.clock())

    def self_check(self, rate_hz: float, budget_s: float, needed: int, timeout_s: float) -> SelfCheck:
        """Probe every board with a COMMAND (valves off) at the loop rate, waiting on the transport as run() does,
        until `needed` ticks in a row each had every board's reply encoded within budget_s of the tick's due time
        (wake-up lateness, plant advance, firmware, encoding), or timeout_s passes. Run before the host can find
        the boards; the fault injector never sees the probes. Afterwards every board boots afresh (power-on state)."""
        period, start = 1.0 / rate_hz, self.clock()
        due, streak, probes, worst = start + period, 0, 0, 0.0
        while streak < needed and self.clock() - start < timeout_s:
            while (left := due - self.clock()) > 0:
                self.transport.receive(left)  # nobody has the ports yet: this only waits, as the serving loop does
            late = self._probe(probes) - due
            probes += 1
            streak, worst = (streak + 1, max(worst, late)) if late <= budget_s else (0, 0.0)
            due = max(due + period, self.clock())  # a late tick does not make the next ones come in a burst
        self._reboot()
        return SelfCheck(streak >= needed, streak, probes, worst, self.clock() - start)

    def _probe(self, number: int) -> float:
        """One probe COMMAND to every board, answered and encoded by the transport as for the host; the time when all
        are done."""
        values = {"seq": number & 0xFF, "dac0": 0, "dac1": 0, "dio_out": 0}
        for board_id, fw in self.boards.items():
            now = self.clock()
            self.rig.sync(now)
            for mtype, reply in fw.handle(Message(board_id, MsgType.COMMAND, values), now):
                self.transport.encoded(board_id, mtype, reply)
        return self.clock()

    def _reboot(self) -> None:
        """Every board back to its power-on state (BOARD_RESET latched, watchdog off, outputs off)."""
        now = self.clock()
        for fw in self.boards.values():
            fw.boot(now)

    def step(self, wait_s: float | None = None) -> float:
        """One pass: wait for input (at most wait_s), answer it, run the timers, advance the plant; the wait planned."""
        if wait_s is None:
            wait_s = IDLE_WAIT_S if any(fw.watching for fw in self.boards.values()) else QUIET_WAIT_S
        if self._delayed:  # wake in time for the next held-back reply
            wait_s = max(0.0, min(wait_s, min(d[0] for d in self._delayed) - self.clock()))
        for board_id, msg in self.transport.receive(wait_s):
            self._on_message(board_id, msg)
        now = self.clock()
        for board_id, fw in self.boards.items():
            for reply in fw.poll(now):
                self._emit(board_id, *reply, now)
        self._timed_faults(now)
        self._flush_delayed(now)
        self.rig.sync(now)
        return wait_s

    def run(self, stop: threading.Event | None = None, duration_s: float | None = None) -> None:
        end = None if duration_s is None else self.clock() + duration_s
        last = self.clock()
        while not (stop is not None and stop.is_set()) and (end is None or self.clock() < end):
            waited = self.step()
            now = self.clock()
            self._note_gap(now - last - waited)
            last = now

    def _note_gap(self, late_s: float) -> None:
        """An iteration longer than its planned wait by a few ms means the emulator itself was late (CPU starved)."""
        self.max_loop_gap_s = max(self.max_loop_gap_s, late_s)
        if late_s > STALL_S:
            self.stalls += 1

    def _on_message(self, board_id: int, msg: Message) -> None:
        fw = self.boards.get(board_id)
        if fw is None or self.faults.is_silent(board_id):
            return
        now = self.clock()
        if msg.type == MsgType.COMMAND:
            self.commands_received += 1
            self.faults.start(now)
        self.rig.sync(now)
        for mtype, values in fw.handle(msg, now):
            self._emit(board_id, mtype, values, now, self._wire_time_s(msg.type, mtype))

    def _wire_time_s(self, request: MsgType, reply: MsgType) -> float:
        """8N1 line time of a request and its reply at [boards.emulator] line_baud (ptys have none)."""
        baud = self.cfg.boards.emulator.line_baud
        if not baud or not self.transport.serial_line:
            return 0.0
        return 10 * (frame_length(request) + frame_length(reply)) / baud

    def _emit(self, board_id: int, mtype: MsgType, values: dict, now: float, wire_s: float = 0.0) -> None:
        action, send_at = self.faults.route(board_id, mtype, now)
        if action == "drop":
            return
        send_at += wire_s
        if send_at > now:
            self._delayed.append((send_at, board_id, mtype, values, action))
            return
        self.transport.send(board_id, mtype, values, action)

    def _flush_delayed(self, now: float) -> None:
        if not self._delayed:
            return
        due = [d for d in self._delayed if d[0] <= now]
        self._delayed = [d for d in self._delayed if d[0] > now]
        for _t, board_id, mtype, values, action in due:
            self.transport.send(board_id, mtype, values, action)

    def _timed_faults(self, now: float) -> None:
        for kind, board_id in self.faults.due_events(now):
            log.warning("emulator_fault_injected", kind=kind, board=board_id)
            if kind == "reset" and board_id in self.boards:
                for reply in self.boards[board_id].boot(now):
                    self._emit(board_id, *reply, now)
            elif kind == "disconnect":
                self.transport.disconnect(board_id)
            elif kind == "estop":
                self.rig.extra_dio_in |= DioIn.ESTOP
            elif kind in ("bus_off", "bus_on") and hasattr(self.transport, "set_bus_off"):
                self.transport.set_bus_off(kind == "bus_off")


class EmulatorThread:
    """Run a BoardEmulator in a background thread (in-process tests, virtual CAN)."""

    def __init__(self, emulator: BoardEmulator):
        self.emulator = emulator
        self.stop_event = threading.Event()
        self.thread = threading.Thread(target=self._run, name="board-emulator", daemon=True)
        self.error: BaseException | None = None

    def _run(self) -> None:
        try:
            self.emulator.run(self.stop_event)
        except BaseException as exc:  # surfaced by stop() so a test sees it
            self.error = exc

    def __enter__(self):
        self.thread.start()
        return self.emulator

    def __exit__(self, *exc):
        self.stop()
        return False

    def stop(self) -> None:
        self.stop_event.set()
        self.thread.join(timeout=5)
        self.emulator.transport.close()
        if self.error is not None:
            raise self.error


def make_plant(cfg: RigConfig):
    """The plant named by [boards.emulator] plant."""
    if cfg.boards.emulator.plant == "integrator":
        from sim_backend.emulator_plant import IntegratorPlant

        return IntegratorPlant(cfg, cfg.sim.seed)
    from sim_backend.plant import Plant

    return Plant(cfg, cfg.sim.seed)
