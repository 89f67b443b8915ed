"""Cylinder control laws sharing one interface: sliding mode (Eqs. 22-24), P (Eq. 19) and a PID baseline.

All laws work on the six cylinders at once and allocate only small arrays per call.
compute(pos, vel, ref_pos, ref_vel, ref_acc) -> (u_V, s, direction) with direction +1 for the
expansion gain set and -1 for retraction. What runs every tick (the SMC law, the velocity estimator)
is compiled (numba, no fast-math): docs/timing.md, "What a tick costs".
"""
from __future__ import annotations

import numpy as np
from numba import njit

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
        self.phi = float(smc.boundary_layer_m_per_s)
        self.band = float(smc.direction_hysteresis_m_per_s)
        self.friction_v = smc.friction_comp_v
        self.friction_speed = smc.friction_comp_velocity_m_per_s
        self.direction = np.ones(N)
        self.table = self._gain_table()

    def reset(self, pos, vel) -> None:
        self.direction = np.ones(N)

    def _gain_table(self) -> np.ndarray:
        """(set, gain, part, cylinder): set 0/1 expansion/retraction, gain alpha/beta/gamma, part 0/1 the mean and
        half-difference of Eq. (24)'s two values."""
        table = np.empty((2, 3, 2, N))
        for a, d in enumerate(("expansion", "retraction")):
            for b, g in enumerate(("alpha", "beta", "gamma")):
                v = self.gains[d][g]
                table[a, b, 0], table[a, b, 1] = 0.5 * (v[0] + v[1]), 0.5 * (v[0] - v[1])
        return table

    def compute(self, pos, vel, ref_pos, ref_vel, ref_acc):
        """psi x with psi = value 1 if s x > 0 else value 2, written as mean x + half-difference |x| sign(s).

        With sign(s) this is exactly Eq. (24); with the boundary layer, sat(s / phi) replaces sign(s)
        in every switching term, so the whole law is continuous inside the layer. direction is the law's
        own array, updated in place.
        """
        u, s = np.empty(N), np.empty(N)
        smc_law(pos, vel, ref_pos, ref_vel, ref_acc, self.table, self.c, self.m1, self.m2, self.band, self.phi, self.direction, u, s)
        if self.friction_v:
            # Known seal friction (e.g. from `platformd diagnose`) as feedforward: psi_f alone leaves an error of
            # about F_c / (K Ksv |alpha_1|) wherever the platform moves.
            u = u + self.friction_v * portable.tanh(ref_vel / self.friction_speed)
        return u, s, self.direction


@njit(cache=True)
def smc_law(pos, vel, ref_pos, ref_vel, ref_acc, table, c, m1, m2, band, phi, direction, u, s):
    """SlidingMode.compute per cylinder: direction (in: the previous one) updated, u and s filled."""
    for i in range(u.shape[0]):
        rv = ref_vel[i]
        if rv > band:
            direction[i] = 1.0
        if rv < -band:
            direction[i] = -1.0
        g = table[0 if direction[i] > 0 else 1]
        e = pos[i] - ref_pos[i]
        s[i] = (vel[i] - rv) + c[i] * e
        if phi > 0:
            sw = s[i] / phi
            sw = -1.0 if -1.0 > sw else sw  # min(max(s / phi, -1.0), 1.0), NaN kept
            sw = 1.0 if 1.0 < sw else sw
        else:  # np.sign (NaN stays NaN)
            sw = 1.0 if s[i] > 0 else -1.0 if s[i] < 0 else 0.0 if s[i] == s[i] else s[i]
        u[i] = (_switched(g[0], i, e, sw) + (m1[i] + m2[i] * abs(e)) * sw
                + _switched(g[1], i, rv, sw) + _switched(g[2], i, ref_acc[i], sw))


@njit(cache=True)
def _switched(gain, i, x, switching):
    """One switching term of Eq. (24) for cylinder i: mean x + half-difference |x| switching."""
    return gain[0, i] * x + gain[1, i] * abs(x) * switching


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
        self.gain = beta / dt  # the velocity's correction per metre of residual
        self.pos = np.zeros(N)
        self.vel = np.zeros(N)

    def reset(self, pos) -> None:
        self.pos = np.array(pos, float)
        self.vel = np.zeros(N)

    def update(self, measured, valid) -> None:
        """One predict-correct step; a cylinder without a valid sample coasts on its prediction."""
        alpha_beta(self.pos, self.vel, measured, valid, self.dt, self.alpha, self.gain)


@njit(cache=True)
def alpha_beta(pos, vel, measured, valid, dt, alpha, gain):
    for i in range(pos.shape[0]):
        predicted = pos[i] + vel[i] * dt
        residual = measured[i] - predicted if valid[i] else 0.0
        pos[i] = predicted + alpha * residual
        vel[i] = vel[i] + gain * residual


KERNELS = (smc_law, _switched, alpha_beta)


def warm_up(law) -> None:
    """Load (or compile) the kernels a tick calls with the types it passes, on scratch arrays (law: the tick's law)."""
    z = np.zeros(N)
    alpha_beta(z.copy(), z.copy(), z, np.zeros(N, dtype=np.bool_), 0.01, 0.5, 15.0)
    if isinstance(law, SlidingMode):
        smc_law(z, z, z, z, z, law.table, law.c, law.m1, law.m2, 0.0, 0.0, z.copy(), z.copy(), z.copy())
