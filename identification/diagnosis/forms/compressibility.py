"""compressibility's candidate form: tau w' + w = a u - s b l', l'' = w - (1 - s) b l' (the oil lags the valve force)."""
from __future__ import annotations

import numpy as np
from scipy.linalg import expm
from scipy.signal import lfilter

from identification.diagnosis.forms.base import Form
from identification.diagnosis.window_kernel import STEP_LAG, LoopForm


def lag_coefficients(b: np.ndarray, share: np.ndarray, tau: np.ndarray, ds: float) -> list[np.ndarray]:
    """Exact step of x' = v, v' = w - (1 - s) b v + p, tau w' = drive - s b v - w (p: the platform's pull).

    15 coefficients, (C, 1) each: 9 of the state transition, 3 of the drive, 3 of p.
    """
    out = np.empty((15, len(b)))
    for c, (bc, sc, tc) in enumerate(zip(b, share, tau)):
        system = np.zeros((5, 5))
        system[0, 1], system[1, 1], system[1, 2], system[1, 4] = 1.0, -(1 - sc) * bc, 1.0, 1.0
        system[2, 1], system[2, 2], system[2, 3] = -sc * bc / tc, -1.0 / tc, 1.0 / tc
        step = expm(system * ds)
        out[:9, c], out[9:12, c], out[12:, c] = step[:3, :3].ravel(), step[:3, 3], step[:3, 4]
    return [row[:, None] for row in out]


def held_lag(x: np.ndarray, tau: float, dt: float) -> np.ndarray:
    """Tick means of a first-order lag (time constant tau) of a tick-held input x, at rest on x[0] at the start."""
    decay = np.exp(-dt / tau)
    carried = (tau / dt) * (1.0 - decay)  # the tick mean's share of the state at the tick's start
    state = lfilter([0.0, 1.0 - decay], [1.0, -decay], x, zi=[x[0]])[0]  # state[k]: at the start of tick k
    return (1.0 - carried) * x + carried * state


class Compressibility(Form):
    def start(self, run, x, v):
        """The oil's force state w read off the measured acceleration: l'' = w - (1 - s) b l' + pull."""
        ws, tau, share = run.ws, run.params[:, 0], run.params[:, 1]
        be, br = run.b_expansion, run.b_retraction
        w = ws.a0 - run.pull[:, :, 0] + (1 - share[:, None]) * np.where(ws.v0 >= 0, be, br) * ws.v0
        coef_e, coef_r = (lag_coefficients(b[:, 0], share, tau, run.ds) for b in (be, br))
        return x, v, {"w": w, "expansion": coef_e, "retraction": coef_r}

    def step(self, run, state, x, v, drive, b, expanding, h):
        """The oil lags the valve's force; the platform's pull acts at once."""
        phi = [np.where(expanding, ce, cr) for ce, cr in zip(state["expansion"], state["retraction"])]
        direct = run.pull[:, :, h]
        lagged = drive - direct
        w = state["w"]
        x, v, state["w"] = (phi[0] * x + phi[1] * v + phi[2] * w + phi[9] * lagged + phi[12] * direct,
                            phi[3] * x + phi[4] * v + phi[5] * w + phi[10] * lagged + phi[13] * direct,
                            phi[6] * x + phi[7] * v + phi[8] * w + phi[11] * lagged + phi[14] * direct)
        return x, v

    def loop_form(self, run, state):
        coef = np.array([[row[:, 0] for row in state[side]] for side in ("expansion", "retraction")])  # (2, 15, C)
        return LoopForm(step=STEP_LAG, lag_w0=state["w"], lag_coef=coef)

    def own_law_columns(self, series, params):
        """lag(u+), lag(u-), -(s lag(l'+) + (1 - s) l'+), the same retracting, 1: the oil lags the valve's force and the
        share s of the damping (own_rows: the coupling estimate's own law has no velocity past)."""
        tau, share = float(params[0]), float(params[1])
        up = series.expanding
        lagged = [held_lag(x, tau, series.dt) for x in (series.u * up, series.u * ~up)]
        damping = [-(share * held_lag(x, tau, series.dt) + (1.0 - share) * x)
                   for x in (series.velocity * up, series.velocity * ~up)]
        return lagged + damping + [np.ones_like(series.u)]

    def lag_s(self, params):
        return params[:, 0]

    def with_lag(self, lag_s, share: float = 1.0):  # the oil lags the orifice damping too (a chamber's physics)
        lag = np.asarray(lag_s, float)
        return np.c_[lag, np.full(lag.shape, share)]


FORM = Compressibility()
