"""Safety supervisor: states, plausibility and link checks on every tick, command clamps, latched faults."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import structlog

from hal.backend import BoardStatus, DioIn, Feedback, LinkError
from rig.config import RigConfig
from runlog.codes import FaultFlag, State  # the log's state and fault codes, defined beside the log format


log = structlog.get_logger("controller.supervisor")


_OK, _FAULT = int(LinkError.OK), int(LinkError.FAULT)
_ESTOP, _POWER_OK, _LATCHED = int(DioIn.ESTOP), int(DioIn.VALVE_POWER_OK), int(BoardStatus.FAULT_LATCHED)
_LIMIT = int(DioIn.LIMIT_SWITCH)
_ESTOP_LATCHED = int(BoardStatus.ESTOP_LATCHED)
# What a board's reply reports about itself, in the order checked:
# (flag, applies(link_ok, link, dio_in, status), message(board name, its cylinders, status)).
# A board that latched the e-stop replies with link FAULT: its reply still names the cause.
_REPLY_CHECKS = (
    (FaultFlag.ESTOP, lambda ok, link, dio, status: (ok or link == _FAULT) and bool(dio & _ESTOP or status & _ESTOP_LATCHED),
     lambda name, cyls, status: f"e-stop pressed ({name})"),
    (FaultFlag.LIMIT_SWITCH, lambda ok, link, dio, status: (ok or link == _FAULT) and bool(dio & _LIMIT),
     lambda name, cyls, status: f"{name} (cylinders {', '.join(map(str, cyls))}): limit switch hit"),
    (FaultFlag.VALVE_POWER, lambda ok, link, dio, status: ok and not dio & _POWER_OK,
     lambda name, cyls, status: f"valve power lost ({name})"),
    (FaultFlag.BOARD_FAULT, lambda ok, link, dio, status: link == _FAULT or (ok and bool(status & _LATCHED)),
     lambda name, cyls, status: f"{name} reports a latched fault ({_status_text(status)})"),
)
_REPLY_BITS_DIO, _REPLY_BITS_STATUS = _ESTOP | _LIMIT | _POWER_OK, _ESTOP_LATCHED | _LATCHED


def _reply_nominal(dio: int, status: int) -> bool:
    """A fresh reply none of _REPLY_CHECKS applies to: valve power on, no e-stop, no limit switch, nothing latched."""
    return dio & _REPLY_BITS_DIO == _POWER_OK and not status & _REPLY_BITS_STATUS


LATCHING = (FaultFlag.ESTOP | FaultFlag.COMMS | FaultFlag.BOARD_FAULT | FaultFlag.LVDT_RAIL | FaultFlag.LVDT_JUMP
            | FaultFlag.LVDT_FROZEN | FaultFlag.VALVE_POWER | FaultFlag.LIMIT_SWITCH | FaultFlag.OPERATOR_STOP)


def _status_text(status: int) -> str:
    """'status 0x03: watchdog tripped, fault latched' (names the board's own cause of a latch)."""
    names = [flag.name.lower().replace("_", " ") for flag in BoardStatus if status & flag]
    return f"status 0x{status:02x}: {', '.join(names) or 'no bits set'}"


@dataclass
class Fault:
    tick: int
    flag: FaultFlag
    cause: str

    def as_dict(self) -> dict:
        return {"tick": self.tick, "fault": self.flag.name, "cause": self.cause}


class Supervisor:
    """Checks feedback, owns the state machine, and clamps commands to the soft envelope.

    In INIT it only waits for the first tick in which every board answered with fresh feedback
    (startup_check), checking what the replies that did arrive report; that feedback then seeds every
    "previous sample" reference (seed), so nothing downstream starts from the HAL's placeholder.
    """

    def __init__(self, cfg: RigConfig, board_cylinders: list[tuple[int, int]]):
        sf, cyl = cfg.safety, cfg.cylinders
        self.cfg = cfg
        self.state = State.INIT
        self.lo, self.hi = sf.stroke_margin_m, cyl.stroke_m - sf.stroke_margin_m
        self.valve_limit = cyl.valve_limit_v
        self.vel_limit = sf.velocity_limit_m_per_s
        self.adc_max = (1 << cyl.adc_bits) - 1
        self.board_of_cylinder = np.zeros(6, dtype=int)
        for b, cyls in enumerate(board_cylinders):
            for c in cyls:
                self.board_of_cylinder[c - 1] = b
        self.board_index = self.board_of_cylinder.tolist()  # the same, as a list for the per-tick checks
        self.board_names = [f"board {b.id}" for b in cfg.boards.board]  # as the HAL and its link stats name them
        self.board_cylinders = [tuple(cyls) for cyls in board_cylinders]
        self.startup_misses = 0
        self.ever_answered = np.zeros(len(board_cylinders), dtype=bool)
        # per-board and per-cylinder history of the checks, plain lists (read element by element every tick)
        self.misses = [0] * len(board_cylinders)
        self.last_counts = [-1] * 6
        self.frozen_ticks = [0] * 6
        self.frozen_travel = [0.0] * 6
        self.dt = cfg.period_s
        self.speed_per_volt = sf.valve_speed_m_per_s_per_v
        self.breakaway_v = sf.valve_breakaway_v
        self.last_pos = [float("nan")] * 6
        self.faults: list[Fault] = []
        self.transitions: list[tuple[int, State, State, str]] = []
        self.flags = 0
        self.stroke_violations = 0

    # -- state machine -------------------------------------------------
    def to(self, state: State, tick: int, cause: str) -> None:
        if state != self.state and self.state != State.FAULT:
            self.transitions.append((tick, self.state, state, cause))
            log.info("supervisor.transition", tick=tick, src=self.state.name, dst=state.name, cause=cause)
            self.state = state

    def fault(self, tick: int, flag: FaultFlag, cause: str) -> None:
        if self.state == State.FAULT:
            return
        self.faults.append(Fault(tick, flag, cause))
        self.flags |= flag
        self.transitions.append((tick, self.state, State.FAULT, cause))
        log.error("supervisor.fault", tick=tick, src=self.state.name, fault=flag.name, cause=cause)
        self.state = State.FAULT

    def stop_now(self, tick: int, cause: str) -> bool:
        """The operator's stop now: a latched FAULT (valves to zero in this tick, like any fault); False if already terminal."""
        if self.state in (State.SAFE, State.FAULT):
            return False
        self.fault(tick, FaultFlag.OPERATOR_STOP, cause)
        return True

    def reset(self, tick: int, fb: Feedback) -> bool:
        """Explicit recovery: leave FAULT for READY only on fresh feedback from every board showing no fault condition."""
        if self.state != State.FAULT:
            return True
        if not np.all(fb.link == _OK):  # the restart is planned from this feedback: it must be measured
            return False
        self.seed(fb)
        saved = self.state
        self.state = State.READY  # evaluate the checks as if running
        cause = self._first_problem(tick, fb, np.zeros(6), dry_run=True)
        if cause:
            self.state = saved
            return False
        self.flags = 0
        self.transitions.append((tick, State.FAULT, State.READY, "explicit reset"))
        log.info("supervisor.transition", tick=tick, src="FAULT", dst="READY", cause="explicit reset")
        return True

    # -- start-up ------------------------------------------------------
    def startup_check(self, tick: int, fb: Feedback) -> bool:
        """INIT: True once every board answered in this tick with fresh feedback (then seeded from it).

        What the replies that did arrive report (e-stop, limit switch, valve power, a latched board fault)
        faults at once; a tick without every board counts against safety.startup_miss_limit, then COMMS.
        """
        if self.state != State.INIT:
            return False
        link_ok = [link == _OK for link in fb.link.tolist()]
        self.ever_answered |= link_ok
        if self._reply_problem(tick, fb, link_ok, dry_run=False):
            return False
        if all(link_ok):
            self.seed(fb)
            return True
        self.startup_misses += 1
        if self.startup_misses >= self.cfg.safety.startup_miss_limit:
            self.fault(tick, FaultFlag.COMMS, self._startup_cause(fb))
        return False

    def _startup_cause(self, fb: Feedback) -> str:
        limit = self.cfg.safety.startup_miss_limit
        head = f"start-up: {limit} ticks without fresh feedback from every board in one tick"
        never = np.flatnonzero(~self.ever_answered)
        if never.size:
            named = ", ".join(f"{self.board_names[b]} (last: {LinkError(int(fb.link[b])).name})" for b in never)
            return f"{head}; never answered: {named}"
        missing = ", ".join(f"{self.board_names[b]} ({LinkError(int(fb.link[b])).name})" for b in np.flatnonzero(fb.link != _OK))
        return f"{head}; every board answered at some tick, never all together (last tick missing: {missing})"

    def seed(self, fb: Feedback) -> None:
        """Every per-cylinder "previous sample" starts from this measured feedback."""
        self.misses = [0] * len(self.misses)
        self.last_counts = fb.adc_counts.tolist()
        self.last_pos = np.asarray(fb.position_m, dtype=float).tolist()
        self.frozen_ticks = [0] * 6
        self.frozen_travel = [0.0] * 6

    # -- per tick ------------------------------------------------------
    def check(self, tick: int, fb: Feedback, last_u: np.ndarray) -> None:
        """Latch a FAULT if the feedback shows an e-stop, a dead link or an implausible sensor."""
        if self.state in (State.FAULT, State.INIT):
            return
        self._first_problem(tick, fb, last_u, dry_run=False)

    def _reply_problem(self, tick, fb: Feedback, link_ok: list, dry_run: bool) -> str:
        """The first fault a board's reply reports about itself (its inputs and status).

        Plain Python over the three boards: numpy's per-call overhead on 3-element arrays cost the 100 Hz
        tick more than the checks themselves (docs/timing.md, "What a tick costs").
        """
        links, dios, statuses = fb.link.tolist(), fb.dio_in.tolist(), fb.status.tolist()
        if all(link_ok) and all(_reply_nominal(d, st) for d, st in zip(dios, statuses)):
            return ""  # the usual tick: every board answered and reports nothing
        for flag, applies, message in _REPLY_CHECKS:
            for b, ok in enumerate(link_ok):
                if applies(ok, links[b], dios[b], statuses[b]):
                    return self._raise(tick, flag, message(self.board_names[b], self.board_cylinders[b], statuses[b]), dry_run)
        return ""

    def _first_problem(self, tick, fb: Feedback, last_u, dry_run: bool) -> str:
        """The first fault condition in this feedback (messages built only when something is wrong).

        Order: what a reply reports, a silent board, then per cylinder the ADC rail, a jump, a frozen reading.
        """
        link_ok = [link == _OK for link in fb.link.tolist()]
        self.misses = [0 if ok else m + 1 for ok, m in zip(link_ok, self.misses)]
        cause = self._reply_problem(tick, fb, link_ok, dry_run)
        if cause:
            return cause
        for b, m in enumerate(self.misses):
            if m >= self.cfg.safety.comms_miss_limit:
                return self._raise(tick, FaultFlag.COMMS, f"{self.board_names[b]}: {m} consecutive ticks without a valid reply "
                                   f"(last: {LinkError(int(fb.link[b])).name})", dry_run)
        fresh = [link_ok[b] for b in self.board_index]
        counts, pos = fb.adc_counts.tolist(), fb.position_m.tolist()
        cause = self._sensor_problem(tick, fresh, counts, pos, dry_run)
        if cause or dry_run:
            return cause
        cause = self._frozen_problem(tick, fresh, counts, last_u.tolist())
        if cause:
            return cause
        self.last_counts = [n if ok else last for ok, n, last in zip(fresh, counts, self.last_counts)]
        self.last_pos = [p if ok else last for ok, p, last in zip(fresh, pos, self.last_pos)]
        return ""

    def _sensor_problem(self, tick, fresh: list, counts: list, pos: list, dry_run: bool) -> str:
        """An LVDT at the ADC rail (wire break), then one that jumped too far in one tick."""
        for c, ok in enumerate(fresh):
            if ok and (counts[c] <= 0 or counts[c] >= self.adc_max):
                return self._raise(tick, FaultFlag.LVDT_RAIL, f"cylinder {c + 1}: LVDT at the ADC rail ({int(counts[c])} counts): wire break?", dry_run)
        jump_m = self.cfg.safety.lvdt_jump_m
        for c, ok in enumerate(fresh):
            if ok and abs(pos[c] - self.last_pos[c]) > jump_m:  # NaN (no previous sample) compares False
                return self._raise(tick, FaultFlag.LVDT_JUMP, f"cylinder {c + 1}: LVDT jumped {1000 * (pos[c] - self.last_pos[c]):+.1f} mm in one tick", dry_run)
        return ""

    def _frozen_problem(self, tick, fresh: list, counts: list, last_u: list) -> str:
        """A reading that stays identical while the commands would have moved the rod.

        Two counters per cylinder: ticks of an unchanged reading while commanded hard, and the travel the
        commands above the breakaway level imply (speed_per_volt per volt). Dips of the command do not reset
        them; a changed reading does.
        """
        hard_v = 0.05 * self.valve_limit
        for c, ok in enumerate(fresh):
            unchanged = ok and counts[c] == self.last_counts[c]
            self.frozen_ticks[c] = self.frozen_ticks[c] + 1 if unchanged and abs(last_u[c]) > hard_v else 0
            if unchanged:
                drive = max(abs(last_u[c]) - self.breakaway_v, 0.0)
                self.frozen_travel[c] = self.frozen_travel[c] + drive * self.speed_per_volt * self.dt
            elif ok:
                self.frozen_travel[c] = 0.0
        sf = self.cfg.safety
        for c in range(len(fresh)):
            if self.frozen_ticks[c] >= sf.lvdt_frozen_ticks or self.frozen_travel[c] > sf.lvdt_frozen_travel_m:
                return self._raise(tick, FaultFlag.LVDT_FROZEN, f"cylinder {c + 1}: LVDT frozen at {int(counts[c])} counts for {self.frozen_ticks[c]} ticks "
                                   f"while commanded {last_u[c]:+.2f} V (expected travel {1000 * self.frozen_travel[c]:.1f} mm)", False)
        return ""

    def _raise(self, tick, flag, cause, dry_run) -> str:
        if not dry_run:
            self.fault(tick, flag, cause)
        return cause

    def clamp(self, u: np.ndarray, pos: np.ndarray, vel: np.ndarray) -> np.ndarray:
        """Valve limit, no push past a soft stroke limit, no push to a higher speed past the velocity limit.

        Per cylinder in plain floats (as the checks): six values, where numpy's per-call overhead dominates.
        """
        limit = self.valve_limit
        out = [min(max(x, -limit), limit) for x in u.tolist()]  # np.clip's result, NaN included
        pos, vel = pos.tolist(), vel.tolist()
        for i, (p, v) in enumerate(zip(pos, vel)):
            past_hi, past_lo = p > self.hi, p < self.lo
            if past_hi or past_lo:
                self.stroke_violations += 1
                if (past_hi and out[i] > 0) or (past_lo and out[i] < 0):
                    self.flags |= FaultFlag.SOFT_LIMIT
                    out[i] = 0.0
        for i, v in enumerate(vel):
            if abs(v) > self.vel_limit and out[i] * v > 0:
                self.flags |= FaultFlag.VELOCITY_LIMIT
                out[i] = 0.0
        return np.array(out)
