"""load_bias: an unmodelled constant force F_b along the leg (payload offset, spring, hose pull); + pushes outwards."""
from __future__ import annotations

from sim_backend.jit import njit
from sim_backend.params import ROW

LB_F = ROW["LB_F"]


@njit
def force(v, cp, i):
    """The constant force on rod i at rod speed v, N (0 where the effect is off)."""
    return cp[LB_F, i]
