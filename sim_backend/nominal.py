"""The paper's nominal model (Eqs. 16/19): six decoupled second-order cylinders, one parameter set per direction.

Per cylinder:  l'' = a_d u - b_d l' (+ c),  a_d = wn_d^2 / Kp,  b_d = 2 zeta_d wn_d,
so the delay-free P loop u = Kp (ref - l) of Eq. (19) has exactly (wn_d, zeta_d). The direction d is the
sign of l' (expansion when l' > 0); at rest the sign of u decides. Each held input is integrated exactly
(closed-form exponential solution, split at a velocity zero crossing), so the step size does not matter.

Two ways in:
- `NominalPlant`: the Plant interface (set_dac_counts / advance / adc_counts / true_stroke_m / dio_in / t_s /
  reset). Constructors: NominalPlant(wn_e, zeta_e, wn_r, zeta_r, kp_v_per_m, cfg), NominalPlant.from_config(cfg)
  ([sim.nominal], Table 3 by default), NominalPlant.from_identification(path_or_dict, cfg) (identification.json).
- Fast vectorised helpers for one cylinder (numba):
  `simulate_nominal(wn_e, zeta_e, wn_r, zeta_r, kp, u_applied, dt, x0=0, v0=0, bias_m_per_s2=0)` -> positions
  (n,) at t_k = k dt, where u_applied[k] is the valve input held over [t_k, t_k+1) (so x[0] = x0);
  `simulate_p_loop(wn_e, zeta_e, wn_r, zeta_r, kp, ref, dt, delay_ticks=1, x0=None, u0=0, bias_m_per_s2=0)`
  -> (positions, commands) of the sampled P loop of docs/timing.md: u_k = Kp (ref_k - x_k) acts over
  [t_{k+d}, t_{k+d+1}); u0 is held before the first command arrives.
"""
from __future__ import annotations

import math

import numpy as np

from rig.calibration import Calibration
from rig.config import RigConfig
from rig.errors import UserError
from rig.ident_result import load_identification
from sim_backend.convert import FastIO
from sim_backend.jit import njit


class NominalModelError(UserError):
    """A nominal model could not be built (bad identification file, non-positive parameters)."""


@njit
def _segment(x, v, acc, b, tau):
    """Exact solution of x'' = acc - b x' over tau (b > 0)."""
    decay = math.exp(-b * tau)
    v_inf = acc / b
    return x + v_inf * tau + (v - v_inf) * (1.0 - decay) / b, v_inf + (v - v_inf) * decay


@njit
def step_exact(x, v, u, a_e, b_e, a_r, b_r, bias, tau, lo, hi):
    """Advance one cylinder over tau with u held; direction by sign of v, by sign of u at rest."""
    remaining = tau
    for _ in range(4):
        if remaining <= 0.0:
            break
        if v > 0.0:
            d = 1
        elif v < 0.0:
            d = -1
        else:
            drive = u if u != 0.0 else bias
            if drive == 0.0:
                break
            d = 1 if drive > 0.0 else -1
            if ((a_e if d > 0 else a_r) * u + bias > 0.0) != (d > 0):
                d = -d  # a bias stronger than u moves it the other way
                if ((a_e if d > 0 else a_r) * u + bias > 0.0) != (d > 0):
                    break
        a, b = (a_e, b_e) if d > 0 else (a_r, b_r)
        acc = a * u + bias
        v_inf = acc / b
        crossing = remaining + 1.0
        if v != 0.0 and v_inf != 0.0 and (v > 0.0) != (v_inf > 0.0):
            crossing = math.log((v - v_inf) / (-v_inf)) / b
        if crossing < remaining:
            x, _ = _segment(x, v, acc, b, crossing)
            v = 0.0
            remaining -= crossing
        else:
            x, v = _segment(x, v, acc, b, remaining)
            remaining = 0.0
    if x < lo:
        x, v = lo, max(v, 0.0)
    elif x > hi:
        x, v = hi, min(v, 0.0)
    return x, v


@njit
def _advance_all(x, v, u, a_e, b_e, a_r, b_r, tau, lo, hi):
    for i in range(x.shape[0]):
        x[i], v[i] = step_exact(x[i], v[i], u[i], a_e[i], b_e[i], a_r[i], b_r[i], 0.0, tau, lo, hi)


@njit
def _simulate(a_e, b_e, a_r, b_r, u_applied, dt, x0, v0, bias):
    n = u_applied.shape[0]
    out = np.empty(n)
    x, v = x0, v0
    for k in range(n):
        out[k] = x
        x, v = step_exact(x, v, u_applied[k], a_e, b_e, a_r, b_r, bias, dt, -np.inf, np.inf)
    return out


@njit
def _p_loop(a_e, b_e, a_r, b_r, kp, ref, dt, delay, x0, u0, bias):
    n = ref.shape[0]
    pos = np.empty(n)
    cmd = np.empty(n)
    x, v = x0, 0.0
    for k in range(n):
        pos[k] = x
        cmd[k] = kp * (ref[k] - x)
        u = cmd[k - delay] if k >= delay else u0
        x, v = step_exact(x, v, u, a_e, b_e, a_r, b_r, bias, dt, -np.inf, np.inf)
    return pos, cmd


def _coefficients(wn_e, zeta_e, wn_r, zeta_r, kp):
    vals = [np.asarray(p, float) for p in (wn_e, zeta_e, wn_r, zeta_r)]
    if kp <= 0 or any(np.any(~np.isfinite(p)) or np.any(p <= 0) for p in vals):
        raise NominalModelError(f"nominal model: wn, zeta and Kp must be positive numbers (wn_e={wn_e}, zeta_e={zeta_e}, wn_r={wn_r}, zeta_r={zeta_r}, Kp={kp})")
    wn_e, zeta_e, wn_r, zeta_r = vals
    return wn_e**2 / kp, 2 * zeta_e * wn_e, wn_r**2 / kp, 2 * zeta_r * wn_r


def simulate_nominal(wn_e, zeta_e, wn_r, zeta_r, kp, u_applied, dt, x0=0.0, v0=0.0, bias_m_per_s2=0.0) -> np.ndarray:
    """Positions (n,) at t_k of one nominal cylinder driven by u_applied[k] held over [t_k, t_k+1)."""
    a_e, b_e, a_r, b_r = _coefficients(wn_e, zeta_e, wn_r, zeta_r, kp)
    u = np.ascontiguousarray(u_applied, dtype=float).reshape(-1)
    return _simulate(float(a_e), float(b_e), float(a_r), float(b_r), u, float(dt), float(x0), float(v0), float(bias_m_per_s2))


def simulate_p_loop(wn_e, zeta_e, wn_r, zeta_r, kp, ref, dt, delay_ticks=1, x0=None, u0=0.0, bias_m_per_s2=0.0):
    """(positions, commands), each (n,), of one nominal cylinder in the sampled P loop of docs/timing.md."""
    a_e, b_e, a_r, b_r = _coefficients(wn_e, zeta_e, wn_r, zeta_r, kp)
    ref = np.ascontiguousarray(ref, dtype=float).reshape(-1)
    start = float(ref[0]) if x0 is None else float(x0)
    return _p_loop(float(a_e), float(b_e), float(a_r), float(b_r), float(kp), ref, float(dt), int(delay_ticks), start, float(u0), float(bias_m_per_s2))


class NominalPlant:
    """Six decoupled nominal cylinders with the Plant interface (no effects; the ADC still quantises)."""

    def __init__(self, wn_e, zeta_e, wn_r, zeta_r, kp_v_per_m: float, cfg: RigConfig | None = None,
                 seed: int | None = None, noise_std_m: float = 0.0):
        self.cfg = cfg if cfg is not None else RigConfig()
        self.kp = float(kp_v_per_m)
        self.params = {k: np.broadcast_to(np.asarray(v, float), (6,)).copy()
                       for k, v in dict(wn_e=wn_e, zeta_e=zeta_e, wn_r=wn_r, zeta_r=zeta_r).items()}
        self.a_e, self.b_e, self.a_r, self.b_r = _coefficients(*self.params.values(), self.kp)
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
        values = {"expansion": [list(nom.expansion_wn_rad_s), list(nom.expansion_zeta)],
                  "retraction": [list(nom.retraction_wn_rad_s), list(nom.retraction_zeta)]}
        for index, entry in enumerate(source["cylinders"]):
            number = entry.get("cylinder", index + 1) if isinstance(entry, dict) else None
            if not isinstance(number, int) or not 1 <= number <= 6:
                raise NominalModelError(f"{where}: cylinders[{index}].cylinder must be 1-6, got {number!r}")
            for direction in ("expansion", "retraction"):
                est = entry.get(direction)
                for j, key in enumerate(("wn", "zeta")):
                    value = est.get(key) if isinstance(est, dict) else None
                    if not isinstance(value, (int, float)) or not value > 0:
                        raise NominalModelError(f"{where}: cylinders[{index}].{direction}.{key}: expected a positive number, got {value!r}")
                    values[direction][j][number - 1] = float(value)
        kp = source.get("kp_v_per_m", cfg.controller.kp_v_per_m)
        if not isinstance(kp, (int, float)) or not kp > 0:
            raise NominalModelError(f"{where}: kp_v_per_m: expected a positive number, got {kp!r}")
        return cls(*values["expansion"], *values["retraction"], float(kp), cfg, seed)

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
        _advance_all(self.x, self.v, self.u, self.a_e, self.b_e, self.a_r, self.b_r, float(seconds), 0.0, self.stroke_m)
        self.t += seconds

    def true_stroke_m(self) -> np.ndarray:
        return self.x.copy()

    def warm_up(self) -> None:
        """Load the compiled kernel now, leaving the state unchanged."""
        _advance_all(self.x, self.v, self.u, self.a_e, self.b_e, self.a_r, self.b_r, 0.0, 0.0, self.stroke_m)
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
