"""deadband: valve spool overlap, asymmetric: x_eff = x - d+ above d+, x + d- below -d-, else 0 (volt equivalents)."""
from __future__ import annotations

from sim_backend.jit import njit
from sim_backend.params import ROW

DB_ON, DB_POS, DB_NEG = ROW["DB_ON"], ROW["DB_POS"], ROW["DB_NEG"]


@njit
def apply(x: float, positive: float, negative: float) -> float:
    if x > positive:
        return x - positive
    if x < -negative:
        return x + negative
    return 0.0


@njit
def effective(x, cp, i):
    """The spool opening of cylinder i after its dead-band (x itself when off)."""
    if cp[DB_ON, i] > 0.0:
        return apply(x, cp[DB_POS, i], cp[DB_NEG, i])
    return x


def hold_input(x_eff, cp, i):
    """A spool x whose opening is x_eff (setup, for the holding input): the overlap added on its side."""
    if cp[DB_ON, i] > 0.0:
        if x_eff > 0.0:
            return x_eff + cp[DB_POS, i]
        if x_eff < 0.0:
            return x_eff - cp[DB_NEG, i]
    return x_eff
