"""Cylinder control laws sharing one interface: sliding mode (Eqs. 22-24), P (Eq. 19) and a PID baseline.

All laws are vectorised over the six cylinders and allocate only small arrays per call.
compute(pos, vel, ref_pos, ref_vel, ref_acc) -> (u_V, s, direction) with direction +1 for the
expansion gain set and -1 for retraction.
"""
from __future__ import annotations

import numpy as np

from rig import portable
from rig.config import RigConfig

N = 6


def direction_with_hysteresis(previous: np.ndarray, desired_velocity: np.ndarray, band: float) -> np.ndarray:
    """+1 expanding / -1 retracting from the sign of the desired velocity; inside +-band keep the previous.

    The desired (not measured) velocity is used because it is noise free and known ahead, so the
    gain set never chatters on LVDT noise; the band keeps it from toggling at reversals, where both
    gain sets are equally valid because the velocity terms vanish.
    """
    out = previous.copy()
    out[desired_velocity > band] = 1.0
    out[desired_velocity < -band] = -1.0
    return out


class SlidingMode:
    """Per-cylinder SMC of Eq. (24) with an expansion and a retraction gain set."""

    name = "smc"

    def __init__(self, cfg: RigConfig):
        smc = cfg.controller.smc
        cyl = smc.cylinder
        self.c = np.array([c.c_per_s for c in cyl])
        self.m1 = np.array([c.m1_v for c in cyl])
        self.m2 = np.array([c.m2_v_per_m for c in cyl])
        # gains[set][name] -> (6,) arrays; set 0 = expansion, 1 = retraction; index 0/1 = value 1/2 of Eq. (24)
        self.gains = {
            d: {g: np.array([[getattr(getattr(c, d), g)[i] for c in cyl] for i in (0, 1)]) for g in ("alpha", "beta", "gamma")}
            for d in ("expansion", "retraction")
        }
        self.phi = smc.boundary_layer_m_per_s
        self.band = smc.direction_hysteresis_m_per_s
        self.friction_v = smc.friction_comp_v
        self.friction_speed = smc.friction_comp_velocity_m_per_s
        self.direction = np.ones(N)

    def reset(self, pos, vel) -> None:
        self.direction = np.ones(N)

    def _switched(self, name: str, x: np.ndarray, switching: np.ndarray, expanding: np.ndarray) -> np.ndarray:
        """psi x with psi = value 1 if s x > 0 else value 2, written as mean x + half-difference |x| sign(s).

        With sign(s) this is exactly Eq. (24); with the boundary layer, sat(s / phi) replaces sign(s)
        in every switching term, so the whole law is continuous inside the layer.
        """
        exp, ret = self.gains["expansion"][name], self.gains["retraction"][name]
        first = np.where(expanding, exp[0], ret[0])
        second = np.where(expanding, exp[1], ret[1])
        return 0.5 * (first + second) * x + 0.5 * (first - second) * np.abs(x) * switching

    def compute(self, pos, vel, ref_pos, ref_vel, ref_acc):
        self.direction = direction_with_hysteresis(self.direction, ref_vel, self.band)
        expanding = self.direction > 0
        e = pos - ref_pos
        s = (vel - ref_vel) + self.c * e
        switching = np.clip(s / self.phi, -1.0, 1.0) if self.phi > 0 else np.sign(s)
        u = (self._switched("alpha", e, switching, expanding) + (self.m1 + self.m2 * np.abs(e)) * switching
             + self._switched("beta", ref_vel, switching, expanding) + self._switched("gamma", ref_acc, switching, expanding))
        if self.friction_v:
            # Known seal friction (e.g. from `platformd diagnose`) as feedforward: psi_f alone leaves an error of
            # about F_c / (K Ksv |alpha_1|) wherever the platform moves.
            u = u + self.friction_v * portable.tanh(ref_vel / self.friction_speed)
        return u, s, self.direction


class Proportional:
    """u = Kp (l_d - l), the identification loop of Eq. (19)."""

    name = "p"

    def __init__(self, cfg: RigConfig):
        self.kp = cfg.controller.kp_v_per_m
        self.band = cfg.controller.smc.direction_hysteresis_m_per_s
        self.direction = np.ones(N)

    def reset(self, pos, vel) -> None:
        self.direction = np.ones(N)

    def compute(self, pos, vel, ref_pos, ref_vel, ref_acc):
        self.direction = direction_with_hysteresis(self.direction, ref_vel, self.band)
        e = pos - ref_pos
        return -self.kp * e, np.zeros(N), self.direction


class Pid:
    """PID on the position error with optional desired-velocity feedforward (a baseline for SMC)."""

    name = "pid"

    def __init__(self, cfg: RigConfig):
        pid = cfg.controller.pid
        self.kp, self.ki, self.kd, self.ff = pid.kp_v_per_m, pid.ki_v_per_m_s, pid.kd_v_s_per_m, pid.feedforward_v_s_per_m
        self.dt = cfg.period_s
        self.band = cfg.controller.smc.direction_hysteresis_m_per_s
        self.integral = np.zeros(N)
        self.direction = np.ones(N)

    def reset(self, pos, vel) -> None:
        self.integral = np.zeros(N)
        self.direction = np.ones(N)

    def compute(self, pos, vel, ref_pos, ref_vel, ref_acc):
        self.direction = direction_with_hysteresis(self.direction, ref_vel, self.band)
        error = ref_pos - pos
        self.integral += error * self.dt
        u = self.kp * error + self.ki * self.integral + self.kd * (ref_vel - vel) + self.ff * ref_vel
        return u, np.zeros(N), self.direction


LAWS = {"smc": SlidingMode, "p": Proportional, "pid": Pid}


def make_law(cfg: RigConfig, name: str | None = None):
    return LAWS[name or cfg.controller.law](cfg)


class VelocityEstimator:
    """Alpha-beta tracker of cylinder position and velocity from quantised LVDT samples."""

    def __init__(self, dt: float, alpha: float = 0.5, beta: float = 0.15):
        self.dt, self.alpha, self.beta = dt, alpha, beta
        self.pos = np.zeros(N)
        self.vel = np.zeros(N)

    def reset(self, pos) -> None:
        self.pos = np.array(pos, float)
        self.vel = np.zeros(N)

    def update(self, measured, valid) -> None:
        predicted = self.pos + self.vel * self.dt
        residual = np.where(valid, measured - predicted, 0.0)
        self.pos = predicted + self.alpha * residual
        self.vel = self.vel + (self.beta / self.dt) * residual
