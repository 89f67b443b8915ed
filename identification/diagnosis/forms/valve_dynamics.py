"""valve_dynamics' candidate form: u_eff'' + 2 zeta wn u_eff' + wn^2 u_eff = wn^2 u, a second-order spool."""
from __future__ import annotations

import numpy as np
from scipy.linalg import expm
from scipy.signal import lfilter, lfilter_zi, ss2tf

from identification.diagnosis.forms.base import Form, command_law_columns


def spool(u: np.ndarray, wn: np.ndarray, zeta: np.ndarray, dt: float, segment_start: np.ndarray) -> np.ndarray:
    """Tick average of a second-order spool driven by a zero-order-held u (at rest on u[0] at each log start)."""
    out = np.empty_like(u)
    starts = np.flatnonzero(np.r_[True, segment_start[1:] != segment_start[:-1]])
    ends = np.r_[starts[1:], u.shape[1]]
    for c in range(u.shape[0]):
        system = np.zeros((4, 4))  # states: spool, spool rate, integral of spool; input column last
        system[0, 1], system[1, 0], system[1, 1], system[1, 3], system[2, 0] = 1.0, -wn[c] ** 2, -2 * zeta[c] * wn[c], wn[c] ** 2, 1.0
        step = expm(system * dt)
        b, a = ss2tf(step[:2, :2], step[:2, 3:4], step[2:3, :2] / dt, step[2:3, 3:4] / dt)
        b, a = b[0], a
        for lo, hi in zip(starts, ends):
            seg = u[c, lo:hi]
            out[c, lo:hi] = lfilter(b, a, seg, zi=lfilter_zi(b, a) * seg[0])[0]
    return out


class ValveDynamics(Form):
    def command(self, ws, params, u):
        return spool(u, params[:, 0], params[:, 1], ws.dt, ws.segment_start)

    def own_law_columns(self, series, params):
        """The leg's law for its own coupling rows (own_rows): the command the valve sees is the spool's
        (command_law_columns of the spool's output; see Delay.own_law_columns)."""
        u = series.u[None, :]
        return command_law_columns(series, spool(u, params[:1], params[1:2], series.dt, np.zeros(u.shape[1], int))[0])

    def lag_s(self, params):
        return 2 * params[:, 1] / params[:, 0]  # the phase lag 2 zeta / wn of the spool well below wn

    def with_lag(self, lag_s, zeta: float = 0.75):
        lag = np.maximum(np.asarray(lag_s, float), 1e-4)
        return np.c_[2 * zeta / lag, np.full(lag.shape, zeta)]


FORM = ValveDynamics()
