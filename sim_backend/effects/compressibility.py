"""compressibility: chamber pressure dynamics (Eq. 5 written as flow continuity, deviations from the null point).

    V1/beta P1' = K1 k_i x_sv - P1 / (K1 R0) - A1 l'
    V2/beta P2' = -K2 k_i x_sv - P2 / (K2 R0) + A2 l'
with V1 = V01 + A1 s, V2 = V02 + A2 (stroke - s). With P' = 0 these give Eq. (7) exactly; force P1 A1 - P2 A2.
"""
from __future__ import annotations

from sim_backend.jit import njit


@njit
def pressure_rates(p1, p2, x_sv, v, stroke_pos, k1, k2, flow_gain, r0, area1, area2, beta, v01, v02, stroke):
    vol1 = v01 + area1 * max(stroke_pos, 0.0)
    vol2 = v02 + area2 * max(stroke - stroke_pos, 0.0)
    p1_dot = beta / vol1 * (k1 * flow_gain * x_sv - p1 / (k1 * r0) - area1 * v)
    p2_dot = beta / vol2 * (-k2 * flow_gain * x_sv - p2 / (k2 * r0) + area2 * v)
    return p1_dot, p2_dot


def hydraulic_frequency_rad_s(beta, v01, v02, area1, area2, stroke, mass_kg) -> float:
    """Oil-spring natural frequency at mid-stroke for a moving mass (for choosing the integration step)."""
    vol1 = v01 + area1 * stroke / 2
    vol2 = v02 + area2 * stroke / 2
    stiffness = beta * (area1**2 / vol1 + area2**2 / vol2)
    return (stiffness / mass_kg) ** 0.5
