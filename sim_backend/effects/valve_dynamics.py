"""valve_dynamics: second-order spool, x'' = wv^2 (u - x) - 2 zeta_v wv x' (x, u in volt equivalents)."""
from __future__ import annotations

from sim_backend.jit import njit
from sim_backend.params import ROW, Y_SPOOL, Y_SPOOL_RATE

VD_ON, VD_WN, VD_Z = ROW["VD_ON"], ROW["VD_WN"], ROW["VD_Z"]


@njit
def spool_acceleration(x: float, x_dot: float, u: float, wn: float, zeta: float) -> float:
    return wn * wn * (u - x) - 2.0 * zeta * wn * x_dot


@njit
def spool_position(y, u, cp, i):
    """The spool of cylinder i: its state with valve dynamics, else the valve input itself."""
    return y[Y_SPOOL + i] if cp[VD_ON, i] > 0.0 else u[i]


@njit
def spool_rates(y, u, cp, i, dy):
    """Write the spool's rates of cylinder i into dy (0 without valve dynamics) and return its position."""
    if cp[VD_ON, i] > 0.0:
        dy[Y_SPOOL + i] = y[Y_SPOOL_RATE + i]
        dy[Y_SPOOL_RATE + i] = spool_acceleration(y[Y_SPOOL + i], y[Y_SPOOL_RATE + i], u[i], cp[VD_WN, i], cp[VD_Z, i])
        return y[Y_SPOOL + i]
    dy[Y_SPOOL + i] = 0.0
    dy[Y_SPOOL_RATE + i] = 0.0
    return u[i]
