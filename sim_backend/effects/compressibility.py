"""compressibility: chamber pressure dynamics (Eq. 5 written as flow continuity, deviations from the null point).

    V1/beta P1' = K1 k_i x_sv - P1 / (K1 R0) - A1 l'
    V2/beta P2' = -K2 k_i x_sv - P2 / (K2 R0) + A2 l'
with V1 = V01 + A1 s, V2 = V02 + A2 (stroke - s). With P' = 0 these give Eq. (7) exactly; force P1 A1 - P2 A2.

Each chamber relaxes towards its Eq. (7) value at the rate lambda = beta / (V K R0), which is stiff
(~6000 1/s for stiff oil): the rates are scaled by (1 - exp(-lambda h)) / (lambda h), the exact decay
over one integration step h, so RK4 stays stable for any lambda and exact when lambda h << 1.
"""
from __future__ import annotations

import math

from sim_backend import params as P
from sim_backend.jit import njit

CP_ON, CP_BETA, CP_V01, CP_V02 = (P.ROW[name] for name in ("CP_ON", "CP_BETA", "CP_V01", "CP_V02"))
P1_LO, P1_HI, P2_LO, P2_HI, F_NULL = (P.ROW[name] for name in ("P1_LO", "P1_HI", "P2_LO", "P2_HI", "F_NULL"))


@njit
def _step_factor(rate, h):
    z = rate * h
    return 1.0 if z < 1e-6 else (1.0 - math.exp(-z)) / z


@njit
def pressure_rates(p1, p2, x_sv, v, stroke_pos, k1, k2, flow_gain, r0, area1, area2, beta, v01, v02, stroke, h):
    vol1 = v01 + area1 * max(stroke_pos, 0.0)
    vol2 = v02 + area2 * max(stroke - stroke_pos, 0.0)
    p1_dot = beta / vol1 * (k1 * flow_gain * x_sv - p1 / (k1 * r0) - area1 * v)
    p2_dot = beta / vol2 * (-k2 * flow_gain * x_sv - p2 / (k2 * r0) + area2 * v)
    rate1 = beta / (vol1 * k1 * r0)
    rate2 = beta / (vol2 * k2 * r0)
    return p1_dot * _step_factor(rate1, h), p2_dot * _step_factor(rate2, h)


def time_constants_s(beta, v01, v02, area1, area2, stroke, k1, k2, r0) -> tuple[float, float]:
    """Relaxation time constants V K R0 / beta of both chambers at mid-stroke."""
    return ((v01 + area1 * stroke / 2) * k1 * r0 / beta, (v02 + area2 * stroke / 2) * k2 * r0 / beta)


def complete_rows(cp) -> None:
    """The rod-side chamber has the piston side's dead volume (one config value for both)."""
    cp[CP_V02] = cp[CP_V01]


@njit
def is_on(cp, i):
    return cp[CP_ON, i] > 0.0


@njit
def chamber_force(p1_state, p2_state, xe, v, length, expanding, cp, gp, i):
    """(hydraulic force N, P1', P2') of cylinder i from its chamber pressure states (scalars in and out:
    writing the kernel's arrays through a call costs a noticeable share of a step)."""
    p1, p2 = clamped(p1_state, p2_state, cp, i)
    fh = cp[F_NULL, i] + p1 * gp[P.G_A1] - p2 * gp[P.G_A2]
    k1 = gp[P.G_K1E] if expanding else gp[P.G_K1R]
    k2 = gp[P.G_K2E] if expanding else gp[P.G_K2R]
    stroke_pos = length - gp[P.G_LMIN]
    d1, d2 = pressure_rates(
        p1_state, p2_state, gp[P.G_KSV] * xe, v, stroke_pos, k1, k2, gp[P.G_KI], gp[P.G_R0],
        gp[P.G_A1], gp[P.G_A2], cp[CP_BETA, i], cp[CP_V01, i], cp[CP_V02, i], gp[P.G_LMAX] - gp[P.G_LMIN], gp[P.G_H])
    return fh, d1, d2


@njit
def clamped(p1, p2, cp, i):
    """The chamber pressure deviations of cylinder i kept between tank and supply."""
    return min(max(p1, cp[P1_LO, i]), cp[P1_HI, i]), min(max(p2, cp[P2_LO, i]), cp[P2_HI, i])
