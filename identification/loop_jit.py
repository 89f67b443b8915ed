"""Compiled (numba) twin of identification.loop_model.simulate_p_loop: same model, same results, ~100x faster.

Scalar loops per trajectory: the mode of each tick follows the sign of velocity (at rest, the sign
of the force), a zero crossing inside a tick is located in closed form and the tick finishes in
the other mode. Falls back to the vectorised numpy version when numba is not installed.
"""
from __future__ import annotations

import math

import numpy as np

try:
    from numba import njit

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - numba is a project dependency
    HAVE_NUMBA = False


def _mode_step(v0, force, b, tau):
    """(v1, distance) after tau under v' = force - b v from v0."""
    v_inf = force / b
    decay = math.exp(-b * tau)
    return v_inf + (v0 - v_inf) * decay, v_inf * tau + (v0 - v_inf) * (1.0 - decay) / b


def _tick(pos, vel, u, a_e, b_e, a_r, b_r, g_e, g_r, dt):
    """Advance one tick under the held command u; returns (pos, vel)."""
    f_e = a_e * u - g_e
    f_r = a_r * u - g_r
    if vel > 0.0 or (vel == 0.0 and f_e > 0.0):
        expanding = True
    elif vel < 0.0 or f_r < 0.0:
        expanding = False
    else:
        return pos, 0.0  # at rest and no force beats the bias
    force, b = (f_e, b_e) if expanding else (f_r, b_r)
    v1, dist = _mode_step(vel, force, b, dt)
    if vel != 0.0 and v1 * vel < 0.0:
        v_inf = force / b
        t_cross = math.log1p(-vel / v_inf) / b
        dist = v_inf * t_cross + vel / b
        force2, b2 = (f_r, b_r) if expanding else (f_e, b_e)
        if (force2 < 0.0) if expanding else (force2 > 0.0):
            v1, d2 = _mode_step(0.0, force2, b2, dt - t_cross)
            dist += d2
        else:
            v1 = 0.0
    return pos + dist, v1


def _simulate(ref, params, kp, dt, delay, y0, u_before):
    batch, n = ref.shape
    y = np.empty((batch, n))
    for i in range(batch):
        a_e = params[i, 0] ** 2 / kp
        b_e = 2.0 * params[i, 1] * params[i, 0]
        a_r = params[i, 2] ** 2 / kp
        b_r = 2.0 * params[i, 3] * params[i, 2]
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
            pos, vel = _tick(pos, vel, pending[k], a_e, b_e, a_r, b_r, g_e, g_r, dt[k])
    return y


if HAVE_NUMBA:
    _mode_step = njit(cache=True)(_mode_step)
    _tick = njit(cache=True)(_tick)
    _simulate = njit(cache=True)(_simulate)


def simulate_p_loop_fast(ref: np.ndarray, params: np.ndarray, kp: float, dt, delay_ticks: int,
                         y0: np.ndarray, u_before: np.ndarray | None = None) -> np.ndarray:
    """Same contract as identification.loop_model.simulate_p_loop."""
    params = np.ascontiguousarray(np.atleast_2d(params), dtype=float)
    batch = params.shape[0]
    ref = np.ascontiguousarray(np.broadcast_to(ref, (batch, np.shape(ref)[-1])), dtype=float)
    y0 = np.ascontiguousarray(np.asarray(y0, float).reshape(batch))
    d = int(delay_ticks)
    if u_before is None:
        u_before = np.repeat((kp * (ref[:, 0] - y0))[:, None], max(d, 1), axis=1)
    u_before = np.ascontiguousarray(np.asarray(u_before, float).reshape(batch, -1))
    if not HAVE_NUMBA:  # pragma: no cover
        from identification.loop_model import simulate_p_loop

        return simulate_p_loop(ref, params, kp, dt, d, y0, u_before[:, :d] if d else None)
    steps = np.ascontiguousarray(np.broadcast_to(np.asarray(dt, float), (ref.shape[1],)))
    return _simulate(ref, params, float(kp), steps, d, y0, u_before)
