"""A tiny in-test Backend: six decoupled nominal cylinders (Table 3 values), with injectable faults."""
import numpy as np

from hal.backend import Backend, Command, DioIn, DioOut, Feedback, LinkError
from rig.calibration import Calibration

WN_E, ZETA_E, WN_R, ZETA_R, KP = 15.4, 0.7, 13.2, 0.8, 25.0
_REPLIED = (LinkError.OK, LinkError.FAULT)


class MockBackend(Backend):
    """Like the real boards' HAL, a board without a reply this tick (link MISS, CRC, STALE, DISCONNECTED)
    reports its last reply again, and before its first reply the placeholder of 0 counts (-0.015 m)."""

    def __init__(self, cfg, start_stroke=None, substeps=10):
        self.cfg = cfg
        self.cal = Calibration(cfg.cylinders)
        self.dt = cfg.period_s
        self.substeps = substeps
        self.x = np.full(6, 0.5 * cfg.cylinders.stroke_m) if start_stroke is None else np.array(start_stroke, float)
        self.v = np.zeros(6)
        self.u = np.zeros(6)
        self.tick = 0
        self.dio_in = np.full(3, int(DioIn.VALVE_POWER_OK), dtype=np.uint8)
        self.link = np.zeros(3, dtype=np.int64)
        self.frozen = None
        self.stopped_now = 0
        self.sent = []
        self.cylinder_board = np.repeat(np.arange(3), 2)  # the default board table: board b drives 2b+1, 2b+2
        self.held_adc = np.zeros(6, dtype=np.int64)
        self.held_dio = np.zeros(3, dtype=np.uint8)

    def open(self):
        return [{"board": b + 1} for b in range(3)]

    def close(self):
        self.u[:] = 0

    def stop_now(self):
        self.stopped_now += 1
        self.u[:] = 0

    def exchange(self, cmd: Command) -> Feedback:
        counts = self.cal.volts_to_counts(cmd.valve_v)
        enabled = np.repeat((cmd.dio_out & DioOut.VALVE_ENABLE) > 0, 2)
        self.u = np.where(enabled, self.cal.counts_to_volts(counts), 0.0)
        self.sent.append(self.u.copy())
        adc = self.cal.m_to_counts(self.x)
        if self.frozen is not None:
            adc = self.frozen
        replied = np.isin(self.link, _REPLIED)
        self.held_adc = np.where(replied[self.cylinder_board], adc, self.held_adc)
        self.held_dio = np.where(replied, self.dio_in, self.held_dio)
        fb = Feedback(self.cal.counts_to_m(self.held_adc), self.held_adc.copy(), counts, self.held_dio.copy(),
                      np.zeros(3, dtype=np.int64), np.full(3, self.tick), np.full(3, self.tick * 10_000), self.link.copy())
        self._advance()
        self.tick += 1
        return fb

    def _advance(self):
        h = self.dt / self.substeps
        for _ in range(self.substeps):
            expanding = np.where(self.v != 0, self.v > 0, self.u > 0)
            a = np.where(expanding, WN_E**2 / KP, WN_R**2 / KP)
            b = np.where(expanding, 2 * ZETA_E * WN_E, 2 * ZETA_R * WN_R)
            self.v += h * (a * self.u - b * self.v)
            self.x += h * self.v


class Inject(MockBackend):
    """MockBackend that calls hook(tick, self) before each exchange."""

    def __init__(self, cfg, hook=None, **kw):
        super().__init__(cfg, **kw)
        self.hook = hook

    def exchange(self, cmd):
        if self.hook:
            self.hook(self.tick, self)
        return super().exchange(cmd)
