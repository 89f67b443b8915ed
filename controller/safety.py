"""Safety supervisor: states, plausibility and link checks on every tick, command clamps, latched faults."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import structlog
from numba import njit

from hal.backend import BoardStatus, DioIn, Feedback, LinkError
from rig.config import RigConfig
from runlog.codes import FaultFlag, State  # the log's state and fault codes, defined beside the log format


log = structlog.get_logger("controller.supervisor")


_OK, _FAULT = int(LinkError.OK), int(LinkError.FAULT)
# The link and bit codes the compiled checks read, passed in as an argument: numba would freeze module constants of
# another module into its cached build and not see them change.
CODES = np.array([_OK, _FAULT, DioIn.ESTOP, DioIn.LIMIT_SWITCH, DioIn.VALVE_POWER_OK, BoardStatus.FAULT_LATCHED,
                  BoardStatus.ESTOP_LATCHED], dtype=np.int64)
# What the checks found (the kernels' first return value), in the order they are made: a board's reply about
# itself (these four in _REPLY_MESSAGES' order), a silent board, then per cylinder the ADC rail, a jump, a frozen reading.
NONE, REPLY_ESTOP, REPLY_LIMIT, REPLY_POWER, REPLY_BOARD, COMMS, RAIL, JUMP, FROZEN = range(9)
# (flag, message(board name, its cylinders, status)) of each reply finding.
# A board that latched the e-stop replies with link FAULT: its reply still names the cause.
_REPLY_MESSAGES = {
    REPLY_ESTOP: (FaultFlag.ESTOP, lambda name, cyls, status: f"e-stop pressed ({name})"),
    REPLY_LIMIT: (FaultFlag.LIMIT_SWITCH, lambda name, cyls, status: f"{name} (cylinders {', '.join(map(str, cyls))}): limit switch hit"),
    REPLY_POWER: (FaultFlag.VALVE_POWER, lambda name, cyls, status: f"valve power lost ({name})"),
    REPLY_BOARD: (FaultFlag.BOARD_FAULT, lambda name, cyls, status: f"{name} reports a latched fault ({_status_text(status)})"),
}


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


class Sample:
    """One tick's feedback copied into arrays of fixed types, the ones the compiled checks and laws were built for.

    Backends differ (uint8 or int64 bits, int or float arrays): taken as they come, each new kind of array would
    compile afresh in the middle of a run. Counts are held as floats (exact for any ADC's counts).
    """

    def __init__(self, board_of_cylinder: np.ndarray, n_boards: int):
        self.board_of_cylinder = board_of_cylinder
        self.pos, self.counts = np.zeros(len(board_of_cylinder)), np.zeros(len(board_of_cylinder))
        self.link = np.full(n_boards, _OK, dtype=np.int64)
        self.dio, self.status = np.zeros(n_boards, dtype=np.int64), np.zeros(n_boards, dtype=np.int64)
        self.fresh = np.zeros(len(board_of_cylinder), dtype=np.bool_)  # per cylinder: its board answered in this tick

    def take(self, fb: Feedback) -> "Sample":
        fresh(self.fill(fb).link, self.board_of_cylinder, CODES, self.fresh)
        return self

    def fill(self, fb: Feedback) -> "Sample":
        """take() but fresh, which the caller's kernel works out."""
        self.pos[:] = fb.position_m
        self.counts[:] = fb.adc_counts
        self.link[:] = fb.link
        self.dio[:] = fb.dio_in
        self.status[:] = fb.status
        return self


class Supervisor:
    """Checks feedback, owns the state machine, and clamps commands to the soft envelope.

    In INIT it only waits for the first tick in which every board answered with fresh feedback
    (startup_check), checking what the replies that did arrive report; that feedback then seeds every
    "previous sample" reference (seed), so nothing downstream starts from the HAL's placeholder.
    The numeric checks and the clamp are compiled (numba, no fast-math); the messages are built here, only
    when something is wrong (docs/timing.md, "What a tick costs").
    """

    def __init__(self, cfg: RigConfig, board_cylinders: list[tuple[int, int]]):
        sf, cyl = cfg.safety, cfg.cylinders
        self.cfg = cfg
        self.state = State.INIT
        self.lo, self.hi = float(sf.stroke_margin_m), float(cyl.stroke_m - sf.stroke_margin_m)
        self.valve_limit = float(cyl.valve_limit_v)
        self.vel_limit = float(sf.velocity_limit_m_per_s)
        self.adc_max = (1 << cyl.adc_bits) - 1
        self.board_of_cylinder = np.zeros(6, dtype=np.int64)
        for b, cyls in enumerate(board_cylinders):
            for c in cyls:
                self.board_of_cylinder[c - 1] = b
        self.board_names = [f"board {b.id}" for b in cfg.boards.board]  # as the HAL and its link stats name them
        self.board_cylinders = [tuple(cyls) for cyls in board_cylinders]
        self.startup_misses = 0
        self.ever_answered = np.zeros(len(board_cylinders), dtype=bool)
        # per-board and per-cylinder history of the checks: the compiled checks update it in place (never rebound)
        self.misses = np.zeros(len(board_cylinders), dtype=np.int64)
        self.last_counts = np.full(6, -1.0)
        self.last_pos = np.full(6, np.nan)
        self.frozen_ticks = np.zeros(6, dtype=np.int64)
        self.frozen_travel = np.zeros(6)
        self.history = (self.misses, self.last_counts, self.last_pos, self.frozen_ticks, self.frozen_travel)  # problem()'s
        self.clamp_limits = (self.valve_limit, self.lo, self.hi, self.vel_limit)  # clamp_commands()'s limits
        # the checks' limits, in problem()'s argument order
        self.limits = (int(sf.comms_miss_limit), float(self.adc_max), float(sf.lvdt_jump_m), 0.05 * self.valve_limit,
                       float(sf.valve_breakaway_v), float(sf.valve_speed_m_per_s_per_v), float(cfg.period_s),
                       int(sf.lvdt_frozen_ticks), float(sf.lvdt_frozen_travel_m))
        self.faults: list[Fault] = []
        self.transitions: list[tuple[int, State, State, str]] = []
        self.flags = 0
        self.stroke_violations = 0

    def sample(self) -> Sample:
        """An empty Sample for this rig's boards (the caller keeps it and takes every tick's feedback into it)."""
        return Sample(self.board_of_cylinder, len(self.board_names))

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

    def reset(self, tick: int, sample: Sample) -> bool:
        """Explicit recovery: leave FAULT for READY only on fresh feedback from every board showing no fault condition."""
        if self.state != State.FAULT:
            return True
        if not np.all(sample.link == _OK):  # the restart is planned from this feedback: it must be measured
            return False
        self.seed(sample)
        saved = self.state
        self.state = State.READY  # evaluate the checks as if running
        cause = self._first_problem(tick, sample, np.zeros(6), dry_run=True)
        if cause:
            self.state = saved
            return False
        self.flags = 0
        self.transitions.append((tick, State.FAULT, State.READY, "explicit reset"))
        log.info("supervisor.transition", tick=tick, src="FAULT", dst="READY", cause="explicit reset")
        return True

    # -- start-up ------------------------------------------------------
    def startup_check(self, tick: int, sample: Sample) -> bool:
        """INIT: True once every board answered in this tick with fresh feedback (then seeded from it).

        What the replies that did arrive report (e-stop, limit switch, valve power, a latched board fault)
        faults at once; a tick without every board counts against safety.startup_miss_limit, then COMMS.
        """
        if self.state != State.INIT:
            return False
        link_ok = sample.link == _OK
        self.ever_answered |= link_ok
        found, b = reply_problem(sample.link, sample.dio, sample.status, CODES)
        if found:
            self._raise(tick, *self._reply_fault(found, b, sample), False)
            return False
        if link_ok.all():
            self.seed(sample)
            return True
        self.startup_misses += 1
        if self.startup_misses >= self.cfg.safety.startup_miss_limit:
            self.fault(tick, FaultFlag.COMMS, self._startup_cause(sample))
        return False

    def _startup_cause(self, sample: Sample) -> str:
        limit = self.cfg.safety.startup_miss_limit
        head = f"start-up: {limit} ticks without fresh feedback from every board in one tick"
        never = np.flatnonzero(~self.ever_answered)
        if never.size:
            named = ", ".join(f"{self.board_names[b]} (last: {LinkError(int(sample.link[b])).name})" for b in never)
            return f"{head}; never answered: {named}"
        missing = ", ".join(f"{self.board_names[b]} ({LinkError(int(sample.link[b])).name})" for b in np.flatnonzero(sample.link != _OK))
        return f"{head}; every board answered at some tick, never all together (last tick missing: {missing})"

    def seed(self, sample: Sample) -> None:
        """Every per-cylinder "previous sample" starts from this measured feedback."""
        self.misses[:] = 0
        self.last_counts[:] = sample.counts
        self.last_pos[:] = sample.pos
        self.frozen_ticks[:] = 0
        self.frozen_travel[:] = 0.0

    # -- per tick ------------------------------------------------------
    def check(self, tick: int, sample: Sample, last_u: np.ndarray) -> None:
        """Latch a FAULT if the feedback shows an e-stop, a dead link or an implausible sensor."""
        if self.state in (State.FAULT, State.INIT):
            return
        self._first_problem(tick, sample, last_u, dry_run=False)

    def _first_problem(self, tick, sample: Sample, last_u: np.ndarray, dry_run: bool) -> str:
        """The first fault condition in this feedback, raised (unless dry_run) and described; "" when there is none."""
        found, index = problem(sample.link, sample.dio, sample.status, sample.counts, sample.pos, sample.fresh, last_u,
                               self.history, CODES, self.limits, dry_run)
        return self.found(tick, found, index, sample, last_u, dry_run)

    def found(self, tick, found: int, index: int, sample: Sample, last_u: np.ndarray, dry_run: bool = False) -> str:
        """What problem() found (with self.history and self.limits) raised, unless dry_run, and described; "" for NONE."""
        if found == NONE:
            return ""
        if found < COMMS:
            return self._raise(tick, *self._reply_fault(found, index, sample), dry_run)
        return self._raise(tick, *self._sensor_fault(found, index, sample, last_u), dry_run)

    def _reply_fault(self, found: int, b: int, sample: Sample) -> tuple:
        flag, message = _REPLY_MESSAGES[found]
        status = int(sample.status[b])
        return flag, message(self.board_names[b], self.board_cylinders[b], status)

    def _sensor_fault(self, found: int, i: int, sample: Sample, last_u: np.ndarray) -> tuple:
        """The flag and message of a silent board (i the board) or a cylinder's implausible reading (i the cylinder)."""
        if found == COMMS:
            return FaultFlag.COMMS, (f"{self.board_names[i]}: {int(self.misses[i])} consecutive ticks without a valid reply "
                                     f"(last: {LinkError(int(sample.link[i])).name})")
        counts = int(sample.counts[i])
        if found == RAIL:
            return FaultFlag.LVDT_RAIL, f"cylinder {i + 1}: LVDT at the ADC rail ({counts} counts): wire break?"
        if found == JUMP:
            jump = float(sample.pos[i]) - float(self.last_pos[i])
            return FaultFlag.LVDT_JUMP, f"cylinder {i + 1}: LVDT jumped {1000 * jump:+.1f} mm in one tick"
        return FaultFlag.LVDT_FROZEN, (f"cylinder {i + 1}: LVDT frozen at {counts} counts for {int(self.frozen_ticks[i])} ticks "
                                       f"while commanded {float(last_u[i]):+.2f} V (expected travel {1000 * float(self.frozen_travel[i]):.1f} mm)")

    def _raise(self, tick, flag, cause, dry_run) -> str:
        if not dry_run:
            self.fault(tick, flag, cause)
        return cause

    def clamp(self, u: np.ndarray, pos: np.ndarray, vel: np.ndarray) -> np.ndarray:
        """Valve limit, no push past a soft stroke limit, no push to a higher speed past the velocity limit.

        u (a float array) is clamped in place and returned.
        """
        self.clamped(*clamp_commands(u, pos, vel, *self.clamp_limits))
        return u

    def clamped(self, soft: bool, fast: bool, violations: int) -> None:
        """Count what clamp_commands() reported (the tick's compiled path calls it directly, with clamp_limits)."""
        self.stroke_violations += violations
        if soft:
            self.flags |= FaultFlag.SOFT_LIMIT
        if fast:
            self.flags |= FaultFlag.VELOCITY_LIMIT


# -- compiled per-tick work: plain loops over the boards and cylinders (numba without fast-math: the IEEE operations
# as written, in order, so committed logs replay bit for bit) --
@njit(cache=True)
def fresh(link, board_of_cylinder, codes, out):
    """Per cylinder: its board's reply came in this tick."""
    for c in range(out.shape[0]):
        out[c] = link[board_of_cylinder[c]] == codes[0]


@njit(cache=True)
def reply_problem(link, dio, status, codes):
    """(finding, board) of the first fault a board's reply reports about itself (its inputs and status), or (NONE, 0)."""
    ok_code, fault_code, estop, limit, power_ok, latched, estop_latched = (codes[0], codes[1], codes[2], codes[3], codes[4],
                                                                          codes[5], codes[6])
    for found in (REPLY_ESTOP, REPLY_LIMIT, REPLY_POWER, REPLY_BOARD):
        for b in range(link.shape[0]):
            ok, faulted = link[b] == ok_code, link[b] == fault_code
            if found == REPLY_ESTOP:
                applies = (ok or faulted) and (dio[b] & estop != 0 or status[b] & estop_latched != 0)
            elif found == REPLY_LIMIT:
                applies = (ok or faulted) and dio[b] & limit != 0
            elif found == REPLY_POWER:
                applies = ok and dio[b] & power_ok == 0
            else:
                applies = faulted or (ok and status[b] & latched != 0)
            if applies:
                return found, b
    return NONE, 0


@njit(cache=True)
def problem(link, dio, status, counts, pos, fresh, last_u, history, codes, limits, dry_run):
    """(finding, board or cylinder) of the first fault condition in this feedback, or (NONE, 0).

    Order: what a reply reports, a silent board, then per cylinder the ADC rail, a jump, a frozen reading. The
    miss counts always move on; the frozen counters only without a dry run, the previous samples only without a finding.
    Frozen: two counters per cylinder, ticks of an unchanged reading while commanded hard, and the travel the commands
    above the breakaway level imply (speed_per_volt per volt); dips of the command do not reset them, a changed reading does.
    history, limits: Supervisor.history and Supervisor.limits.
    """
    misses, last_counts, last_pos, frozen_ticks, frozen_travel = history
    (comms_miss_limit, adc_max, jump_m, hard_v, breakaway_v, speed_per_volt, dt, frozen_ticks_limit,
     frozen_travel_limit) = limits
    for b in range(link.shape[0]):
        misses[b] = 0 if link[b] == codes[0] else misses[b] + 1
    found, b = reply_problem(link, dio, status, codes)
    if found != NONE:
        return found, b
    for b in range(link.shape[0]):
        if misses[b] >= comms_miss_limit:
            return COMMS, b
    n = counts.shape[0]
    for c in range(n):
        if fresh[c] and (counts[c] <= 0 or counts[c] >= adc_max):
            return RAIL, c
    for c in range(n):
        if fresh[c] and abs(pos[c] - last_pos[c]) > jump_m:  # NaN (no previous sample) compares False
            return JUMP, c
    if dry_run:
        return NONE, 0
    for c in range(n):
        unchanged = fresh[c] and counts[c] == last_counts[c]
        frozen_ticks[c] = frozen_ticks[c] + 1 if unchanged and abs(last_u[c]) > hard_v else 0
        if unchanged:
            drive = abs(last_u[c]) - breakaway_v
            drive = 0.0 if 0.0 > drive else drive  # max(drive, 0.0), NaN kept
            frozen_travel[c] = frozen_travel[c] + drive * speed_per_volt * dt
        elif fresh[c]:
            frozen_travel[c] = 0.0
    for c in range(n):
        if frozen_ticks[c] >= frozen_ticks_limit or frozen_travel[c] > frozen_travel_limit:
            return FROZEN, c
    for c in range(n):
        if fresh[c]:
            last_counts[c] = counts[c]
            last_pos[c] = pos[c]
    return NONE, 0


@njit(cache=True)
def clamp_commands(u, pos, vel, limit, lo, hi, vel_limit):
    """Supervisor.clamp on u in place; returns (cut at a soft stroke limit, cut at the velocity limit, stroke violations)."""
    soft, fast, violations = False, False, 0
    for i in range(u.shape[0]):
        x = -limit if -limit > u[i] else u[i]  # min(max(x, -limit), limit), np.clip's result, NaN included
        u[i] = limit if limit < x else x
    for i in range(u.shape[0]):
        past_hi, past_lo = pos[i] > hi, pos[i] < lo
        if past_hi or past_lo:
            violations += 1
            if (past_hi and u[i] > 0) or (past_lo and u[i] < 0):
                soft = True
                u[i] = 0.0
    for i in range(u.shape[0]):
        if abs(vel[i]) > vel_limit and u[i] * vel[i] > 0:
            fast = True
            u[i] = 0.0
    return soft, fast, violations


KERNELS = (fresh, reply_problem, problem, clamp_commands)


def warm_up(supervisor: Supervisor) -> None:
    """Load (or compile) this module's kernels with the types a tick passes, on scratch arrays."""
    sample = supervisor.sample()
    fresh(sample.link, sample.board_of_cylinder, CODES, sample.fresh)
    reply_problem(sample.link, sample.dio, sample.status, CODES)
    z = np.zeros(6)
    history = tuple(a.copy() for a in supervisor.history)
    problem(sample.link, sample.dio, sample.status, sample.counts, sample.pos, sample.fresh, z, history, CODES,
            supervisor.limits, False)
    clamp_commands(z.copy(), z, z, *supervisor.clamp_limits)
