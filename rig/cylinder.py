"""The one cylinder model of Park & Lee (Eqs. 16/19/21, Table 3): coefficients, the exact ZOH segment, one tick, the P loop.

Per cylinder and motion direction d (expansion while l' > 0, retraction while l' < 0):

    l'' = a_d u - b_d l' - g_d,   a_d = wn_d^2 / Kp,   b_d = 2 zeta_d wn_d          (Eq. 16 in Eq. 19's terms)

so the delay-free P loop u = Kp (ref - l) has exactly (wn_d, zeta_d); g_d is a constant acceleration
bias per direction (load and Coulomb friction, the constant part of Psi_d / M_TL). At rest the
direction follows the force: it expands while a_e u > g_e, retracts while a_r u < g_r, else stays.
Each held input (zero-order hold) is integrated in closed form; a velocity zero crossing inside a
tick is located exactly and the rest of the tick runs in the other direction's parameters.

Parameter rows are (wn_e, zeta_e, wn_r, zeta_r, g_e, g_r). The sampled P loop of docs/timing.md is
`simulate_p_loop` (compiled, batched over rows); the plant's own stepping is `advance_bounded`.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

DIRECTIONS = ("expansion", "retraction")
PARAMS = ("wn_e", "zeta_e", "wn_r", "zeta_r", "g_e", "g_r")
N_PARAMS = len(PARAMS)

# Table 3 of the paper (Kp = 25 V/m), per cylinder: expansion, retraction; each (wn rad/s, zeta, M_TL kg, C_TL kg/s)
TABLE3_KP_V_PER_M = 25.0
TABLE3 = (
    ((15.4, 0.7, 92.6, 1997.2), (13.2, 0.8, 90.4, 1909.9)),
    ((15.2, 0.7, 95.1, 2032.5), (13.0, 0.8, 93.2, 1939.3)),
    ((15.2, 0.7, 95.1, 2032.5), (13.2, 0.8, 90.4, 1909.9)),
    ((15.4, 0.7, 92.6, 1997.2), (13.4, 0.8, 87.8, 1881.4)),
    ((15.6, 0.7, 90.2, 1971.6), (13.4, 0.8, 87.8, 1881.4)),
    ((15.2, 0.7, 95.1, 2032.5), (13.0, 0.8, 93.2, 1939.3)),
)


def table3_wn_zeta() -> list[dict]:
    """Table 3 (wn, zeta) per cylinder: [{'expansion': {'wn', 'zeta'}, 'retraction': {...}}] * 6."""
    return [{d: {"wn": row[0], "zeta": row[1]} for d, row in zip(DIRECTIONS, cylinder)} for cylinder in TABLE3]


def table3_column(direction: str, field: int) -> tuple[float, ...]:
    """One Table 3 column over the six cylinders (field 0 wn, 1 zeta, 2 M_TL, 3 C_TL)."""
    return tuple(cylinder[DIRECTIONS.index(direction)][field] for cylinder in TABLE3)


def coefficients(wn, zeta, kp):
    """(a, b) of l'' = a u - b l' from the closed-loop (wn, zeta) under P gain kp (Eq. 19); scalars or arrays."""
    return wn**2 / kp, 2.0 * zeta * wn


def closed_loop(a, b, kp):
    """(wn, zeta) of the delay-free P loop from (a, b): the inverse of `coefficients`."""
    wn = np.sqrt(a * kp)
    return wn, b / (2.0 * wn)


def coefficients_from_mass(mass_kg, damping_kg_s, k_ksv_n_per_v):
    """(a, b) of Eq. (16) from the equivalent mass and damping: a = K Ksv / M_TL, b = C_TL / M_TL."""
    return k_ksv_n_per_v / mass_kg, damping_kg_s / mass_kg


def eq21(wn, zeta, kp, k_ksv_n_per_v):
    """Eq. (21): M_TL = Kp K Ksv / wn^2 (kg), C_TL = 2 zeta sqrt(Kp K Ksv M_TL) (kg/s)."""
    stiffness = kp * k_ksv_n_per_v
    mass = stiffness / wn**2
    return mass, 2.0 * zeta * np.sqrt(stiffness * mass)


def eq21_inverse(mass_kg, damping_kg_s, kp, k_ksv_n_per_v):
    """(wn, zeta) from M_TL and C_TL: the inverse of `eq21`."""
    stiffness = kp * k_ksv_n_per_v
    return np.sqrt(stiffness / mass_kg), damping_kg_s / (2.0 * np.sqrt(stiffness * mass_kg))


def segment(v, force, b, decay, tau):
    """(velocity, distance) after tau under l'' = force - b l' from velocity v; decay = exp(-b tau). Scalars or arrays."""
    v_inf = force / b
    dv = v - v_inf
    return v_inf + dv * decay, v_inf * tau + dv * (1.0 - decay) / b


_segment = njit(cache=True)(segment)
_coefficients = njit(cache=True)(coefficients)


@njit(cache=True)
def tick(pos, vel, u, a_e, b_e, a_r, b_r, g_e, g_r, dt):
    """(pos, vel) after dt under the held command u, the direction by the sign of vel (at rest, of the force)."""
    f_e = a_e * u - g_e
    f_r = a_r * u - g_r
    if vel > 0.0 or (vel == 0.0 and f_e > 0.0):
        expanding = True
    elif vel < 0.0 or f_r < 0.0:
        expanding = False
    else:
        return pos, 0.0  # at rest and no force beats the bias
    force, b = (f_e, b_e) if expanding else (f_r, b_r)
    v1, dist = _segment(vel, force, b, math.exp(-b * dt), dt)
    if vel != 0.0 and v1 * vel < 0.0:
        v_inf = force / b
        t_cross = math.log1p(-vel / v_inf) / b
        dist = v_inf * t_cross + vel / b  # the segment up to the stop, in closed form
        force2, b2 = (f_r, b_r) if expanding else (f_e, b_e)
        if (force2 < 0.0) if expanding else (force2 > 0.0):
            v1, d2 = _segment(0.0, force2, b2, math.exp(-b2 * (dt - t_cross)), dt - t_cross)
            dist += d2
        else:
            v1 = 0.0
    return pos + dist, v1


@njit(cache=True)
def _p_loop(ref, params, kp, dt, delay, y0, u_before):
    batch, n = ref.shape
    y = np.empty((batch, n))
    for i in range(batch):
        a_e, b_e = _coefficients(params[i, 0], params[i, 1], kp)
        a_r, b_r = _coefficients(params[i, 2], params[i, 3], kp)
        g_e = params[i, 4]
        g_r = params[i, 5]
        pending = np.empty(n + delay)
        for j in range(delay):
            pending[j] = u_before[i, j]
        pos = y0[i]
        vel = 0.0
        for k in range(n):
            y[i, k] = pos
            pending[k + delay] = kp * (ref[i, k] - pos)
            pos, vel = tick(pos, vel, pending[k], a_e, b_e, a_r, b_r, g_e, g_r, dt[k])
    return y


def simulate_p_loop(ref: np.ndarray, params: np.ndarray, kp: float, dt, delay_ticks: int,
                    y0: np.ndarray, u_before: np.ndarray | None = None) -> np.ndarray:
    """Sampled positions y (B, n) of the P loop of docs/timing.md driven by ref (B, n) or (n,).

    params (B, 6) rows of PARAMS; y0 (B,) position at tick 0 (velocity 0). Tick k samples y_k and
    computes u_k = Kp (ref_k - y_k), which is held over tick k + delay_ticks; u_before (B, d) are the
    commands applied over ticks 0..d-1 (default Kp (ref_0 - y0)). dt: the tick (s), or per-row
    steps (n,) when the loop skipped ticks (a row's command then holds until the row after next).
    """
    params = np.ascontiguousarray(np.atleast_2d(params), dtype=float)
    batch = params.shape[0]
    ref = np.ascontiguousarray(np.broadcast_to(ref, (batch, np.shape(ref)[-1])), dtype=float)
    y0 = np.ascontiguousarray(np.asarray(y0, float).reshape(batch))
    d = int(delay_ticks)
    if u_before is None:
        u_before = np.repeat((kp * (ref[:, 0] - y0))[:, None], max(d, 1), axis=1)
    u_before = np.ascontiguousarray(np.asarray(u_before, float).reshape(batch, -1))
    steps = np.ascontiguousarray(np.broadcast_to(np.asarray(dt, float), (ref.shape[1],)))
    return _p_loop(ref, params, float(kp), steps, d, y0, u_before)


@njit(cache=True)
def _open_loop(u_applied, a_e, b_e, a_r, b_r, g_e, g_r, dt, x0, v0):
    out = np.empty(u_applied.shape[0])
    x, v = x0, v0
    for k in range(u_applied.shape[0]):
        out[k] = x
        x, v = tick(x, v, u_applied[k], a_e, b_e, a_r, b_r, g_e, g_r, dt)
    return out


def simulate_open_loop(params, kp: float, u_applied: np.ndarray, dt: float, x0: float = 0.0, v0: float = 0.0) -> np.ndarray:
    """Positions (n,) at t_k of one cylinder (a PARAMS row) driven by u_applied[k] held over [t_k, t_k+1)."""
    wn_e, zeta_e, wn_r, zeta_r, g_e, g_r = (float(p) for p in params)
    a_e, b_e = coefficients(wn_e, zeta_e, kp)
    a_r, b_r = coefficients(wn_r, zeta_r, kp)
    u = np.ascontiguousarray(u_applied, dtype=float).reshape(-1)
    return _open_loop(u, a_e, b_e, a_r, b_r, g_e, g_r, float(dt), float(x0), float(v0))


@njit(cache=True)
def advance_bounded(x, v, u, a_e, b_e, a_r, b_r, tau, lo, hi):
    """Advance every cylinder (arrays, in place) over tau with u held and no bias; the stroke ends stop the rod."""
    if tau <= 0.0:
        return
    for i in range(x.shape[0]):
        pos, vel = tick(x[i], v[i], u[i], a_e[i], b_e[i], a_r[i], b_r[i], 0.0, 0.0, tau)
        if pos < lo:
            pos, vel = lo, max(vel, 0.0)
        elif pos > hi:
            pos, vel = hi, min(vel, 0.0)
        x[i], v[i] = pos, vel
