"""friction: Coulomb + viscous + Stribeck seal friction with stiction (stick/slip handled by the plant kernel).

Slipping:  F_f = sign(v) [F_c + (F_s - F_c) exp(-(v/v_s)^2)] + c_v v   (opposes motion)
Sticking:  the leg is held at zero speed by whatever force |F| <= F_s it takes; above F_s it breaks away.
"""
from __future__ import annotations

import math

from sim_backend.jit import njit


@njit
def slip_force(v: float, direction: float, coulomb: float, static: float, stribeck_v: float, viscous: float) -> float:
    """Friction force (N) opposing a slipping motion of sign `direction` at speed v."""
    ratio = v / stribeck_v
    return direction * (coulomb + (static - coulomb) * math.exp(-ratio * ratio)) + viscous * v
