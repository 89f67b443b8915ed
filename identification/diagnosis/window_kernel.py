"""Compiled window simulation: model.simulate's loop for the nominal step and the forms written out here.

The same arithmetic as the numpy loop and the forms' own methods, in the same order and without fast-math, one
cylinder-window at a time: numpy's per-call overhead on (C, M) arrays was most of a diagnosis's time (about 20
array operations per substep, 2 substeps per tick, a few hundred simulations per fit). One difference: the rod's
exact step multiplies by a cylinder's 1/b where the numpy loop divides by b (the results agree to a few 1e-16 m;
the divisions were a quarter of a nominal simulation's time). A form whose loop points
are not written here runs in numpy (forms.base.Form.loop_form returns None). The nominal step (every form but
friction's and the oil lag's) has a kernel of its own, linear_windows, that runs a cylinder's windows side by side.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit


STEP_LINEAR, STEP_FRICTION, STEP_LAG = 0, 1, 2  # the substep: nominal, friction's implicit one, compressibility's lag
READ_ROD, READ_PLAY = 0, 1  # the reading: the rod itself, or a sensor dragged through backlash play


@dataclass
class LoopForm:
    """What a form puts inside the loop, as arrays the kernel reads (unused ones empty)."""

    step: int = STEP_LINEAR
    friction: np.ndarray = None  # (C, 4) coulomb, ratio, stribeck_v, creep_v
    lag_w0: np.ndarray = None  # (C, M) the oil's force state at the windows' starts
    lag_coef: np.ndarray = None  # (2, 15, C) exact-step coefficients, expansion and retraction
    read: int = READ_ROD
    shown0: np.ndarray = None  # (C, M) the sensor at the windows' starts
    half_play: np.ndarray = None  # (C,) half the play's width

    def arrays(self, n_cyl: int) -> tuple:
        empty2, empty3 = np.zeros((n_cyl, 0)), np.zeros((2, 15, 0))
        return (self.step, _or(self.friction, empty2), _or(self.lag_w0, empty2), _or(self.lag_coef, empty3),
                self.read, _or(self.shown0, empty2), _or(self.half_play, np.zeros(0)))


def _or(value, empty):
    return empty if value is None else np.ascontiguousarray(value, dtype=float)


@njit(cache=True)
def _friction_substep(x, v, drive, inv_b, decay, relax, ds, coulomb, ratio, stribeck_v, creep_v):
    """forms/friction.friction_step for one rod (relax = (1 - decay) / b, the numpy step's gain)."""
    free = v * decay + drive * relax
    reach = coulomb * (1.0 + (ratio - 1.0) * math.exp(-((v / stribeck_v) ** 2))) * relax
    if abs(free) > creep_v + reach:
        v_end = free - (1.0 if free > 0 else -1.0 if free < 0 else 0.0) * reach
    else:
        v_end = free * creep_v / max(creep_v + reach, 1e-30)
    _, x_end = _reciprocal_step(x, v, drive - (free - v_end) / relax, inv_b, decay, relax, ds)
    return x_end, v_end


@njit(cache=True)
def _reciprocal_step(x, v, drive, inv_b, decay, relax, ds):
    """rig.cylinder.segment's step with 1/b and (1 - decay)/b given: (velocity, position) after ds."""
    v_inf = drive * inv_b
    dv = v - v_inf
    return v_inf + dv * decay, x + (v_inf * ds + dv * relax)


@njit(cache=True)
def _drive(ue, a_e, a_r, bias, x, v, n0, n_slope, spool_rule, direction_speed, mid_stroke):
    """(expanding, drive) of one substep: the direction by the spool or by the motion, the command's gain of that
    direction (the other one's where the motion runs against the command), the bias, the null's offset and slope."""
    gain = (a_e if ue >= 0 else a_r) * ue
    if spool_rule:
        return ue >= 0, gain + bias + n0 + n_slope * (x - mid_stroke)
    gain_other = (a_r if ue >= 0 else a_e) * ue
    expanding = (v > 0) if abs(v) > direction_speed else (ue >= 0)
    return expanding, (gain if expanding == (ue >= 0) else gain_other) + bias + n0 + n_slope * (x - mid_stroke)


@njit(cache=True)
def windows(u_eff, u_parts, ae, ar, be, br, decay_e, decay_r, null0, null_slope, bias_c, pull, x0, v0,
            ds, substeps, spool_rule, direction_speed, mid_stroke, step_kind, friction, lag_w0, lag_coef, read_kind,
            shown0, half_play, out):
    """Fill out (C, M, H) with the reading at each tick's end; returns the final rod position, speed and reading.
    The steps of friction and of the oil lag (step_kind STEP_FRICTION, STEP_LAG); the nominal step runs in
    linear_windows (simulate_windows picks).

    u_parts: (S, C, M, H) commands per substep, or shape (0, ...) when the command is held over the tick.
    ae..decay_r, null0, null_slope, bias_c: (C,) per cylinder; pull (C, M, H).
    """
    n_cyl, n_win, horizon = u_eff.shape
    x_end, v_end, shown_end = np.empty((n_cyl, n_win)), np.empty((n_cyl, n_win)), np.empty((n_cyl, n_win))
    for c in range(n_cyl):
        inv_b_e, inv_b_r = 1.0 / be[c], 1.0 / br[c]
        relax_e, relax_r = (1.0 - decay_e[c]) * inv_b_e, (1.0 - decay_r[c]) * inv_b_r
        for m in range(n_win):
            x, v = x0[c, m], v0[c, m]
            w = lag_w0[c, m] if step_kind == STEP_LAG else 0.0
            shown = shown0[c, m] if read_kind == READ_PLAY else x
            for h in range(horizon):
                ue = u_eff[c, m, h]
                bias = bias_c[c] + pull[c, m, h]
                for part in range(substeps):
                    if u_parts.shape[0] != 0:
                        ue = u_parts[part, c, m, h]
                    expanding, drive = _drive(ue, ae[c], ar[c], bias, x, v, null0[c], null_slope[c], spool_rule,
                                              direction_speed, mid_stroke)
                    if step_kind == STEP_FRICTION:
                        inv_b, relax = (inv_b_e, relax_e) if expanding else (inv_b_r, relax_r)
                        decay = decay_e[c] if expanding else decay_r[c]
                        x, v = _friction_substep(x, v, drive, inv_b, decay, relax, ds, friction[c, 0], friction[c, 1],
                                                 friction[c, 2], friction[c, 3])
                    else:  # STEP_LAG
                        k = 0 if expanding else 1
                        phi = lag_coef[k, :, c]
                        direct = pull[c, m, h]
                        lagged = drive - direct
                        x, v, w = (phi[0] * x + phi[1] * v + phi[2] * w + phi[9] * lagged + phi[12] * direct,
                                   phi[3] * x + phi[4] * v + phi[5] * w + phi[10] * lagged + phi[13] * direct,
                                   phi[6] * x + phi[7] * v + phi[8] * w + phi[11] * lagged + phi[14] * direct)
                if read_kind == READ_PLAY:
                    shown = min(max(shown, x - half_play[c]), x + half_play[c])
                else:
                    shown = x
                out[c, m, h] = shown
            x_end[c, m], v_end[c, m], shown_end[c, m] = x, v, shown
    return x_end, v_end, shown_end


@njit(cache=True)
def linear_windows(u_eff, u_parts, ae, ar, be, br, decay_e, decay_r, null0, null_slope, bias_c, pull, x0, v0,
                   ds, substeps, spool_rule, direction_speed, mid_stroke, read_kind, shown0, half_play, out):
    """windows for the nominal step (no friction, no oil lag), the same arguments without those of the other steps.

    The windows of a cylinder run side by side, tick by tick: one window's ticks are a chain of dependent divisions,
    the windows of one tick are independent, so the CPU overlaps them (the same numbers as window by window; on bench
    case 4005's windows a nominal simulation took 22 % less time under the motion rule, 43 % under the spool rule)."""
    n_cyl, n_win, horizon = u_eff.shape
    x_end, v_end, shown_end = np.empty((n_cyl, n_win)), np.empty((n_cyl, n_win)), np.empty((n_cyl, n_win))
    has_parts, play = u_parts.shape[0] != 0, read_kind == READ_PLAY
    for c in range(n_cyl):
        xs, vs, shown = x_end[c], v_end[c], shown_end[c]
        a_e, a_r, d_e, d_r = ae[c], ar[c], decay_e[c], decay_r[c]
        inv_b_e, inv_b_r = 1.0 / be[c], 1.0 / br[c]
        relax_e, relax_r = (1.0 - d_e) * inv_b_e, (1.0 - d_r) * inv_b_r
        half = half_play[c] if play else 0.0
        for m in range(n_win):
            xs[m], vs[m] = x0[c, m], v0[c, m]
            shown[m] = shown0[c, m] if play else x0[c, m]
        for h in range(horizon):
            for m in range(n_win):
                x, v, ue = xs[m], vs[m], u_eff[c, m, h]
                bias = bias_c[c] + pull[c, m, h]
                for part in range(substeps):
                    if has_parts:
                        ue = u_parts[part, c, m, h]
                    expanding, drive = _drive(ue, a_e, a_r, bias, x, v, null0[c], null_slope[c], spool_rule,
                                              direction_speed, mid_stroke)
                    if expanding:  # two calls, not one on selected values: 0.66x the old step's time against 0.74x
                        v, x = _reciprocal_step(x, v, drive, inv_b_e, d_e, relax_e, ds)
                    else:
                        v, x = _reciprocal_step(x, v, drive, inv_b_r, d_r, relax_r, ds)
                xs[m], vs[m] = x, v
                shown[m] = min(max(shown[m], x - half), x + half) if play else x
                out[c, m, h] = shown[m]
    return x_end, v_end, shown_end


def simulate_windows(common: tuple, loop_arrays: tuple, out: np.ndarray) -> tuple:
    """The kernel for the form's step: linear_windows for the nominal one, windows for friction's and the oil lag's.
    common: the arguments both take, up to mid_stroke; loop_arrays: LoopForm.arrays."""
    step, _friction, _lag_w0, _lag_coef, read, shown0, half_play = loop_arrays
    if step == STEP_LINEAR:
        return linear_windows(*common, read, shown0, half_play, out)
    return windows(*common, *loop_arrays, out)


def per_cylinder(value, n_cyl: int) -> np.ndarray:
    """A (C, 1) column, a (C,) row or a scalar as a contiguous (C,) float array."""
    return np.ascontiguousarray(np.broadcast_to(np.asarray(value, float).reshape(-1), (n_cyl,)))


NO_PARTS = np.zeros((0, 1, 1, 1))  # u_parts when the command is held over each tick
