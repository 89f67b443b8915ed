"""Exact sampled model of a cylinder under the identification P loop: l'' = a_d u - b_d l' - g_d, d by sign of l'.

Per tick the command is held (ZOH) and is u_{k-d} = Kp (ref_{k-d} - y_{k-d}) (docs/timing.md, d =
command_delay_ticks). Within a tick the velocity obeys a first-order ODE, so the state update is
closed-form, and a direction switch (velocity crossing zero, at most one per tick for a held
command) is located exactly and the rest of the tick continues in the other mode. a_d = wn_d^2/Kp
and b_d = 2 zeta_d wn_d are the plant's Eq. (19) parameters per direction (d = expansion when the
rod moves out, retraction when it moves in); g_d is a constant acceleration bias per direction, the constant
part of Eq. (16)'s Psi_d / M_TL (a load, and Coulomb friction, which opposes the motion: g_e > g_r; at rest the
rod stays put while a_e u <= g_e and a_r u >= g_r).
Simulations are batched: every array argument has a leading batch axis B (cylinders x parameter sets).
"""
from __future__ import annotations

import numpy as np


def plant_coefficients(wn: np.ndarray, zeta: np.ndarray, kp: float) -> tuple[np.ndarray, np.ndarray]:
    """(a, b) of l'' = a u - b l' from closed-loop (wn, zeta) under P gain kp (Eq. 19-20)."""
    wn = np.asarray(wn, float)
    return wn**2 / kp, 2.0 * np.asarray(zeta, float) * wn


def _settle(v_inf, v0, b, tau):
    """Velocity and travelled distance after tau in one mode from v0 towards v_inf (rate b)."""
    decay = np.exp(-b * tau)
    v1 = v_inf + (v0 - v_inf) * decay
    dist = v_inf * tau + (v0 - v_inf) * (1.0 - decay) / b
    return v1, dist


def simulate_p_loop(ref: np.ndarray, params: np.ndarray, kp: float, dt, delay_ticks: int,
                    y0: np.ndarray, u_before: np.ndarray | None = None) -> np.ndarray:
    """Sampled positions y (B, n) of the P loop driven by ref (B, n) or (n,).

    params (B, 6): wn_e, zeta_e, wn_r, zeta_r, g_e, g_r. y0 (B,): position at tick 0 (velocity 0).
    u_before (B, d): the commands applied over ticks 0..d-1 (computed before the record); default
    Kp (ref_0 - y0). dt: the tick (s), or per-row steps (n,) when the loop skipped ticks (the
    command of a row is then held until the row after next, whatever the time between them).
    """
    params = np.atleast_2d(np.asarray(params, float))
    batch = params.shape[0]
    ref = np.broadcast_to(ref, (batch, ref.shape[-1])) if ref.ndim == 1 else ref
    n = ref.shape[1]
    steps = np.broadcast_to(np.asarray(dt, float), (n,))
    dt = float(steps[0])
    ex, re = Mode(params[:, 0], params[:, 1], params[:, 4], kp, dt), Mode(params[:, 2], params[:, 3], params[:, 5], kp, dt)
    y = np.empty((n, batch))
    refs = np.ascontiguousarray(ref.T)
    pos = np.array(y0, float).reshape(batch).copy()
    vel = np.zeros(batch)
    d = int(delay_ticks)
    if u_before is not None and d:
        pending = [np.array(u_before[:, j], float) for j in range(d)]
    else:
        pending = [kp * (refs[0] - pos) for _ in range(d)]
    both = np.stack([ex.table, re.table])  # (2, 4, B): gain, bias, decay, lag per mode
    kref = kp * refs
    for k in range(n):
        if steps[k] != dt:  # a skipped tick: this row lasts longer
            dt = float(steps[k])
            ex, re = Mode(params[:, 0], params[:, 1], params[:, 4], kp, dt), Mode(params[:, 2], params[:, 3], params[:, 5], kp, dt)
            both = np.stack([ex.table, re.table])
        y[k] = pos
        pending.append(kref[k] - kp * pos)
        u = pending.pop(0)
        out = vel > 0
        at_rest = not vel.all()
        if at_rest:  # at rest: the direction follows the force
            out = out | ((vel == 0) & (ex.a * u > ex.g_a))
        gain, bias, decay, lag = np.where(out, both[0], both[1])
        v_inf = gain * u - bias
        dv = vel - v_inf
        v1 = v_inf + dv * decay
        dist = v_inf * dt + dv * lag
        if (v1 * vel < 0).any():
            v1, dist = _switch_inside_tick(v1 * vel < 0, out, vel, v_inf, ex, re, u, v1, dist, dt)
        if at_rest:
            stalled = (vel == 0) & ~out & (re.a * u >= re.g_a)
            v1 = np.where(stalled, 0.0, v1)
            dist = np.where(stalled, 0.0, dist)
        pos = pos + dist
        vel = v1
    return y.T


class Mode:
    """Per-direction constants of l'' = a u - b l' - g over one tick of length dt."""

    def __init__(self, wn, zeta, g, kp, dt):
        self.a, self.b = plant_coefficients(wn, zeta, kp)
        self.g_a = g  # a u > g: the force pushes in this mode's direction
        self.gain = self.a / self.b  # steady velocity per volt
        self.bias = g / self.b
        self.decay = np.exp(-self.b * dt)
        self.lag = (1.0 - self.decay) / self.b
        self.table = np.stack([self.gain, self.bias, self.decay, self.lag])


def _switch_inside_tick(mask, out, vel, v_inf, ex, re, u, v1, dist, dt):
    """Replace (v1, dist) where mask: run to the zero crossing, then the rest of the tick in the other mode."""
    idx = np.flatnonzero(mask)
    o = out[idx]
    v0, vi = vel[idx], v_inf[idx]
    b1 = np.where(o, ex.b[idx], re.b[idx])
    t_cross = np.log1p(-v0 / vi) / b1
    d_cross = vi * t_cross + v0 / b1
    b2 = np.where(o, re.b[idx], ex.b[idx])
    v_inf2 = np.where(o, re.gain[idx] * u[idx] - re.bias[idx], ex.gain[idx] * u[idx] - ex.bias[idx])
    moves_on = np.where(o, v_inf2 < 0, v_inf2 > 0)
    v_inf2 = np.where(moves_on, v_inf2, 0.0)
    v2, d2 = _settle(v_inf2, 0.0, b2, dt - t_cross)
    v1 = v1.copy()
    dist = dist.copy()
    v1[idx] = v2
    dist[idx] = d_cross + d2
    return v1, dist
