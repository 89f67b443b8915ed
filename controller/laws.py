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
        # what compute() reads per cylinder, as plain floats
        self.blended = self._blended_gains()
        self.c_list, self.m1_list, self.m2_list = self.c.tolist(), self.m1.tolist(), self.m2.tolist()

    def reset(self, pos, vel) -> None:
        self.direction = np.ones(N)

    def _blended_gains(self) -> dict:
        """Per gain set and name: (mean, half-difference) of Eq. (24)'s two values, per cylinder, as lists."""
        out = {}
        for d, gains in self.gains.items():
            out[d] = {g: ((0.5 * (v[0] + v[1])).tolist(), (0.5 * (v[0] - v[1])).tolist()) for g, v in gains.items()}
        return out

    def compute(self, pos, vel, ref_pos, ref_vel, ref_acc):
        """psi x with psi = value 1 if s x > 0 else value 2, written as mean x + half-difference |x| sign(s).

        With sign(s) this is exactly Eq. (24); with the boundary layer, sat(s / phi) replaces sign(s)
        in every switching term, so the whole law is continuous inside the layer. Written per cylinder in
        plain Python floats (the same IEEE operations in the same order as the vectorised form, so logs
        replay bit for bit): on six values numpy's per-call overhead was most of the law's cost.
        """
        blended, c, m1, m2 = self.blended, self.c_list, self.m1_list, self.m2_list
        band, phi = self.band, self.phi
        previous, rv_all = self.direction.tolist(), ref_vel.tolist()
        pos, vel, ref_pos, ref_acc = pos.tolist(), vel.tolist(), ref_pos.tolist(), ref_acc.tolist()
        u, s, direction = [0.0] * N, [0.0] * N, previous
        for i in range(N):
            rv = rv_all[i]
            if rv > band:
                direction[i] = 1.0
            if rv < -band:
                direction[i] = -1.0
            gains = blended["expansion" if direction[i] > 0 else "retraction"]
            e = pos[i] - ref_pos[i]
            s[i] = (vel[i] - rv) + c[i] * e
            sw = min(max(s[i] / phi, -1.0), 1.0) if phi > 0 else _sign(s[i])
            u[i] = (_switched(gains["alpha"], i, e, sw) + (m1[i] + m2[i] * abs(e)) * sw
                    + _switched(gains["beta"], i, rv, sw) + _switched(gains["gamma"], i, ref_acc[i], sw))
        self.direction = np.array(direction)
        u = np.array(u)
        if self.friction_v:
            # Known seal friction (e.g. from `platformd diagnose`) as feedforward: psi_f alone leaves an error of
            # about F_c / (K Ksv |alpha_1|) wherever the platform moves.
            u = u + self.friction_v * portable.tanh(ref_vel / self.friction_speed)
        return u, np.array(s), self.direction


def _switched(gain: tuple, i: int, x: float, switching: float) -> float:
    """One switching term of Eq. (24) for cylinder i: mean x + half-difference |x| switching."""
    mean, half = gain
    return mean[i] * x + half[i] * abs(x) * switching


def _sign(x: float) -> float:
    """np.sign for one float (NaN stays NaN)."""
    return 1.0 if x > 0 else -1.0 if x < 0 else 0.0 if x == x else x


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
        """One predict-correct step; a cylinder without a valid sample coasts on its prediction."""
        dt, alpha, gain = self.dt, self.alpha, self.beta / self.dt
        pos, vel = self.pos.tolist(), self.vel.tolist()
        for i, (ok, m) in enumerate(zip(np.asarray(valid).tolist(), np.asarray(measured).tolist())):
            predicted = pos[i] + vel[i] * dt
            residual = m - predicted if ok else 0.0
            pos[i] = predicted + alpha * residual
            vel[i] = vel[i] + gain * residual
        self.pos, self.vel = np.array(pos), np.array(vel)
