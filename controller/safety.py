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
        self.board_names = [f"board {b.id}" for b in cfg.boards.board]  # as the HAL and its link stats name them
        self.board_cylinders = [tuple(cyls) for cyls in board_cylinders]
        self.startup_misses = 0
        self.ever_answered = np.zeros(len(board_cylinders), dtype=bool)
        self.misses = np.zeros(3, dtype=int)
        self.last_counts = np.full(6, -1, dtype=np.int64)
        self.frozen_ticks = np.zeros(6, dtype=int)
        self.frozen_travel = np.zeros(6)
        self.dt = cfg.period_s
        self.speed_per_volt = sf.valve_speed_m_per_s_per_v
        self.breakaway_v = sf.valve_breakaway_v
        self.last_pos = np.full(6, np.nan)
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
        link_ok = fb.link == _OK
        self.ever_answered |= link_ok
        if self._reply_problem(tick, fb, link_ok, dry_run=False):
            return False
        if link_ok.all():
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
        self.misses[:] = 0
        self.last_counts = np.array(fb.adc_counts, dtype=np.int64)
        self.last_pos = np.array(fb.position_m, dtype=float)
        self.frozen_ticks[:] = 0
        self.frozen_travel[:] = 0.0

    # -- per tick ------------------------------------------------------
    def check(self, tick: int, fb: Feedback, last_u: np.ndarray) -> None:
        """Latch a FAULT if the feedback shows an e-stop, a dead link or an implausible sensor."""
        if self.state in (State.FAULT, State.INIT):
            return
        self._first_problem(tick, fb, last_u, dry_run=False)

    def _reply_problem(self, tick, fb: Feedback, link_ok: np.ndarray, dry_run: bool) -> str:
        """The first fault a board's reply reports about itself (its inputs and status)."""
        replied = link_ok | (fb.link == _FAULT)
        dio, status = fb.dio_in.astype(np.int64), fb.status.astype(np.int64)
        name = self.board_names
        reply_checks = (
            # a board that latched the e-stop replies with link FAULT: its reply still names the cause
            (replied & (((dio & _ESTOP) != 0) | ((status & _ESTOP_LATCHED) != 0)), FaultFlag.ESTOP, lambda b: f"e-stop pressed ({name[b]})"),
            (replied & ((dio & _LIMIT) != 0), FaultFlag.LIMIT_SWITCH,
             lambda b: f"{name[b]} (cylinders {', '.join(map(str, self.board_cylinders[b]))}): limit switch hit"),
            (link_ok & ((dio & _POWER_OK) == 0), FaultFlag.VALVE_POWER, lambda b: f"valve power lost ({name[b]})"),
            ((fb.link == _FAULT) | (link_ok & ((status & _LATCHED) != 0)), FaultFlag.BOARD_FAULT,
             lambda b: f"{name[b]} reports a latched fault ({_status_text(int(fb.status[b]))})"),
        )
        for mask, flag, message in reply_checks:
            if mask.any():
                return self._raise(tick, flag, message(int(np.argmax(mask))), dry_run)
        return ""

    def _first_problem(self, tick, fb: Feedback, last_u, dry_run: bool) -> str:
        """The first fault condition in this feedback (vectorised; messages built only when something is wrong)."""
        link_ok = fb.link == _OK
        self.misses = np.where(link_ok, 0, self.misses + 1)
        cause = self._reply_problem(tick, fb, link_ok, dry_run)
        if cause:
            return cause
        silent = self.misses >= self.cfg.safety.comms_miss_limit
        if silent.any():
            b = int(np.argmax(silent))
            return self._raise(tick, FaultFlag.COMMS, f"{self.board_names[b]}: {self.misses[b]} consecutive ticks without a valid reply "
                               f"(last: {LinkError(int(fb.link[b])).name})", dry_run)
        fresh_cyl = link_ok[self.board_of_cylinder]
        counts = fb.adc_counts
        rail = fresh_cyl & ((counts <= 0) | (counts >= self.adc_max))
        if rail.any():
            c = int(np.argmax(rail))
            return self._raise(tick, FaultFlag.LVDT_RAIL, f"cylinder {c + 1}: LVDT at the ADC rail ({int(counts[c])} counts): wire break?", dry_run)
        step = np.abs(fb.position_m - self.last_pos)
        jump = fresh_cyl & (step > self.cfg.safety.lvdt_jump_m)  # NaN (no previous sample) compares False
        if jump.any():
            c = int(np.argmax(jump))
            return self._raise(tick, FaultFlag.LVDT_JUMP, f"cylinder {c + 1}: LVDT jumped {1000 * (fb.position_m[c] - self.last_pos[c]):+.1f} mm in one tick", dry_run)
        if not dry_run:
            hard = np.abs(last_u) > 0.05 * self.valve_limit
            same = (counts == self.last_counts) & fresh_cyl & hard
            self.frozen_ticks = np.where(same, self.frozen_ticks + 1, 0)
            # Expected travel with an unchanged reading: the command above the breakaway level would move the
            # rod at least speed_per_volt per volt. Dips of the command do not reset it; a changed reading does.
            unchanged = (counts == self.last_counts) & fresh_cyl
            drive = np.maximum(np.abs(last_u) - self.breakaway_v, 0.0)
            self.frozen_travel = np.where(unchanged, self.frozen_travel + drive * self.speed_per_volt * self.dt,
                                          np.where(fresh_cyl, 0.0, self.frozen_travel))
            stuck = (self.frozen_ticks >= self.cfg.safety.lvdt_frozen_ticks) | (self.frozen_travel > self.cfg.safety.lvdt_frozen_travel_m)
            if stuck.any():
                c = int(np.argmax(stuck))
                return self._raise(tick, FaultFlag.LVDT_FROZEN, f"cylinder {c + 1}: LVDT frozen at {int(counts[c])} counts for {self.frozen_ticks[c]} ticks "
                                   f"while commanded {last_u[c]:+.2f} V (expected travel {1000 * self.frozen_travel[c]:.1f} mm)", dry_run)
            self.last_counts = np.where(fresh_cyl, counts, self.last_counts)
            self.last_pos = np.where(fresh_cyl, fb.position_m, self.last_pos)
        return ""

    def _raise(self, tick, flag, cause, dry_run) -> str:
        if not dry_run:
            self.fault(tick, flag, cause)
        return cause

    def clamp(self, u: np.ndarray, pos: np.ndarray, vel: np.ndarray) -> np.ndarray:
        """Valve limit, no push past a soft stroke limit, no push to a higher speed past the velocity limit."""
        u = np.clip(u, -self.valve_limit, self.valve_limit)
        past_hi, past_lo = pos > self.hi, pos < self.lo
        if past_hi.any() or past_lo.any():
            self.stroke_violations += int(past_hi.sum() + past_lo.sum())
            cut = (past_hi & (u > 0)) | (past_lo & (u < 0))
            if cut.any():
                self.flags |= FaultFlag.SOFT_LIMIT
                u = np.where(cut, 0.0, u)
        fast = (np.abs(vel) > self.vel_limit) & (u * vel > 0)
        if fast.any():
            self.flags |= FaultFlag.VELOCITY_LIMIT
            u = np.where(fast, 0.0, u)
        return u
