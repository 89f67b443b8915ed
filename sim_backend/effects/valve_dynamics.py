"""valve_dynamics: second-order spool, x'' = wv^2 (u - x) - 2 zeta_v wv x' (x, u in volt equivalents)."""
from __future__ import annotations

from sim_backend.jit import njit


@njit
def spool_acceleration(x: float, x_dot: float, u: float, wn: float, zeta: float) -> float:
    return wn * wn * (u - x) - 2.0 * zeta * wn * x_dot
