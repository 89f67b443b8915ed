"""SimBackend: the Backend interface in-process over the simulated plant (transport "sim"), per docs/timing.md.

exchange(cmd) at tick k: the boards sample their sensors (t_k), apply cmd's DAC counts (held until the
next exchange), and the plant then advances one control period to t_{k+1}. Faults from [[sim.faults]]
(or the `faults` option) are injected at their times: e-stop press, LVDT wire break, frozen LVDT.
"""
from __future__ import annotations

import numpy as np
import structlog

from hal.backend import N_BOARDS, Backend, BoardStatus, Command, DioIn, DioOut, Feedback, LinkError
from rig.calibration import Calibration
from rig.config import RigConfig
from sim_backend.faults import FaultSchedule

log = structlog.get_logger("sim_backend")

FIRMWARE = "sim-1.0"


class SimBackend(Backend):
    """In-process boards + plant. Options: plant= (any object with the Plant interface), seed=, faults=."""

    def __init__(self, cfg: RigConfig, plant=None, seed: int | None = None, faults=None, nominal: bool = False, **_ignored):
        self.cfg = cfg
        self.cal = Calibration(cfg.cylinders)
        if plant is None:
            if nominal:
                from sim_backend.nominal_plant import NominalPlant

                plant = NominalPlant.from_config(cfg, seed=seed)
            else:
                from sim_backend.plant import Plant

                plant = Plant(cfg, seed=seed)
        self.plant = plant
        self.period_s = cfg.period_s
        self.boards = [tuple(c - 1 for c in b.cylinders) for b in cfg.boards.board]
        self.board_ids = [b.id for b in cfg.boards.board]
        self.faults = FaultSchedule(cfg.sim.faults if faults is None else faults)
        self.seq = 0
        self.opened = False
        self.status = np.zeros(N_BOARDS, dtype=np.uint8)
        self.stats = {"frames_sent": 0, "frames_received": 0, "crc_errors": 0, "misses": 0, "late_replies": 0}

    def open(self) -> list[dict]:
        self.opened = True
        if hasattr(self.plant, "warm_up"):
            self.plant.warm_up()
        log.info("sim_backend.open", plant=type(self.plant).__name__, seed=getattr(self.plant, "seed", None),
                 effects=self.cfg.sim.effects.enabled(), faults=len(self.faults.entries))
        return [{"board": bid, "firmware": FIRMWARE, "cylinders": [c + 1 for c in cyl], "transport": "sim"}
                for bid, cyl in zip(self.board_ids, self.boards)]

    def exchange(self, cmd: Command) -> Feedback:
        t = self.plant.t_s
        self.faults.update(t, self)
        adc = self.faults.sensor_counts(np.asarray(self.plant.adc_counts(), dtype=np.int64).copy(), self)
        dio_in = np.asarray(self.plant.dio_in(), dtype=np.uint8).copy()
        if self.faults.estop_pressed:
            dio_in |= np.uint8(DioIn.ESTOP)
            self.status |= np.uint8(BoardStatus.ESTOP_LATCHED)
        rail = (adc <= 0) | (adc >= self.cal.adc_full_scale)
        status = self.status.copy()
        for b, cyl in enumerate(self.boards):
            if any(rail[c] for c in cyl):
                status[b] |= BoardStatus.ADC_RAIL
        dac = self._dac_counts(cmd, status)
        self.plant.set_dac_counts(dac)
        self.seq = (self.seq + 1) & 0xFFFF
        self.stats["frames_sent"] += N_BOARDS
        self.stats["frames_received"] += N_BOARDS
        link = np.where(status & (BoardStatus.ESTOP_LATCHED | BoardStatus.FAULT_LATCHED | BoardStatus.WATCHDOG_TRIPPED),
                        LinkError.FAULT, LinkError.OK).astype(np.int64)
        feedback = Feedback(
            position_m=self.cal.counts_to_m(adc),
            adc_counts=adc,
            dac_counts=dac,
            dio_in=dio_in,
            status=status,
            seq_echo=np.full(N_BOARDS, self.seq, dtype=np.int64),
            board_time_us=np.full(N_BOARDS, int(round(t * 1e6)), dtype=np.int64),
            link=link,
        )
        self.plant.advance(self.period_s)
        return feedback

    def _dac_counts(self, cmd: Command, status: np.ndarray) -> np.ndarray:
        """Counts per cylinder as the boards output them: 0 V without VALVE_ENABLE or with a latched fault."""
        volts = np.clip(np.asarray(cmd.valve_v, float).reshape(6), -self.cfg.cylinders.valve_limit_v, self.cfg.cylinders.valve_limit_v)
        dio_out = np.asarray(cmd.dio_out, dtype=np.uint8).reshape(N_BOARDS)
        for b, cyl in enumerate(self.boards):
            latched = status[b] & (BoardStatus.ESTOP_LATCHED | BoardStatus.FAULT_LATCHED | BoardStatus.WATCHDOG_TRIPPED)
            if not dio_out[b] & DioOut.VALVE_ENABLE or latched:
                volts[list(cyl)] = 0.0
        return self.cal.volts_to_counts(volts)

    def stop_now(self) -> None:
        self.plant.set_dac_counts(np.full(6, self.cal.zero_volt_counts, dtype=np.int64))

    def close(self) -> None:
        if self.opened:
            self.stop_now()
            log.info("sim_backend.close", t_s=round(self.plant.t_s, 3))
        self.opened = False

    def clear_faults(self) -> None:
        if not self.faults.estop_pressed:
            self.status[:] = 0

    def link_stats(self) -> dict:
        return {bid: dict(self.stats, rtt_us_p50=0.0, rtt_us_p99=0.0) for bid in self.board_ids}
