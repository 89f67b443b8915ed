"""The platform's rigid-body model: gravity, the top body's mass matrix, the legs' wrench matrix, static leg forces.

One model for the sim kernel and the diagnosis' coupling (docs/sim.md, "Rigid body"). body_into is
written in the subset numba compiles (scalars and array loops, no calls): the kernel compiles this
very function for its hot path, the coupling calls it as plain Python.
"""
from __future__ import annotations

import numpy as np

from rig.kinematics import Geometry, angular_rate_matrix, forward, jacobian, rotation

GRAVITY_M_S2 = 9.81


def body_into(R, nu, m, i0, i1, i2, hc, gravity, M, h, wrench):
    """Mass matrix M (6,6) of the top body in (v_o, omega) about the top-frame origin, speed-product terms h (6,)
    and gravity wrench (6,), for rotation R, body velocity nu, mass m, principal inertias (i0, i1, i2) and
    centre of mass hc above the origin on the top's z axis (cross products written out: numba compiles it)."""
    rc0, rc1, rc2 = R[0, 2] * hc, R[1, 2] * hc, R[2, 2] * hc
    rr = rc0 * rc0 + rc1 * rc1 + rc2 * rc2
    rc = (rc0, rc1, rc2)
    for a in range(3):
        for b in range(3):
            M[a, b] = m if a == b else 0.0
            M[3 + a, 3 + b] = (R[a, 0] * i0 * R[b, 0] + R[a, 1] * i1 * R[b, 1] + R[a, 2] * i2 * R[b, 2]
                               + m * ((rr if a == b else 0.0) - rc[a] * rc[b]))
    # m [rc]x in the lower-left block, its transpose (-m [rc]x) upper-right
    M[3, 0], M[3, 1], M[3, 2] = 0.0, -m * rc2, m * rc1
    M[4, 0], M[4, 1], M[4, 2] = m * rc2, 0.0, -m * rc0
    M[5, 0], M[5, 1], M[5, 2] = -m * rc1, m * rc0, 0.0
    for a in range(3):
        for b in range(3):
            M[a, 3 + b] = M[3 + b, a]
    w0, w1, w2 = nu[3], nu[4], nu[5]
    c0, c1, c2 = w1 * rc2 - w2 * rc1, w2 * rc0 - w0 * rc2, w0 * rc1 - w1 * rc0  # omega x rc
    e0, e1, e2 = w1 * c2 - w2 * c1, w2 * c0 - w0 * c2, w0 * c1 - w1 * c0  # omega x (omega x rc)
    # I_c omega with I_c = R diag(I) R^T
    p0 = R[0, 0] * w0 + R[1, 0] * w1 + R[2, 0] * w2
    p1 = R[0, 1] * w0 + R[1, 1] * w1 + R[2, 1] * w2
    p2 = R[0, 2] * w0 + R[1, 2] * w1 + R[2, 2] * w2
    Iw0 = R[0, 0] * i0 * p0 + R[0, 1] * i1 * p1 + R[0, 2] * i2 * p2
    Iw1 = R[1, 0] * i0 * p0 + R[1, 1] * i1 * p1 + R[1, 2] * i2 * p2
    Iw2 = R[2, 0] * i0 * p0 + R[2, 1] * i1 * p1 + R[2, 2] * i2 * p2
    g0, g1, g2 = w1 * Iw2 - w2 * Iw1, w2 * Iw0 - w0 * Iw2, w0 * Iw1 - w1 * Iw0  # omega x I_c omega
    k0, k1, k2 = rc1 * e2 - rc2 * e1, rc2 * e0 - rc0 * e2, rc0 * e1 - rc1 * e0  # rc x (omega x (omega x rc))
    h[0], h[1], h[2], h[3], h[4], h[5] = m * e0, m * e1, m * e2, g0 + m * k0, g1 + m * k1, g2 + m * k2
    grav = -gravity * m
    t0, t1, t2 = rc1 * grav - rc2 * 0.0, rc2 * 0.0 - rc0 * grav, rc0 * 0.0 - rc1 * 0.0  # rc x (0, 0, -m g)
    wrench[0], wrench[1], wrench[2], wrench[3], wrench[4], wrench[5] = 0.0, 0.0, grav, t0, t1, t2


def body_at_rest(payload, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(M (6,6), gravity wrench (6,)) of the payload at rest at a pose."""
    M, h, wrench = np.empty((6, 6)), np.empty(6), np.empty(6)
    body_into(rotation(pose[3], pose[4], pose[5]), np.zeros(6), payload.mass_kg, *payload.inertia_kg_m2,
              payload.com_height_m, GRAVITY_M_S2, M, h, wrench)
    return M, wrench


def wrench_matrix(geom: Geometry, pose: np.ndarray) -> np.ndarray:
    """A (6, 6), rows (n_i, r_i x n_i): leg speeds l' = A (v_o, omega), leg forces' wrench A^T f; the
    kinematics' Jacobian J = A T with the angular rate matrix T taken out."""
    rows = jacobian(geom, pose).copy()
    rows[:, 3:] = rows[:, 3:] @ np.linalg.inv(angular_rate_matrix(pose[3], pose[4]))
    return rows


def leg_space_mass(geom: Geometry, payload, rod_mass_kg, pose: np.ndarray) -> np.ndarray:
    """M_L (6, 6), kg: the top body seen through the legs at a pose, A^-T M A^-1, plus each rod's M_A."""
    inverse = np.linalg.inv(wrench_matrix(geom, pose))
    body, _ = body_at_rest(payload, pose)
    return inverse.T @ body @ inverse + np.diag(np.asarray(rod_mass_kg, float))


def static_leg_forces(geom: Geometry, payload, pose: np.ndarray) -> np.ndarray:
    """Leg forces (6,) holding the payload at rest at a pose, N: A^T f = - gravity wrench."""
    _, wrench = body_at_rest(payload, pose)
    return np.linalg.solve(wrench_matrix(geom, pose).T, -wrench)


def static_leg_forces_at_strokes(geom: Geometry, payload, stroke: np.ndarray) -> np.ndarray:
    """static_leg_forces at the pose these strokes (m from fully retracted) give."""
    return static_leg_forces(geom, payload, forward(geom, geom.min_length_m + stroke).pose)
