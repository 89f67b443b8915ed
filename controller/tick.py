"""ControlCore: one deterministic tick (supervise -> reference -> law -> clamp -> record) shared by live, offline and replay runs."""
from __future__ import annotations

import numpy as np

from controller.laws import VelocityEstimator, make_law
from controller.safety import State, Supervisor
from controller.trajectory import Reference, move_between
from hal.backend import Command, DioOut, Feedback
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
        self.estimator = VelocityEstimator(self.dt)
        self.calibration = Calibration(cfg.cylinders)
        self.home = np.full(6, 0.5 * cfg.cylinders.stroke_m)
        self.row = np.zeros(len(TICK_COLUMNS))
        self.segment: Reference | None = None
        self.segment_name = ""
        self.segment_start = 0
        self.last_u = np.zeros(6)
        self.error_sq = [0.0] * 6  # per cylinder, plain floats (read element by element every tick)
        self.error_max = [0.0] * 6
        self.error_n = 0
        self.main_started = False
        self.measured = False  # the estimator holds a measured position (not before the first full feedback)

    @property
    def state(self) -> State:
        return self.supervisor.state

    # -- segments --------------------------------------------------------
    def _enter(self, name: str, segment: Reference, tick: int) -> None:
        self.segment, self.segment_name, self.segment_start = segment, name, tick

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
        if not self.supervisor.reset(tick, fb):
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
        links = fb.link.tolist()
        fresh = [links[b] == 0 for b in sup.board_index]
        if sup.state == State.INIT:
            if sup.startup_check(tick, fb):  # every board measured in this tick: the run starts from here
                self.estimator.reset(fb.position_m)
                self.measured = True
                sup.to(State.READY, tick, "every board answered with fresh feedback")
        else:
            self.estimator.update(fb.position_m, fresh)
        sup.check(tick, fb, self.last_u)
        if sup.state == State.READY:
            self._begin(tick)
        u = np.zeros(6)
        s = np.zeros(6)
        j = -1
        if sup.state in (State.RUNNING, State.STOPPING):
            j = self._advance_segment(tick)
        if j >= 0 and sup.state in (State.RUNNING, State.STOPPING):
            seg = self.segment
            k = min(j + self.lookahead, seg.n_ticks - 1)
            if self.lookahead:
                ahead = self.lookahead * self.dt
                pos = np.array([p + ahead * v for p, v in zip(self.estimator.pos.tolist(), self.estimator.vel.tolist())])
            else:  # P / PID act on the LVDT sample itself (u_k = Kp (ref_k - pos_k)); a missed board holds its estimate
                pos = np.where(fresh, fb.position_m, self.estimator.pos)
            u, s, _ = self.law.compute(pos, self.estimator.vel, seg.stroke[k], seg.vel[k], seg.acc[k])
            u = sup.clamp(u, self.estimator.pos, self.estimator.vel)
            if self.segment_name == "main":
                self._track(fb.position_m.tolist(), seg.stroke[j].tolist())
        self.last_u = u
        self._record(tick, fb, u, s, j)
        active = sup.state in (State.RUNNING, State.STOPPING)
        return Command(valve_v=u, dio_out=ENABLED if active else DISABLED)

    def _track(self, measured: list, reference: list) -> None:
        for i, (m, r) in enumerate(zip(measured, reference)):
            error = abs(m - r)
            self.error_sq[i] += error * error
            if not error <= self.error_max[i]:  # as np.maximum: a NaN stays
                self.error_max[i] = error
        self.error_n += 1

    def _record(self, tick: int, fb: Feedback, u, s, j: int) -> None:
        row = self.row
        row[COL["t"]] = tick * self.dt
        row[COL["tick"]] = tick
        row[COL["state"]] = int(self.supervisor.state)
        row[COL["fault_flags"]] = int(self.supervisor.flags)
        if j >= 0 and self.segment is not None:
            seg = self.segment
            row[SPAN["ref"]] = seg.stroke[j]
            row[SPAN["ref_vel"]] = seg.vel[j]
            row[SPAN["ref_acc"]] = seg.acc[j]
            row[POSE] = seg.pose[j]
        else:  # not moving: the reference column holds the estimate (in INIT, before one exists, the feedback as reported)
            row[SPAN["ref"]] = self.estimator.pos if self.measured else fb.position_m
            row[SPAN["ref_vel"]] = 0.0
            row[SPAN["ref_acc"]] = 0.0
            row[POSE] = np.nan
        row[SPAN["pos"]] = fb.position_m
        row[SPAN["adc"]] = fb.adc_counts
        row[SPAN["u"]] = u
        row[SPAN["dac"]] = self.calibration.volts_to_counts(u)
        row[SPAN["dir"]] = self.law.direction
        row[SPAN["s"]] = s
        row[LINK] = fb.link
        row[DIO] = fb.dio_in
        row[STATUS] = fb.status
        row[COLUMN_INDEX["segment"]] = SEGMENTS.get(self.segment_name, 0) if j >= 0 else 0

    def tracking_error_mm(self) -> dict:
        n = max(self.error_n, 1)
        return {"rms": (1000 * np.sqrt(np.array(self.error_sq) / n)).round(4).tolist(),
                "max": (1000 * np.array(self.error_max)).round(4).tolist()}
