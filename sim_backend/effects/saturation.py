"""saturation: spool travel / flow limit per direction: x_eff = clip(x, -x_r, x_e) (volt equivalents)."""
from __future__ import annotations

from sim_backend.jit import njit
from sim_backend.params import ROW

SAT_ON, SAT_E, SAT_R = ROW["SAT_ON"], ROW["SAT_E"], ROW["SAT_R"]


@njit
def apply(x: float, expansion_limit: float, retraction_limit: float) -> float:
    if x > expansion_limit:
        return expansion_limit
    if x < -retraction_limit:
        return -retraction_limit
    return x


@njit
def effective(x, cp, i):
    """The spool opening of cylinder i within its limits (x itself when off)."""
    if cp[SAT_ON, i] > 0.0:
        return apply(x, cp[SAT_E, i], cp[SAT_R, i])
    return x


def hold_input(x_eff, cp, i):
    """A spool x whose opening is x_eff (setup): x_eff itself within the limits; beyond them none holds, x_eff is kept."""
    return x_eff
