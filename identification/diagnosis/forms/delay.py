"""delay's candidate form: u_eff(t) = u(t - T) for the zero-order-held command, fractional ticks by interpolation."""
from __future__ import annotations

import numpy as np

from identification.diagnosis.forms.base import Form, command_law_columns


def delayed(u: np.ndarray, delay_ticks: np.ndarray, segment_start: np.ndarray) -> np.ndarray:
    """Tick average of u(t - T) for a zero-order-held u: interpolation between the two ticks it spans."""
    whole = np.floor(delay_ticks).astype(int)[:, None]
    frac = (delay_ticks - np.floor(delay_ticks))[:, None]
    k = np.arange(u.shape[1])[None, :]
    i0 = np.maximum(k - whole, segment_start[None, :])
    i1 = np.maximum(k - whole - 1, segment_start[None, :])
    return (1 - frac) * np.take_along_axis(u, i0, 1) + frac * np.take_along_axis(u, i1, 1)


def delayed_average(u: np.ndarray, delay_ticks: np.ndarray, lo: float, hi: float, segment_start: np.ndarray) -> np.ndarray:
    """Average of the delayed staircase u(t - T) over [k + lo, k + hi) of every tick k (fractions of a tick)."""
    k = np.arange(u.shape[1])[None, :]
    integral = np.concatenate([np.zeros((u.shape[0], 1)), np.cumsum(u, axis=1)], axis=1)

    def at(t):
        j = np.clip(np.floor(t).astype(int), segment_start[None, :], u.shape[1] - 1)
        return np.take_along_axis(integral, j, 1) + np.take_along_axis(u, j, 1) * (t - j)

    shift = delay_ticks[:, None]
    return (at(k + hi - shift) - at(k + lo - shift)) / (hi - lo)


class Delay(Form):
    def command(self, ws, params, u):
        return delayed(u, params[:, 0] / ws.dt, ws.segment_start)

    def substep_commands(self, ws, params, substeps):
        """The delayed staircase steps inside a tick: its average over each substep."""
        return [delayed_average(ws.u_applied, params[:, 0] / ws.dt, s / substeps, (s + 1) / substeps,
                                ws.segment_start)[:, ws.index] for s in range(substeps)]

    def own_law_columns(self, series, params):
        """The leg's law for its own coupling rows (own_rows): the command the valve sees is the delayed one. The
        estimate's four lagged command columns hold a delay about as well as a spool, so in its rows the two tied
        (command_law_columns of the delayed command)."""
        u = series.u[None, :]
        return command_law_columns(series, delayed(u, params[:1] / series.dt, np.zeros(u.shape[1], int))[0])

    def lag_s(self, params):
        return params[:, 0]

    def with_lag(self, lag_s):
        return np.asarray(lag_s, float)[:, None]


FORM = Delay()
