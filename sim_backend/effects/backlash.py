"""backlash: play of total width w in the LVDT linkage (play operator): the core moves only once the play is taken up."""
from __future__ import annotations

from sim_backend.jit import njit
from sim_backend.params import ROW

BL_ON, BL_W = ROW["BL_ON"], ROW["BL_W"]


@njit
def play(sensor: float, rod: float, width: float) -> float:
    half = 0.5 * width
    if rod - sensor > half:
        return rod - half
    if rod - sensor < -half:
        return rod + half
    return sensor


@njit
def sensor_position(sensor, stroke_pos, cp, i):
    """Where the LVDT core of cylinder i sits once its rod is at stroke_pos (the rod itself when off)."""
    if cp[BL_ON, i] > 0.0:
        return play(sensor, stroke_pos, cp[BL_W, i])
    return stroke_pos
