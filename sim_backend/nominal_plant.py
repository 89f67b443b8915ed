"""The paper's nominal plant (Eqs. 16/19): six decoupled rig.cylinder models behind the Plant interface.

`NominalPlant` has the Plant interface (set_dac_counts / advance / adc_counts / true_stroke_m / dio_in / t_s /
reset). Constructors: NominalPlant(wn_e, zeta_e, wn_r, zeta_r, kp_v_per_m, cfg), NominalPlant.from_config(cfg)
([sim.nominal], Table 3 by default), NominalPlant.from_identification(path_or_dict, cfg) (identification.json).
`simulate_nominal(wn_e, zeta_e, wn_r, zeta_r, kp, u_applied, dt, x0=0, v0=0, bias_m_per_s2=0)` -> positions (n,)
of one cylinder at t_k = k dt, where u_applied[k] is the valve input held over [t_k, t_k+1) (so x[0] = x0).
The model itself (exact per held input, direction switch inside a tick) is rig.cylinder's.
"""
from __future__ import annotations

import numpy as np

from rig import cylinder
from rig.calibration import Calibration
from rig.config import RigConfig
from rig.errors import UserError
from rig.ident_result import load_identification, result_kp, wn_zeta_by_cylinder
from sim_backend.convert import FastIO


class NominalModelError(UserError):
    """A nominal model could not be built (bad identification file, non-positive parameters)."""


def checked_coefficients(wn_e, zeta_e, wn_r, zeta_r, kp):
    """(a_e, b_e, a_r, b_r) of rig.cylinder.coefficients; raises NominalModelError unless every value is positive."""
    vals = [np.asarray(p, float) for p in (wn_e, zeta_e, wn_r, zeta_r)]
    if kp <= 0 or any(np.any(~np.isfinite(p)) or np.any(p <= 0) for p in vals):
        raise NominalModelError(f"nominal model: wn, zeta and Kp must be positive numbers (wn_e={wn_e}, zeta_e={zeta_e}, wn_r={wn_r}, zeta_r={zeta_r}, Kp={kp})")
    wn_e, zeta_e, wn_r, zeta_r = vals
    return (*cylinder.coefficients(wn_e, zeta_e, kp), *cylinder.coefficients(wn_r, zeta_r, kp))


def simulate_nominal(wn_e, zeta_e, wn_r, zeta_r, kp, u_applied, dt, x0=0.0, v0=0.0, bias_m_per_s2=0.0) -> np.ndarray:
    """Positions (n,) at t_k of one nominal cylinder driven by u_applied[k] held over [t_k, t_k+1)."""
    checked_coefficients(wn_e, zeta_e, wn_r, zeta_r, kp)
    load = -float(bias_m_per_s2)
    return cylinder.simulate_open_loop((wn_e, zeta_e, wn_r, zeta_r, load, load), kp, u_applied, dt, x0, v0)


class NominalPlant:
    """Six decoupled nominal cylinders with the Plant interface (no effects; the ADC still quantises)."""

    def __init__(self, wn_e, zeta_e, wn_r, zeta_r, kp_v_per_m: float, cfg: RigConfig | None = None,
                 seed: int | None = None, noise_std_m: float = 0.0):
        self.cfg = cfg if cfg is not None else RigConfig()
        self.kp = float(kp_v_per_m)
        self.params = {k: np.broadcast_to(np.asarray(v, float), (6,)).copy()
                       for k, v in dict(wn_e=wn_e, zeta_e=zeta_e, wn_r=wn_r, zeta_r=zeta_r).items()}
        self.a_e, self.b_e, self.a_r, self.b_r = checked_coefficients(*self.params.values(), self.kp)
        self.cal = Calibration(self.cfg.cylinders)
        self.io = FastIO(self.cal, self.cfg.cylinders.valve_limit_v)
        self.stroke_m = self.cfg.cylinders.stroke_m
        self.seed = self.cfg.sim.seed if seed is None else seed
        self.noise_std_m = noise_std_m
        self.board_cylinders = [tuple(c - 1 for c in b.cylinders) for b in self.cfg.boards.board]
        self.estop = False
        self.reset()

    @classmethod
    def from_config(cls, cfg: RigConfig, seed: int | None = None) -> "NominalPlant":
        nom = cfg.sim.nominal
        return cls(nom.expansion_wn_rad_s, nom.expansion_zeta, nom.retraction_wn_rad_s, nom.retraction_zeta,
                   cfg.controller.kp_v_per_m, cfg, seed)

    @classmethod
    def from_identification(cls, source, cfg: RigConfig, seed: int | None = None) -> "NominalPlant":
        """From identification.json (a path or the parsed dict); cylinders it does not list keep [sim.nominal]."""
        source, where = load_identification(source, NominalModelError)
        nom = cfg.sim.nominal
        columns = [list(nom.expansion_wn_rad_s), list(nom.expansion_zeta), list(nom.retraction_wn_rad_s), list(nom.retraction_zeta)]
        for number, values in wn_zeta_by_cylinder(source, where, NominalModelError).items():
            for column, value in zip(columns, values):
                column[number - 1] = value
        kp = result_kp(source, cfg.controller.kp_v_per_m, where, NominalModelError)
        return cls(*columns, kp, cfg, seed)

    def reset(self, stroke_m=None) -> None:
        self.x = np.full(6, 0.5 * self.stroke_m) if stroke_m is None else np.asarray(stroke_m, float).reshape(6).copy()
        self.v = np.zeros(6)
        self.u = np.zeros(6)
        self.t = 0.0
        self.rng = np.random.default_rng(self.seed)
        self._sample_t = None

    @property
    def t_s(self) -> float:
        return self.t

    def set_dac_counts(self, counts) -> None:
        self.io.volts(counts, self.u)

    def set_valve_volts(self, volts) -> None:
        limit = self.cfg.cylinders.valve_limit_v
        self.u[:] = np.clip(np.asarray(volts, float).reshape(6), -limit, limit)

    def advance(self, seconds: float) -> None:
        cylinder.advance_bounded(self.x, self.v, self.u, self.a_e, self.b_e, self.a_r, self.b_r, float(seconds), 0.0, self.stroke_m)
        self.t += seconds

    def true_stroke_m(self) -> np.ndarray:
        return self.x.copy()

    def warm_up(self) -> None:
        """Load the compiled kernel now, leaving the state unchanged."""
        cylinder.advance_bounded(self.x, self.v, self.u, self.a_e, self.b_e, self.a_r, self.b_r, 0.0, 0.0, self.stroke_m)
        self.io.warm_up()

    def adc_counts(self) -> np.ndarray:
        if self._sample_t != self.t:
            reading = self.x + self.rng.normal(0.0, self.noise_std_m, 6) if self.noise_std_m > 0 else self.x
            self._sample = self.io.counts(reading)
            self._sample_t = self.t
        return self._sample

    def dio_in(self) -> np.ndarray:
        from sim_backend.plant import board_inputs

        return board_inputs((self.x <= 0.0) | (self.x >= self.stroke_m), self.board_cylinders, self.estop)
