"""friction: Coulomb + viscous + Stribeck seal friction with stiction (stick/slip handled by the plant kernel).

Slipping:  F_f = sign(v) [F_c + (F_s - F_c) exp(-(v/v_s)^2)] + c_v v   (opposes motion)
Sticking:  the leg is held at zero speed by whatever force |F| <= F_s it takes; above F_s it breaks away.
"""
from __future__ import annotations

import math

import numpy as np

from sim_backend.jit import njit
from sim_backend.params import ROW


@njit
def slip_force(v: float, direction: float, coulomb: float, static: float, stribeck_v: float, viscous: float) -> float:
    """Friction force (N) opposing a slipping motion of sign `direction` at speed v."""
    ratio = v / stribeck_v
    return direction * (coulomb + (static - coulomb) * math.exp(-ratio * ratio)) + viscous * v


FR_ON, FR_FC, FR_FS, FR_VS, FR_CV = (ROW[name] for name in ("FR_ON", "FR_FC", "FR_FS", "FR_VS", "FR_CV"))


def complete_rows(cp) -> None:
    """A breakaway force below the Coulomb force means none: F_s >= F_c."""
    cp[FR_FS] = np.maximum(cp[FR_FS], cp[FR_FC])


def starts_stuck(cp, i) -> bool:
    """A leg with friction starts stuck at rest (its holding force is below F_s until the valve moves it)."""
    return cp[FR_ON, i] > 0.0


@njit
def friction_force(v, slip_sign, stuck, cp, i):
    """Friction on the slipping leg i, N (0 when off or stuck: a stuck leg's holding force is a constraint)."""
    if cp[FR_ON, i] > 0.0 and stuck == 0:
        return slip_force(v, slip_sign, cp[FR_FC, i], cp[FR_FS, i], cp[FR_VS, i], cp[FR_CV, i])
    return 0.0


@njit
def stick_or_slip(speed, lam, slip_sign, stuck, cp, i):
    """Start-of-step event of leg i: (stuck, slip sign, event); a slip that ended sticks (event 2: its speed must
    go), a holding force lam beyond F_s breaks away (1); 0 when nothing changed. Scalars in and out: writing
    the kernel's arrays through a call costs a noticeable share of a step."""
    if cp[FR_ON, i] <= 0.0:
        return stuck, slip_sign, 0
    if stuck == 0 and speed * slip_sign <= 0.0:
        return 1, slip_sign, 2
    if stuck != 0 and abs(lam) > cp[FR_FS, i]:
        return 0, -1.0 if lam > 0 else 1.0, 1
    return stuck, slip_sign, 0
