"""Compiled (numba) integrator of the full plant: 6-DOF rigid body + six servo cylinders + effects, RK4 sub-steps.

State vector y (36,): pose q (6, from home), body velocity nu = (v_o, omega) in the base frame (6), spool
position and rate in volt equivalents (6 + 6), chamber pressure deviations P1, P2 (6 + 6). Discrete
state per leg: motion direction (+1 expanding / -1 retracting), slip sign and stuck flag (stick_slip hook), sensor
reading (sensor hook). Parameters: `cp` (NPARAM, 6) per cylinder, `gp` (NGLOBAL,) global; the row names
are the constants below. The equations are documented in docs/sim.md.

The effects act through the hooks of sim_backend.effects.hooks (H.*), composed over the registry; the
functions that call them are built by `keyed` factories so that numba caches one build per composition.
"""
from __future__ import annotations

import math

import numpy as np

from rig import rigid_body
from sim_backend.effects import hooks as H
from sim_backend.jit import keyed, njit
from sim_backend.params import (CYLINDER_ROWS, G_A1, G_A2, G_COM, G_CSTOP, G_GRAV, G_H, G_HOME, G_HYD_ON, G_HYST,  # noqa: F401
                                G_IX, G_IY, G_IZ, G_K1E, G_K1R, G_K2E, G_K2R, G_KI, G_KSTOP, G_KSV, G_LMAX, G_LMIN,
                                G_MASS, G_MOTION_RULE, G_R0, NGLOBAL, NPARAM, NSTATE, ROW)

# every per-cylinder parameter row by name (K.FR_ON, K.DB_POS, ...): the plant and tests read them here
globals().update(ROW)
K_E, K_R, C_E, C_R, CA_E, CA_R, M_A, F_MAX_E, F_MAX_R, P1_LO, P1_HI, P2_LO, P2_HI, F_NULL = (ROW[n] for n in CYLINDER_ROWS)


@njit
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@njit
def rotation(alpha, beta, gamma):
    """Bryant x-y-z rotation, the same as rig.kinematics.rotation."""
    ca, sa = math.cos(alpha), math.sin(alpha)
    cb, sb = math.cos(beta), math.sin(beta)
    cg, sg = math.cos(gamma), math.sin(gamma)
    R = np.empty((3, 3))
    R[0, 0], R[0, 1], R[0, 2] = cb * cg, -cb * sg, sb
    R[1, 0], R[1, 1], R[1, 2] = ca * sg + sa * sb * cg, ca * cg - sa * sb * sg, -sa * cb
    R[2, 0], R[2, 1], R[2, 2] = sa * sg - ca * sb * cg, sa * cg + ca * sb * sg, ca * cb
    return R


@njit
def legs_into(q, nu, gp, base, top, R, n, r, length, speed, bias):
    """Fill leg unit vectors n (6,3), moment arms r = R p (6,3), lengths, speeds l' and speed-product accelerations."""
    ca, sa = math.cos(q[3]), math.sin(q[3])
    cb, sb = math.cos(q[4]), math.sin(q[4])
    cg, sg = math.cos(q[5]), math.sin(q[5])
    R[0, 0], R[0, 1], R[0, 2] = cb * cg, -cb * sg, sb
    R[1, 0], R[1, 1], R[1, 2] = ca * sg + sa * sb * cg, ca * cg - sa * sb * sg, -sa * cb
    R[2, 0], R[2, 1], R[2, 2] = sa * sg - ca * sb * cg, sa * cg + ca * sb * sg, ca * cb
    w0, w1, w2 = nu[3], nu[4], nu[5]
    for i in range(6):
        for k in range(3):
            r[i, k] = R[k, 0] * top[i, 0] + R[k, 1] * top[i, 1] + R[k, 2] * top[i, 2]
        L0 = q[0] + r[i, 0] - base[i, 0]
        L1 = q[1] + r[i, 1] - base[i, 1]
        L2 = q[2] + gp[G_HOME] + r[i, 2] - base[i, 2]
        ln = math.sqrt(L0 * L0 + L1 * L1 + L2 * L2)
        length[i] = ln
        n[i, 0], n[i, 1], n[i, 2] = L0 / ln, L1 / ln, L2 / ln
        c0, c1, c2 = _cross(w0, w1, w2, r[i, 0], r[i, 1], r[i, 2])  # omega x r
        d0, d1, d2 = nu[0] + c0, nu[1] + c1, nu[2] + c2  # L'
        v = n[i, 0] * d0 + n[i, 1] * d1 + n[i, 2] * d2
        speed[i] = v
        e0, e1, e2 = _cross(w0, w1, w2, c0, c1, c2)  # omega x (omega x r)
        bias[i] = (d0 * d0 + d1 * d1 + d2 * d2 - v * v) / ln + n[i, 0] * e0 + n[i, 1] * e1 + n[i, 2] * e2


@njit
def legs(q, nu, gp, base, top):
    """Leg unit vectors n (6,3), moment arms r = R p (6,3), lengths, speeds l' and speed-product accelerations."""
    R = np.empty((3, 3))
    n = np.empty((6, 3))
    r = np.empty((6, 3))
    length = np.empty(6)
    speed = np.empty(6)
    bias = np.empty(6)
    legs_into(q, nu, gp, base, top, R, n, r, length, speed, bias)
    return R, n, r, length, speed, bias


_body_into = njit(rigid_body.body_into, inline="always")  # a plain call costs ~15 % of a step


@njit
def body_into(R, nu, gp, M, h, wrench):
    """Fill the top body's mass matrix M (6,6) in (v_o, omega), speed-product terms h (6,), gravity wrench (6,)."""
    _body_into(R, nu, gp[G_MASS], gp[G_IX], gp[G_IY], gp[G_IZ], gp[G_COM], gp[G_GRAV], M, h, wrench)


@njit
def body_matrices(R, nu, gp):
    """Mass matrix M (6,6) of the top body in (v_o, omega), speed-product terms h (6,), gravity wrench w (6,)."""
    M = np.empty((6, 6))
    h = np.empty(6)
    wrench = np.empty(6)
    body_into(R, nu, gp, M, h, wrench)
    return M, h, wrench


@njit
def cholesky_factor(M):
    """In-place lower Cholesky factor of a symmetric positive definite matrix (upper part left as is)."""
    n = M.shape[0]
    for j in range(n):
        s = M[j, j]
        for k in range(j):
            s -= M[j, k] * M[j, k]
        d = math.sqrt(s)
        M[j, j] = d
        for i in range(j + 1, n):
            s = M[i, j]
            for k in range(j):
                s -= M[i, k] * M[j, k]
            M[i, j] = s / d


@njit
def cholesky_solve(L, b, out):
    """out = (L L^T)^-1 b with L from cholesky_factor (b and out 1-D; may be the same array)."""
    n = L.shape[0]
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * out[k]
        out[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = out[i]
        for k in range(i + 1, n):
            s -= L[k, i] * out[k]
        out[i] = s / L[i, i]


@njit
def solve_leading(S, t, n):
    """Gaussian elimination with partial pivoting on the leading n x n block of S and t[:n] (in place)."""
    for col in range(n):
        piv = col
        for row in range(col + 1, n):
            if abs(S[row, col]) > abs(S[piv, col]):
                piv = row
        if piv != col:
            for k in range(n):
                S[col, k], S[piv, k] = S[piv, k], S[col, k]
            t[col], t[piv] = t[piv], t[col]
        for row in range(col + 1, n):
            f = S[row, col] / S[col, col]
            for k in range(col, n):
                S[row, k] -= f * S[col, k]
            t[row] -= f * t[col]
    for col in range(n - 1, -1, -1):
        s = t[col]
        for j in range(col + 1, n):
            s -= S[col, j] * t[j]
        t[col] = s / S[col, col]


@njit
def wrench_matrix(n, r):
    """A (6,6): rows [n_i, r_i x n_i]; leg speeds l' = A nu, leg force wrench = A^T f."""
    A = np.empty((6, 6))
    for i in range(6):
        A[i, 0], A[i, 1], A[i, 2] = n[i, 0], n[i, 1], n[i, 2]
        m0, m1, m2 = _cross(r[i, 0], r[i, 1], r[i, 2], n[i, 0], n[i, 1], n[i, 2])
        A[i, 3], A[i, 4], A[i, 5] = m0, m1, m2
    return A


@keyed(H.KEY)
def effective_spool(hooks_key):
    @njit
    def effective_spool(xs, cp, i):
        """The spool opening the flow equation sees: through the spool_opening hook's effects, in registry order."""
        hooks_key  # noqa: B018 (numba's cache key: sim_backend.jit.keyed)
        return H.spool_opening(xs, cp, i)
    return effective_spool


@keyed(H.KEY)
def rest_leg_forces(hooks_key):
    @njit
    def rest_leg_forces(cp):
        """The leg_force hook's forces (6,) on rods at rest (v = 0), N, summed over its effects (for the holding input)."""
        hooks_key  # noqa: B018 (numba's cache key: sim_backend.jit.keyed)
        out = np.empty(6)
        for i in range(6):
            out[i] = H.leg_force(0.0, cp, i)
        return out
    return rest_leg_forces


def workspace():
    """Scratch arrays of one derivative evaluation (allocated once per advance call)."""
    return (np.empty((3, 3)), np.empty((6, 3)), np.empty((6, 3)), np.empty(6), np.empty(6), np.empty(6),
            np.empty((6, 6)), np.empty(6), np.empty(6), np.empty((6, 6)), np.empty(6), np.empty((6, 6)),
            np.empty((6, 6)), np.empty(6), np.empty(6, np.int64))


workspace_jit = njit(workspace)


@keyed(H.KEY)
def derivative(hooks_key):
    @njit
    def derivative(y, u, direction, slip_sign, stuck, cp, gp, base, top, dy, lam, ws):
        """dy = f(y) with the discrete state frozen; lam receives the holding force of each stuck leg.

        Leaves the leg lengths and speeds at y in ws[3] and ws[4].
        """
        hooks_key  # noqa: B018 (numba's cache key: sim_backend.jit.keyed)
        R, n, r, length, speed, bias, M, h, wrench, A, force, rhs, S, t, idx = ws
        q = y[0:6]
        nu = y[6:12]
        legs_into(q, nu, gp, base, top, R, n, r, length, speed, bias)
        hyd_on = gp[G_HYD_ON] > 0.0
        for i in range(6):
            force[i] = 0.0
            # the hooks take and return scalars: writing the state arrays through a call costs ~30 % of a step
            xs, dy[12 + i], dy[18 + i] = H.spool_rates(y[12 + i], y[18 + i], u[i], cp, i)
            dy[24 + i] = 0.0
            dy[30 + i] = 0.0
            if not hyd_on:
                continue
            xe = effective_spool(xs, cp, i)
            v = speed[i]
            expanding = direction[i] > 0
            if H.chamber_on(cp, i):
                fh, dy[24 + i], dy[30 + i] = H.chamber_force(y[24 + i], y[30 + i], xe, v, length[i], expanding, cp, gp, i)
            else:
                fh = valve_force(xe, v, expanding, cp, i)
            f = fh - (cp[CA_E, i] if expanding else cp[CA_R, i]) * v + H.leg_force(v, cp, i)
            force[i] = end_stop_force(f, v, length[i], gp) - H.friction_force(v, slip_sign[i], stuck[i], cp, i)
        body_into(R, nu, gp, M, h, wrench)
        for i in range(6):
            A[i, 0], A[i, 1], A[i, 2] = n[i, 0], n[i, 1], n[i, 2]
            A[i, 3], A[i, 4], A[i, 5] = _cross(r[i, 0], r[i, 1], r[i, 2], n[i, 0], n[i, 1], n[i, 2])
        ns = 0
        for i in range(6):
            lam[i] = 0.0
            if stuck[i] != 0:
                idx[ns] = i
                ns += 1
        # rhs (as `t`, free scratch) and M + A^T M_A A
        for a in range(6):
            s = wrench[a] - h[a]
            for i in range(6):
                s += A[i, a] * (force[i] - cp[M_A, i] * bias[i])
            t[a] = s
            for b in range(a, 6):
                t_ab = 0.0
                for i in range(6):
                    t_ab += A[i, a] * cp[M_A, i] * A[i, b]
                M[a, b] += t_ab
                if b != a:
                    M[b, a] += t_ab
        if ns == 6:
            _all_stuck(M, A, t, bias, S, force, h, lam)
            for a in range(6):
                dy[6 + a] = h[a]
            _pose_rates(q, nu, dy)
            return
        cholesky_factor(M)
        cholesky_solve(M, t, h)  # h = nu'_0 (unconstrained)
        if ns > 0:
            # Y rows = M^-1 A_i of the stuck legs; holding forces lam_S from A_S (nu'_0 + Y^T lam_S) + bias_S = 0
            for p in range(ns):
                cholesky_solve(M, A[idx[p]], rhs[p])
            for p in range(ns):
                i = idx[p]
                acc0 = 0.0
                for a in range(6):
                    acc0 += A[i, a] * h[a]
                force[p] = -bias[i] - acc0
                for k in range(ns):
                    s = 0.0
                    for a in range(6):
                        s += A[i, a] * rhs[k, a]
                    S[p, k] = s
            solve_leading(S, force, ns)
            for p in range(ns):
                lam[idx[p]] = force[p]
                for a in range(6):
                    h[a] += rhs[p, a] * force[p]
        for a in range(6):
            dy[6 + a] = h[a]
        _pose_rates(q, nu, dy)
    return derivative


@njit
def end_stop_force(f, v, length, gp):
    """Rod force f plus the end stop's contact force beyond either end of the stroke, N."""
    if length < gp[G_LMIN]:
        f += gp[G_KSTOP] * (gp[G_LMIN] - length) - gp[G_CSTOP] * min(v, 0.0)
    elif length > gp[G_LMAX]:
        f -= gp[G_KSTOP] * (length - gp[G_LMAX]) + gp[G_CSTOP] * max(v, 0.0)
    return f


@njit
def valve_force(xe, v, expanding, cp, i):
    """Eq. (7)'s algebraic hydraulic force of cylinder i (no oil compressibility), within its force limits, N."""
    if expanding:
        fh = cp[F_NULL, i] + cp[K_E, i] * xe - cp[C_E, i] * v
    else:
        fh = cp[F_NULL, i] + cp[K_R, i] * xe - cp[C_R, i] * v
    return min(max(fh, -cp[F_MAX_R, i]), cp[F_MAX_E, i])


@njit
def _all_stuck(M, A, rhs, bias, S, work, nu_dot, lam):
    """Every leg held: A nu' = -bias fixes nu'; the holding forces follow from A^T lam = M nu' - rhs."""
    for i in range(6):
        work[i] = -bias[i]
        for a in range(6):
            S[i, a] = A[i, a]
    solve_leading(S, work, 6)
    for a in range(6):
        nu_dot[a] = work[a]
    for a in range(6):
        s = -rhs[a]
        for b in range(6):
            s += M[a, b] * nu_dot[b]
        work[a] = s
        for i in range(6):
            S[a, i] = A[i, a]
    solve_leading(S, work, 6)
    for i in range(6):
        lam[i] = work[i]


@njit
def _pose_rates(q, nu, dy):
    """q' from nu: d' = v_o; Bryant angle rates from omega = T(alpha, beta) [alpha', beta', gamma']."""
    ca, sa = math.cos(q[3]), math.sin(q[3])
    cb, sb = math.cos(q[4]), math.sin(q[4])
    dy[0], dy[1], dy[2] = nu[0], nu[1], nu[2]
    gamma_dot = (-sa * nu[4] + ca * nu[5]) / cb
    dy[4] = ca * nu[4] + sa * nu[5]
    dy[5] = gamma_dot
    dy[3] = nu[3] - sb * gamma_dot


@njit
def project_stuck(y, stuck, cp, gp, base, top, ws):
    """Remove the speed of stuck legs from nu (mass-orthogonal projection: an inelastic stop of those legs).

    dnu = M^-1 A_S^T mu with A_S (nu + dnu) = 0, M including the rods.
    """
    R, n, r, length, speed, bias, M, h, wrench, A, force, Y, S, t, idx = ws
    q = y[0:6]
    nu = y[6:12]
    legs_into(q, nu, gp, base, top, R, n, r, length, speed, bias)
    body_into(R, nu, gp, M, h, wrench)
    for i in range(6):
        A[i, 0], A[i, 1], A[i, 2] = n[i, 0], n[i, 1], n[i, 2]
        A[i, 3], A[i, 4], A[i, 5] = _cross(r[i, 0], r[i, 1], r[i, 2], n[i, 0], n[i, 1], n[i, 2])
    for a in range(6):
        for b in range(a, 6):
            t_ab = 0.0
            for i in range(6):
                t_ab += A[i, a] * cp[M_A, i] * A[i, b]
            M[a, b] += t_ab
            if b != a:
                M[b, a] += t_ab
    ns = 0
    for i in range(6):
        if stuck[i] != 0:
            idx[ns] = i
            ns += 1
    if ns == 0:
        return
    cholesky_factor(M)
    for p in range(ns):
        cholesky_solve(M, A[idx[p]], Y[p])
    for p in range(ns):
        force[p] = -speed[idx[p]]
        for k in range(ns):
            s = 0.0
            for a in range(6):
                s += A[idx[p], a] * Y[k, a]
            S[p, k] = s
    solve_leading(S, force, ns)
    for p in range(ns):
        for a in range(6):
            y[6 + a] += Y[p, a] * force[p]


@keyed(H.KEY)
def discrete_events(hooks_key):
    @njit
    def discrete_events(y, u, direction, slip_sign, stuck, speed, lam, cp, gp):
        """Start-of-step events: slips that ended stick, stuck legs whose holding force exceeds F_s break
        away, and each cylinder's coefficient set follows its spool sign (speed decides at exact null).
        Returns (changed, project): the discrete state changed / newly stuck legs need their speed removed."""
        hooks_key  # noqa: B018 (numba's cache key: sim_backend.jit.keyed)
        changed = False
        project = False
        for i in range(6):
            stuck[i], slip_sign[i], event = H.stick_or_slip(speed[i], lam[i], slip_sign[i], stuck[i], cp, i)
            changed = changed or event > 0
            project = project or event == 2
            xe = effective_spool(H.spool_position(y, u, cp, i), cp, i)
            new_dir = direction[i]
            moving = abs(speed[i]) > gp[G_HYST]
            if gp[G_MOTION_RULE] > 0.0 and moving:
                new_dir = 1.0 if speed[i] > 0 else -1.0
            elif xe > 0.0:
                new_dir = 1.0
            elif xe < 0.0:
                new_dir = -1.0
            elif moving:
                new_dir = 1.0 if speed[i] > 0 else -1.0
            if new_dir != direction[i]:
                direction[i] = new_dir
                changed = True
        return changed, project
    return discrete_events


@keyed(H.KEY)
def advance(hooks_key):
    @njit
    def advance(y, direction, slip_sign, stuck, sensor, u, n_steps, h, hist, head, delay_steps, cp, gp, base, top):
        """Integrate n_steps RK4 steps of h with the valve input u (6,) held at the DAC.

        hist (m, 6) / head (1,) is the ring buffer of past DAC inputs per step for the transport delay of
        delay_steps (6,) steps (fractional allowed); delay_steps all 0 skips it.
        """
        hooks_key  # noqa: B018 (numba's cache key: sim_backend.jit.keyed)
        k1 = np.empty(NSTATE)
        k2 = np.empty(NSTATE)
        k3 = np.empty(NSTATE)
        k4 = np.empty(NSTATE)
        tmp = np.empty(NSTATE)
        lam = np.zeros(6)
        lam_tmp = np.zeros(6)
        ws = workspace_jit()
        length, speed = ws[3], ws[4]
        gp[G_H] = h
        uv = u.copy()
        use_delay = False
        for i in range(6):
            if delay_steps[i] > 0.0:
                use_delay = True
        for _ in range(n_steps):
            if use_delay:
                H.delayed_input(hist, head, u, delay_steps, uv)
            derivative(y, uv, direction, slip_sign, stuck, cp, gp, base, top, k1, lam, ws)
            changed, project = discrete_events(y, uv, direction, slip_sign, stuck, speed, lam, cp, gp)
            if changed:
                if project:
                    project_stuck(y, stuck, cp, gp, base, top, ws)
                derivative(y, uv, direction, slip_sign, stuck, cp, gp, base, top, k1, lam, ws)
            _move_sensor(sensor, length, cp, gp)
            for j in range(NSTATE):
                tmp[j] = y[j] + 0.5 * h * k1[j]
            derivative(tmp, uv, direction, slip_sign, stuck, cp, gp, base, top, k2, lam_tmp, ws)
            for j in range(NSTATE):
                tmp[j] = y[j] + 0.5 * h * k2[j]
            derivative(tmp, uv, direction, slip_sign, stuck, cp, gp, base, top, k3, lam_tmp, ws)
            for j in range(NSTATE):
                tmp[j] = y[j] + h * k3[j]
            derivative(tmp, uv, direction, slip_sign, stuck, cp, gp, base, top, k4, lam_tmp, ws)
            for j in range(NSTATE):
                y[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
            for i in range(6):
                if H.chamber_on(cp, i):
                    y[24 + i], y[30 + i] = H.chamber_clamped(y[24 + i], y[30 + i], cp, i)
        R, n, r, _, _, bias = ws[0], ws[1], ws[2], ws[3], ws[4], ws[5]
        legs_into(y[0:6], y[6:12], gp, base, top, R, n, r, length, speed, bias)
        _move_sensor(sensor, length, cp, gp)
    return advance


@keyed(H.KEY)
def _move_sensor(hooks_key):
    @njit
    def _move_sensor(sensor, length, cp, gp):
        """LVDT readings (stroke, m) after the rods moved to `length`, through the sensor hook's effects."""
        hooks_key  # noqa: B018 (numba's cache key: sim_backend.jit.keyed)
        for i in range(6):
            sensor[i] = H.sensor_position(sensor[i], length[i] - gp[G_LMIN], cp, i)
    return _move_sensor


@njit
def static_leg_forces(q, gp, base, top):
    """Leg forces (6,) holding the body at rest at pose q under gravity: A^T f = -w_gravity."""
    nu = np.zeros(6)
    R, n, r, length, speed, bias = legs(q, nu, gp, base, top)
    M, h, wrench = body_matrices(R, nu, gp)
    A = wrench_matrix(n, r)
    AT = np.ascontiguousarray(A.T)
    rhs = -wrench
    solve_leading(AT, rhs, 6)
    return rhs


@njit
def mechanical_energy(y, cp, gp, base, top):
    """Kinetic energy of body and rods plus the body's potential energy (J)."""
    q = y[0:6]
    nu = y[6:12]
    R, n, r, length, speed, bias = legs(q, nu, gp, base, top)
    M, h, wrench = body_matrices(R, nu, gp)
    e = 0.0
    for a in range(6):
        for b in range(6):
            e += 0.5 * nu[a] * M[a, b] * nu[b]
    for i in range(6):
        e += 0.5 * cp[M_A, i] * speed[i] * speed[i]
    z_com = q[2] + gp[G_HOME] + R[2, 2] * gp[G_COM]
    return e + gp[G_MASS] * gp[G_GRAV] * z_com


@njit
def leg_state(y, gp, base, top):
    """Stroke positions (6,) and speeds (6,)."""
    _, _, _, length, speed, _ = legs(y[0:6], y[6:12], gp, base, top)
    return length - gp[G_LMIN], speed
