"""ControlCore: one deterministic tick (supervise -> reference -> law -> clamp -> record) shared by live, offline and replay runs."""
from __future__ import annotations

import dataclasses
import hashlib
import time
from pathlib import Path

import numpy as np
import structlog
from numba import njit

from controller import laws, safety
from controller.laws import SlidingMode, VelocityEstimator, make_law
from controller.safety import State, Supervisor
from controller.trajectory import Reference, move_between
from hal.backend import Command, DioOut, Feedback
from rig import calibration as calibration_module
from rig.calibration import Calibration
from rig.config import RigConfig
from runlog.schema import COLUMN_INDEX, SEGMENTS, TICK_COLUMNS

ENABLED = np.full(3, int(DioOut.VALVE_ENABLE | DioOut.PUMP_ENABLE), dtype=np.uint8)
DISABLED = np.zeros(3, dtype=np.uint8)


def _span(name: str) -> slice:
    start = COLUMN_INDEX[f"{name}_1"] if f"{name}_1" in COLUMN_INDEX else COLUMN_INDEX[name]
    return slice(start, start + 6)


COL = {name: COLUMN_INDEX[name] for name in ("t", "tick", "state", "fault_flags", "wake_lateness_us", "compute_us")}
SPAN = {name: _span(name) for name in ("ref", "ref_vel", "ref_acc", "pos", "adc", "u", "dac", "dir", "s")}
POSE = slice(COLUMN_INDEX["pose_d_u"], COLUMN_INDEX["pose_d_u"] + 6)
LINK = slice(COLUMN_INDEX["link_1"], COLUMN_INDEX["link_1"] + 3)
DIO = slice(COLUMN_INDEX["dio_in_1"], COLUMN_INDEX["dio_in_1"] + 3)
STATUS = slice(COLUMN_INDEX["status_1"], COLUMN_INDEX["status_1"] + 3)
# where _fill_row writes each of its arguments (a column or the first of a span), then the DAC counts' span, passed in:
# numba would freeze the schema's module constants into its cached build and not see them change
ROW_AT = np.array([COL["t"], COL["tick"], COL["state"], COL["fault_flags"], COLUMN_INDEX["segment"],
                   *(SPAN[n].start for n in ("ref", "ref_vel", "ref_acc")), POSE.start,
                   *(SPAN[n].start for n in ("pos", "adc", "u", "dir", "s")), LINK.start, DIO.start, STATUS.start,
                   SPAN["dac"].start])
ACTIVE = (State.RUNNING, State.STOPPING)
STILL, NOT_A_POSE = np.zeros(6), np.full(6, np.nan)  # a row's reference velocity, acceleration and pose when not moving
log = structlog.get_logger("controller.tick")
UNANNOUNCED_COMPILE_S = 2.0  # loading the kernels from numba's cache takes tens of ms; longer means they compiled


class ControlCore:
    """Runs the supervisor and the control law for one tick at a time; knows nothing of clocks or transports.

    Segments: an approach move from the measured positions to the reference start (bumpless start),
    the main reference, then a move home (mid-stroke) and SAFE. request_stop() jumps to the move home.
    The SMC law looks one tick ahead (reference at k+1, position predicted by the estimated velocity)
    because its command takes effect one tick after the sample (docs/timing.md); P and PID do not, so
    identification runs stay exactly u_k = Kp (ref_k - pos_k).
    """

    def __init__(self, cfg: RigConfig, reference: Reference, law: str | None = None):
        self.cfg = cfg
        self.main = reference
        self.law = make_law(cfg, law)
        self.lookahead = 1 if self.law.name == "smc" else 0
        self.dt = cfg.period_s
        self.supervisor = Supervisor(cfg, [b.cylinders for b in cfg.boards.board])
        self.sample = self.supervisor.sample()
        self.estimator = VelocityEstimator(self.dt)
        self.calibration = Calibration(cfg.cylinders)
        self.home = np.full(6, 0.5 * cfg.cylinders.stroke_m)
        self.row = np.zeros(len(TICK_COLUMNS))
        self.s = np.zeros(6)  # _usual's sliding variable (the row keeps a copy)
        # SMC without friction feedforward (libm's tanh stays in Python): its usual tick is one compiled call (_usual)
        self.fused = isinstance(self.law, SlidingMode) and not self.law.friction_v
        self.segment: Reference | None = None
        self.segment_name = ""
        self.segment_start = 0
        self.last_u = np.zeros(6)
        self.error_sq = np.zeros(6)  # per cylinder
        self.error_max = np.zeros(6)
        self.error_n = 0
        self.main_started = False
        self.measured = False  # the estimator holds a measured position (not before the first full feedback)
        load_kernels(self)

    @property
    def state(self) -> State:
        return self.supervisor.state

    # -- segments --------------------------------------------------------
    def _enter(self, name: str, segment: Reference, tick: int) -> None:
        self.segment, self.segment_name, self.segment_start = _float_rows(segment), name, tick

    def _begin(self, tick: int) -> None:
        start = self.estimator.pos
        self.law.reset(start, self.estimator.vel)
        if np.max(np.abs(self.main.stroke[0] - start)) > 0.001:
            self._enter("approach", move_between(self.cfg, start, self.main.stroke[0]), tick)
        else:
            self._enter("main", self.main, tick)
            self.main_started = True
        self.supervisor.to(State.RUNNING, tick, "reference started")

    def request_stop(self, tick: int, cause: str = "stop requested") -> None:
        """SIGINT/SIGTERM or end of job: a smooth move home, then SAFE."""
        state = self.supervisor.state
        if state == State.RUNNING:
            self._enter("home", move_between(self.cfg, self.estimator.pos, self.home), tick)
            self.supervisor.to(State.STOPPING, tick, cause)
        elif state in (State.INIT, State.READY):
            self.supervisor.to(State.SAFE, tick, cause)

    def stop_now(self, tick: int, cause: str) -> bool:
        """Valves to zero at once, through the supervisor: a latched FAULT with this cause, no move home.

        The caller (the loop) closes the valves in the same tick with backend.stop_now(), as for any fault.
        """
        return self.supervisor.stop_now(tick, cause)

    def reset_fault(self, tick: int, fb: Feedback) -> bool:
        """Explicit recovery after the cause is gone: READY, restart bumpless from the measured positions."""
        if not self.supervisor.reset(tick, self.sample.take(fb)):
            return False
        self.estimator.reset(fb.position_m)
        self.measured = True
        self.main = move_between(self.cfg, fb.position_m, self.home)
        self.segment = None
        self.supervisor.state = State.READY
        return True

    def _advance_segment(self, tick: int) -> int:
        """Index into the current segment, moving to the next segment when one ends."""
        j = tick - self.segment_start
        while self.segment is not None and j >= self.segment.n_ticks:
            if self.segment_name == "approach":
                self._enter("main", self.main, self.segment_start + self.segment.n_ticks)
                self.main_started = True
            elif self.segment_name == "main":
                self.request_stop(self.segment_start + self.segment.n_ticks, "trajectory finished")
                if self.segment_name == "main":
                    break
            else:
                self.supervisor.to(State.SAFE, tick, "home reached")
                return -1
            j = tick - self.segment_start
        return j

    # -- one tick --------------------------------------------------------
    def step(self, tick: int, fb: Feedback) -> Command:
        sup = self.supervisor
        if self.fused and sup.state in ACTIVE and 0 <= tick - self.segment_start < self.segment.n_ticks:
            u = self._usual_tick(tick, self.sample.fill(fb))
        else:
            u = self._tick(tick, self.sample.take(fb))
        self.last_u = u
        return Command(valve_v=u, dio_out=ENABLED if sup.state in ACTIVE else DISABLED)

    def _tick(self, tick: int, sample) -> np.ndarray:
        """One tick step by step: estimate, supervise, segments, act, record; returns the command."""
        sup, estimator = self.supervisor, self.estimator
        if sup.state == State.INIT:
            if sup.startup_check(tick, sample):  # every board measured in this tick: the run starts from here
                estimator.reset(sample.pos)
                self.measured = True
                sup.to(State.READY, tick, "every board answered with fresh feedback")
        else:
            estimator.update(sample.pos, sample.fresh)
        sup.check(tick, sample, self.last_u)
        if sup.state == State.READY:
            self._begin(tick)
        j = self._advance_segment(tick) if sup.state in ACTIVE else -1
        if j >= 0 and sup.state in ACTIVE:
            return self._act(tick, j, sample)
        u = np.zeros(6)
        self._record(tick, sample, u, STILL, j)
        return u

    def _act(self, tick: int, j: int, sample) -> np.ndarray:
        """The clamped command for index j of the current segment, recorded in this tick's row."""
        seg, estimator = self.segment, self.estimator
        k = min(j + self.lookahead, seg.n_ticks - 1)
        if self.lookahead:
            pos = estimator.pos + (self.lookahead * self.dt) * estimator.vel
        else:  # P / PID act on the LVDT sample itself (u_k = Kp (ref_k - pos_k)); a missed board holds its estimate
            pos = np.where(sample.fresh, sample.pos, estimator.pos)
        u, s, _ = self.law.compute(pos, estimator.vel, seg.stroke[k], seg.vel[k], seg.acc[k])
        u = self.supervisor.clamp(u, estimator.pos, estimator.vel)
        if self.segment_name == "main":
            _track(sample.pos, seg.stroke[j], self.error_sq, self.error_max)
            self.error_n += 1
        self._record(tick, sample, u, s, j)
        return u

    def _usual_tick(self, tick: int, sample) -> np.ndarray:
        """_tick for the SMC law running inside a segment, in one compiled call (numpy's and numba's per-call overhead
        was most of the tick): estimate, checks, then, without a finding, act and record."""
        seg, estimator, law, sup = self.segment, self.estimator, self.law, self.supervisor
        j = tick - self.segment_start
        u, track = np.empty(6), self.segment_name == "main"
        found, index, soft, fast, violations, counted = _usual(
            sample.pos, sample.counts, sample.link, sample.dio, sample.status, sample.fresh, sup.board_of_cylinder,
            estimator.pos, estimator.vel, estimator.dt, estimator.alpha, estimator.gain,
            self.last_u, sup.history, safety.CODES, sup.limits, sup.clamp_limits,
            law.table, law.c, law.m1, law.m2, law.band, law.phi, law.direction, u, self.s,
            seg.stroke, seg.vel, seg.acc, seg.pose, j, min(j + self.lookahead, seg.n_ticks - 1), self.lookahead * self.dt,
            track, self.error_sq, self.error_max,
            self.row, ROW_AT, tick, self.dt, int(sup.state), int(sup.flags), SEGMENTS.get(self.segment_name, 0),
            self.calibration.dac_scale)
        if found:  # a FAULT: no command, the row of a tick at rest
            sup.found(tick, found, index, sample, self.last_u)
            u = np.zeros(6)
            self._record(tick, sample, u, STILL, -1)
            return u
        if soft or fast or violations:
            sup.clamped(soft, fast, violations)
            self.row[COL["fault_flags"]] = int(sup.flags)
        if not counted:  # a NaN command
            self.row[SPAN["dac"]] = self.calibration.volts_to_counts(u)
        self.error_n += track
        return u

    def _record(self, tick: int, sample, u, s, j: int) -> None:
        """This tick's run-log row (j: the index into the current segment, -1 when not moving)."""
        sup = self.supervisor
        if j >= 0 and self.segment is not None:
            seg = self.segment
            reference = (seg.stroke[j], seg.vel[j], seg.acc[j], seg.pose[j])
            segment = SEGMENTS.get(self.segment_name, 0)
        else:  # not moving: the reference column holds the estimate (in INIT, before one exists, the feedback as reported)
            reference = (self.estimator.pos if self.measured else sample.pos, STILL, STILL, NOT_A_POSE)
            segment = 0
        _fill_row(self.row, ROW_AT, tick, self.dt, int(sup.state), int(sup.flags), segment, *reference, sample.pos,
                  sample.counts, u, self.law.direction, s, sample.link, sample.dio, sample.status)
        self.calibration.volts_to_counts_into(u, self.row[SPAN["dac"]])

    def tracking_error_mm(self) -> dict:
        n = max(self.error_n, 1)
        return {"rms": (1000 * np.sqrt(self.error_sq / n)).round(4).tolist(), "max": (1000 * self.error_max).round(4).tolist()}


def _float_rows(ref: Reference) -> Reference:
    """The reference with C-ordered float arrays (the same one if it has them): the compiled law and row take its rows,
    built for that type of array once (another type would compile in the middle of a run)."""
    arrays = {f: np.ascontiguousarray(getattr(ref, f), dtype=float) for f in ("stroke", "vel", "acc", "pose")}
    if all(a is getattr(ref, f) for f, a in arrays.items()):
        return ref
    return dataclasses.replace(ref, **arrays)


@njit(cache=True)
def _track(measured, reference, error_sq, error_max):
    """The tracking-error sums of one tick of the main segment."""
    for i in range(measured.shape[0]):
        error = abs(measured[i] - reference[i])
        error_sq[i] += error * error
        if not error <= error_max[i]:  # as np.maximum: a NaN stays
            error_max[i] = error


@njit(cache=True)
def _fill_row(row, at, tick, dt, state, flags, segment, ref, ref_vel, ref_acc, pose, pos, adc, u, direction, s,
              link, dio, status):
    """The run-log row of one tick but its DAC counts (at: ROW_AT)."""
    row[at[0]], row[at[1]], row[at[2]], row[at[3]], row[at[4]] = tick * dt, tick, state, flags, segment
    for n, values in enumerate((ref, ref_vel, ref_acc, pose, pos, adc, u, direction, s)):
        for i in range(values.shape[0]):
            row[at[5 + n] + i] = values[i]
    for n, codes in enumerate((link, dio, status)):
        for i in range(codes.shape[0]):
            row[at[14 + n] + i] = codes[i]


def _sources_key(*modules) -> int:
    """A hash of the modules' sources, as a number numba takes for a constant."""
    return int.from_bytes(hashlib.sha256(b"".join(Path(m.__file__).read_bytes() for m in modules)).digest()[:7], "little")


# _usual calls the laws', the supervisor's and the calibration's kernels. numba's cache stamps tick.py alone and
# would keep their old machine code after a change there, so the kernel closes over a hash of their sources, which
# numba's cache key holds: one cached build per version of them (as sim_backend.jit.keyed does for the sim kernel).
CALLED = (laws, safety, calibration_module)


def _make_usual(called_key: int):
    @njit(cache=True)
    def usual(pos, counts, link, dio, status, fresh, board_of_cylinder, est_pos, est_vel, est_dt, alpha, gain,
              last_u, history, codes, limits, clamp_limits, table, c, m1, m2, band, phi, direction, u, s,
              stroke, vel, acc, pose, j, k, ahead, track, error_sq, error_max, row, at, tick, dt, state, flags, segment,
              dac_scale):
        """ControlCore._tick for the SMC law inside a segment: what the kernels of _tick, _act and _record do, in order.

        Returns problem()'s (finding, index) and, when there is none and it acted, clamp_commands()'s (soft, fast,
        violations) and whether the DAC counts were written (not at a NaN).
        """
        called_key  # noqa: B018 (numba's cache key, above)
        safety.fresh(link, board_of_cylinder, codes, fresh)
        laws.alpha_beta(est_pos, est_vel, pos, fresh, est_dt, alpha, gain)
        found, index = safety.problem(link, dio, status, counts, pos, fresh, last_u, history, codes, limits, False)
        if found != safety.NONE:
            return found, index, False, False, 0, True
        predicted = np.empty(est_pos.shape[0])
        for i in range(predicted.shape[0]):
            predicted[i] = est_pos[i] + ahead * est_vel[i]
        laws.smc_law(predicted, est_vel, stroke[k], vel[k], acc[k], table, c, m1, m2, band, phi, direction, u, s)
        limit, lo, hi, vel_limit = clamp_limits
        soft, fast, violations = safety.clamp_commands(u, est_pos, est_vel, limit, lo, hi, vel_limit)
        if track:
            _track(pos, stroke[j], error_sq, error_max)
        _fill_row(row, at, tick, dt, state, flags, segment, stroke[j], vel[j], acc[j], pose[j], pos, counts, u, direction,
                  s, link, dio, status)
        v_at_zero, v_per_count, dac_full_scale = dac_scale
        counted = calibration_module.counts_into(u, v_at_zero, v_per_count, dac_full_scale, row[at[17]: at[17] + u.shape[0]])
        return found, index, soft, fast, violations, counted
    return usual


_usual = _make_usual(_sources_key(*CALLED))
KERNELS = (_track, _fill_row, _usual)


def load_kernels(core: ControlCore) -> None:
    """Load the tick's compiled kernels now, before any clock starts (tens of ms from numba's cache, once per process).

    Without a cache (the first run, or after a kernel's module changed) numba compiles for some seconds: said before and after.
    """
    compiling = not all(_cached(k) for k in (*laws.KERNELS, *safety.KERNELS, *calibration_module.KERNELS, *KERNELS))
    if compiling:
        log.info("compiling the control kernels (first run only, cached afterwards) ...")
    start = time.perf_counter()
    laws.warm_up(core.law)
    safety.warm_up(core.supervisor)
    core.calibration.warm_up()
    _warm_up(core)
    seconds = time.perf_counter() - start
    if compiling:
        log.info(f"compiled in {seconds:.1f} s", seconds=round(seconds, 2))
    elif seconds > UNANNOUNCED_COMPILE_S:  # an index was there but did not match
        log.info(f"compiled the control kernels in {seconds:.1f} s (numba's cache did not match this code; cached now)",
                 seconds=round(seconds, 2))


def _warm_up(core: ControlCore) -> None:
    """This module's kernels on scratch copies of the core's arrays (the types of a tick's call)."""
    z, sample, row = np.zeros(6), core.sample, core.row.copy()
    _track(z, z, z.copy(), z.copy())
    _fill_row(row, ROW_AT, 0, 0.01, 0, 0, 0, z, z, z, z, sample.pos, sample.counts, z, z, z, sample.link, sample.dio,
              sample.status)
    if core.fused:
        rows, law, sup, est = np.zeros((1, 6)), core.law, core.supervisor, core.estimator
        _usual(sample.pos, sample.counts, sample.link, sample.dio, sample.status, sample.fresh, sup.board_of_cylinder,
               z.copy(), z.copy(), est.dt, est.alpha, est.gain, z, tuple(a.copy() for a in sup.history), safety.CODES,
               sup.limits, sup.clamp_limits, law.table, law.c, law.m1, law.m2, law.band, law.phi, z.copy(), z.copy(),
               z.copy(), rows, rows, rows, rows, 0, 0, 0.01, True, z.copy(), z.copy(), row, ROW_AT, 0, 0.01, 0, 0, 0,
               core.calibration.dac_scale)


def _cached(kernel) -> bool:
    """True when numba's cache index for a kernel exists and is not older than its source file.

    (_usual's build also depends on the modules it calls; a change there shows in their own kernels' indexes.)
    """
    try:
        index = Path(kernel._cache._cache_file._index_path)
        return index.stat().st_mtime >= Path(kernel.py_func.__code__.co_filename).stat().st_mtime
    except (AttributeError, OSError):
        return False
