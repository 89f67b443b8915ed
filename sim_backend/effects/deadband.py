"""deadband: valve spool overlap, asymmetric: x_eff = x - d+ above d+, x + d- below -d-, else 0 (volt equivalents)."""
from __future__ import annotations

from sim_backend.jit import njit


@njit
def apply(x: float, positive: float, negative: float) -> float:
    if x > positive:
        return x - positive
    if x < -negative:
        return x + negative
    return 0.0
