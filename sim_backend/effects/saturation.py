"""saturation: spool travel / flow limit per direction: x_eff = clip(x, -x_r, x_e) (volt equivalents)."""
from __future__ import annotations

from sim_backend.jit import njit


@njit
def apply(x: float, expansion_limit: float, retraction_limit: float) -> float:
    if x > expansion_limit:
        return expansion_limit
    if x < -retraction_limit:
        return -retraction_limit
    return x
