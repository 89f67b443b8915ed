"""backlash: play of total width w in the LVDT linkage (play operator): the core moves only once the play is taken up."""
from __future__ import annotations

from sim_backend.jit import njit


@njit
def play(sensor: float, rod: float, width: float) -> float:
    half = 0.5 * width
    if rod - sensor > half:
        return rod - half
    if rod - sensor < -half:
        return rod + half
    return sensor
