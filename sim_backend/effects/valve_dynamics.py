"""valve_dynamics: second-order spool, x'' = wv^2 (u - x) - 2 zeta_v wv x' (x, u in volt equivalents)."""
from __future__ import annotations

from sim_backend.jit import njit
from sim_backend.params import ROW, Y_SPOOL

VD_ON, VD_WN, VD_Z = ROW["VD_ON"], ROW["VD_WN"], ROW["VD_Z"]


@njit
def spool_acceleration(x: float, x_dot: float, u: float, wn: float, zeta: float) -> float:
    return wn * wn * (u - x) - 2.0 * zeta * wn * x_dot


def fastest_mode(cp, i) -> float:
    """The spool's natural frequency of cylinder i, rad/s, which the integration step must resolve (0 when off)."""
    return cp[VD_WN, i] if cp[VD_ON, i] > 0.0 else 0.0


@njit
def spool_rates(x, x_dot, u, cp, i):
    """(spool the flow sees, x', x'') of cylinder i from its spool state: the valve input itself and no rates when off."""
    if cp[VD_ON, i] > 0.0:
        return x, x_dot, spool_acceleration(x, x_dot, u, cp[VD_WN, i], cp[VD_Z, i])
    return u, 0.0, 0.0


@njit
def spool_position(y, u, cp, i):
    """The spool of cylinder i: its state with valve dynamics, else the valve input itself."""
    return y[Y_SPOOL + i] if cp[VD_ON, i] > 0.0 else u[i]
