"""A rig stand-in written apart from sim_backend: six P-controlled cylinders logged as another lab's DAQ would.

Nothing here imports the project. It has its own integrator (RK4 at 0.5 ms), its own
Stewart geometry and rigid-body model, its own effects written from their physics, and writes the
minimal CSV interchange file (t, ref_i, pos_i, u_i; no metadata). What it lets a test choose:

- timing: the logging loop samples pos_k, computes u_k = Kp (ref_k - pos_k) and the command takes effect
  `convention` ticks later (0: in the same sample, 1: the next, as the project's loop), plus an optional
  transport delay in seconds on some legs (a real `delay` effect, not timing);
- coupling: independent legs (a test stand of single cylinders), or a rigid platform whose inertia and
  weight couple the legs (own joint layout, payload mass and an off-centre centre of mass);
- sensors: 12-bit LVDT over the stroke with Gaussian noise before the converter;
- one or more effects per leg: friction (Coulomb with a Stribeck bump; or, by FRICTION_LAWS, Coulomb + viscous
  with true stiction, a Stribeck law with stiction, a LuGre bristle model, an arctan-regularised law with an
  exponential Stribeck curve), valve dead-band, second-order spool, oil compressibility (a first-order lag of the
  cylinder force), valve saturation, sensor play and a constant load force.

Leg law (per direction d, chosen by the rod's velocity, by the effective command while nearly at rest):
force = K_d u_eff - C_d l' (+ effects). Independent legs: l'' = force / M_d with Table 3's (M_TL, C_TL)
and K_d from wn_d^2 M_d / Kp, so the P loop has the paper's (wn, zeta) exactly. Rigid platform: the
legs' own masses plus the body, M(q) q'' = J^T force + gravity wrench - speed terms (the pose's Euler rates mapped
to the body's angular velocity, so the rods move as the sensors see them; Newton-Euler about the top's origin with
omega' = E q'' + E' q', the centripetal and gyroscopic terms, and each rod's mass along its leg with l'' = A q'' + A' q'),
with the legs' static force at the start pose held by the hydraulics, so a moved or tilted platform pulls on the legs
(gravity stiffness) and each leg's motion drags the others.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba
import numpy as np

G = 9.81
STROKE_M = 0.3
MID_M = 0.15
KP = 25.0
RATE_HZ = 100
SUBSTEPS = 20
U_MAX_V = 10.0

# Table 3 of Park & Lee 2002, (wn rad/s, zeta, M_TL kg) per cylinder, expansion then retraction
TABLE3 = (
    ((15.4, 0.7, 92.6), (13.2, 0.8, 90.4)),
    ((15.2, 0.7, 95.1), (13.0, 0.8, 93.2)),
    ((15.2, 0.7, 95.1), (13.2, 0.8, 90.4)),
    ((15.4, 0.7, 92.6), (13.4, 0.8, 87.8)),
    ((15.6, 0.7, 90.2), (13.4, 0.8, 87.8)),
    ((15.2, 0.7, 95.1), (13.0, 0.8, 93.2)),
)

# friction laws (Effects.friction_law per leg); 0 is the original smooth law, the others check a friction candidate
# on laws it was not written from. Forces opposing the motion, v the rod speed:
#   tanh_stribeck    (Fc + Fe exp(-(v/0.01)^2)) tanh(v/0.004)
#   coulomb_viscous  Fc sign(v) + c v, true stiction: stuck until the force on the rod exceeds Fc
#   karnopp          (Fc + Fe exp(-(v/v_s)^2)) sign(v) + c v, stuck until the force exceeds Fc + Fe
#   lugre            sigma0 z + sigma1 z' + c v, z' = v - sigma0 |v| z / (Fc + Fe exp(-(v/v_s)^2)) (bristles)
#   atan_exp         (Fc + Fe exp(-|v|/v_s)) (2/pi) atan(v/v_c) + c v
FRICTION_LAWS = ("tanh_stribeck", "coulomb_viscous", "karnopp", "lugre", "atan_exp")
STICKING_LAWS = (1, 2)  # the laws with a stuck state (independent legs only)

EFFECT_NAMES = ("friction", "deadband", "valve_dynamics", "delay", "compressibility", "saturation", "backlash",
                "load_bias")


@dataclass
class Effects:
    """Per-leg effect parameters (zero: absent). Forces in N, commands in V, times in s, lengths in m."""

    coulomb_n: np.ndarray = field(default_factory=lambda: np.zeros(6))
    stribeck_extra_n: np.ndarray = field(default_factory=lambda: np.zeros(6))  # breakaway minus Coulomb
    deadband_v: np.ndarray = field(default_factory=lambda: np.zeros(6))
    spool_wn_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(6))
    spool_zeta: np.ndarray = field(default_factory=lambda: np.full(6, 0.7))
    transport_delay_s: np.ndarray = field(default_factory=lambda: np.zeros(6))
    force_lag_s: np.ndarray = field(default_factory=lambda: np.zeros(6))
    saturation_v: np.ndarray = field(default_factory=lambda: np.full(6, U_MAX_V))
    play_m: np.ndarray = field(default_factory=lambda: np.zeros(6))
    load_n: np.ndarray = field(default_factory=lambda: np.zeros(6))
    friction_law: np.ndarray = field(default_factory=lambda: np.zeros(6))  # index into FRICTION_LAWS
    viscous_n_s_per_m: np.ndarray = field(default_factory=lambda: np.zeros(6))  # laws 1-4
    stribeck_velocity_m_per_s: np.ndarray = field(default_factory=lambda: np.full(6, 0.01))  # laws 2-4
    creep_velocity_m_per_s: np.ndarray = field(default_factory=lambda: np.full(6, 0.004))  # atan_exp
    bristle_stiffness_n_per_m: np.ndarray = field(default_factory=lambda: np.zeros(6))  # lugre


@dataclass
class Platform:
    """A rigid top and payload on a Stewart layout of its own (not config/sim.toml's)."""

    base_radius_m: float = 0.82
    top_radius_m: float = 0.47
    base_half_spread_deg: float = 11.0
    top_half_spread_deg: float = 23.0
    height_m: float = 0.95  # top joint plane above the base joint plane at the start pose
    top_mass_kg: float = 85.0
    payload_kg: float = 180.0
    payload_offset_m: tuple[float, float, float] = (0.12, -0.07, 0.25)  # payload centre from the top's centre
    leg_mass_kg: float = 22.0  # moving mass of each rod and piston, along its axis

    def joints(self) -> tuple[np.ndarray, np.ndarray]:
        base, top = np.zeros((6, 3)), np.zeros((6, 3))
        for pair in range(3):
            centre_b = math.radians(120 * pair)
            for k, sign in enumerate((-1, 1)):
                leg = 2 * pair + k
                ab = centre_b + sign * math.radians(self.base_half_spread_deg)
                # each leg leans towards the top pair beside its base pair (top pairs sit at 60, 180, 300 deg)
                at = centre_b + sign * math.radians(60 - self.top_half_spread_deg)
                base[leg] = (self.base_radius_m * math.cos(ab), self.base_radius_m * math.sin(ab), 0.0)
                top[leg] = (self.top_radius_m * math.cos(at), self.top_radius_m * math.sin(at), 0.0)
        return base, top

    def body(self) -> tuple[float, np.ndarray, np.ndarray]:
        """Mass, centre of mass in the top frame, and inertia about it (top plate a disc, payload a block)."""
        m_top, m_pay = self.top_mass_kg, self.payload_kg
        mass = m_top + m_pay
        offset = np.array(self.payload_offset_m)
        com = m_pay * offset / mass
        r = self.top_radius_m
        inertia = np.diag([m_top * r * r / 4, m_top * r * r / 4, m_top * r * r / 2])
        inertia = inertia + np.diag([m_pay * 0.3 ** 2 / 6] * 3)  # a 0.3 m cube of payload
        for m, p in ((m_top, -com), (m_pay, offset - com)):  # parallel axes to the common centre
            inertia = inertia + m * (np.dot(p, p) * np.eye(3) - np.outer(p, p))
        return mass, com, inertia


@dataclass
class StandIn:
    """One rig stand-in: timing convention, coupling, sensors, effects, noise seed."""

    convention: int = 0
    coupled: bool = False
    platform: Platform = field(default_factory=Platform)
    effects: Effects = field(default_factory=Effects)
    noise_m: float = 20e-6
    adc_bits: int = 12
    seed: int = 0
    laws: tuple | None = None  # per leg ((wn, zeta, mass) expanding, (wn, zeta, mass) retracting); None: Table 3

    def leg_laws(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """K_d (N/V), C_d (N s/m), M_d (kg) per leg and direction [leg, 0 expansion / 1 retraction]."""
        k, c, m = np.zeros((6, 2)), np.zeros((6, 2)), np.zeros((6, 2))
        for leg, directions in enumerate(self.laws or TABLE3):
            for d, (wn, zeta, mass) in enumerate(directions):
                k[leg, d] = wn * wn * mass / KP
                c[leg, d] = 2 * zeta * wn * mass
                m[leg, d] = mass
        return k, c, m

    def truth(self) -> dict:
        """The (wn, zeta) an estimator should find per leg and direction (independent legs: Table 3)."""
        laws = self.laws or TABLE3
        return {leg + 1: {"expansion": laws[leg][0][:2], "retraction": laws[leg][1][:2]} for leg in range(6)}

    def run(self, reference_m: np.ndarray) -> dict[str, np.ndarray]:
        """Play a (N, 6) stroke reference at 100 Hz under the P loop; t, ref, pos (measured), u per tick, and rod: the
        rods' true strokes at the samples (what pos reads before play, noise and ADC; never in the CSV)."""
        reference_m = np.ascontiguousarray(reference_m, dtype=np.float64)
        k, c, m = self.leg_laws()
        e = self.effects
        sticking = np.isin(e.friction_law, STICKING_LAWS) & ((e.coulomb_n > 0) | (e.stribeck_extra_n > 0))
        if self.coupled and sticking.any():
            raise ValueError("the friction laws with a stuck state need independent legs")
        # the LuGre bristles' damping: critical with the leg's own mass, half of it
        bristle_damping = np.sqrt(e.bristle_stiffness_n_per_m * m[:, 0])
        effect_rows = np.ascontiguousarray(np.vstack([
            e.coulomb_n, e.stribeck_extra_n, e.deadband_v, e.spool_wn_rad_s, e.spool_zeta, e.transport_delay_s,
            e.force_lag_s, e.saturation_v, e.play_m, e.load_n, e.friction_law, e.viscous_n_s_per_m,
            e.stribeck_velocity_m_per_s, e.creep_velocity_m_per_s, e.bristle_stiffness_n_per_m, bristle_damping]),
            dtype=np.float64)
        rng = np.random.default_rng(self.seed)
        noise = rng.normal(0.0, self.noise_m, reference_m.shape)
        base, top = self.platform.joints()
        mass, com, inertia = self.platform.body()
        pos, u, rod = _simulate(reference_m, noise, k, c, m, effect_rows, int(self.convention), bool(self.coupled),
                           base, top, self.platform.height_m, mass, com, inertia, self.platform.leg_mass_kg,
                           2 ** self.adc_bits - 1)
        t = np.arange(len(reference_m)) / RATE_HZ
        return {"t": t, "ref": reference_m, "pos": pos, "u": u, "rod": rod}


def write_csv(path, run: dict[str, np.ndarray]) -> None:
    """The interchange CSV with the required columns only: no metadata lines, nothing stated."""
    header = ["t"] + [f"{name}_{leg + 1}" for leg in range(6) for name in ("ref", "pos", "u")]
    cols = [run["t"]] + [run[name][:, leg] for leg in range(6) for name in ("ref", "pos", "u")]
    rows = np.column_stack(cols)
    with open(path, "w") as f:
        f.write(",".join(header) + "\n")
        for row in rows:
            f.write(",".join(repr(float(x)) for x in row) + "\n")


# --- references a lab might play ------------------------------------------------------------------
def periodic_test_signal(seconds_per_period: float = 4.0, periods: int = 6, amplitude_m: float = 0.012,
                         band_hz: tuple[float, float] = (0.25, 4.0), legs: tuple[int, ...] = tuple(range(6)),
                         lead_in_s: float = 2.0, seed: int = 1) -> np.ndarray:
    """An odd random-phase multisine per leg (each leg its own phases), held at mid-stroke before and after."""
    rng = np.random.default_rng(seed)
    n = int(round(seconds_per_period * RATE_HZ))
    t = np.arange(n) / RATE_HZ
    f0 = 1.0 / seconds_per_period
    harmonics = [h for h in range(1, n // 2) if h % 2 == 1 and band_hz[0] <= h * f0 <= band_hz[1]]
    lead = int(round(lead_in_s * RATE_HZ))
    out = np.full((lead + n * periods + RATE_HZ, 6), MID_M)
    for leg in legs:
        phases = rng.uniform(0, 2 * np.pi, len(harmonics))
        wave = sum(np.sin(2 * np.pi * h * f0 * t + p) for h, p in zip(harmonics, phases))
        wave = amplitude_m * wave / np.max(np.abs(wave))
        out[lead:lead + n * periods, leg] = MID_M + np.tile(wave, periods)
    return out


def motion_run(seconds: float = 60.0, amplitude_m: float = 0.035, seed: int = 2) -> np.ndarray:
    """Smooth six-DOF-like motion: each leg a different sum of slow sines, faded in and out."""
    rng = np.random.default_rng(seed)
    n = int(round(seconds * RATE_HZ))
    t = np.arange(n) / RATE_HZ
    out = np.full((n, 6), MID_M)
    common = np.sin(2 * np.pi * 0.23 * t + rng.uniform(0, 6.3))
    fade = np.clip(np.minimum(t, t[-1] - t) / 2.0, 0.0, 1.0) ** 2
    for leg in range(6):
        freqs = rng.uniform(0.15, 1.6, 3)
        amps = rng.uniform(0.3, 1.0, 3)
        wave = sum(a * np.sin(2 * np.pi * f * t + rng.uniform(0, 6.3)) for a, f in zip(amps, freqs))
        wave = 0.6 * wave / np.max(np.abs(wave)) + 0.4 * common
        out[:, leg] = MID_M + amplitude_m * fade * wave
    return out


# --- the integrator ---------------------------------------------------------------------------------
@numba.njit(cache=True)
def _rotation(roll, pitch, yaw):
    cr, sr, cp, sp, cy, sy = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    r = np.empty((3, 3))
    r[0, 0] = cy * cp
    r[0, 1] = cy * sp * sr - sy * cr
    r[0, 2] = cy * sp * cr + sy * sr
    r[1, 0] = sy * cp
    r[1, 1] = sy * sp * sr + cy * cr
    r[1, 2] = sy * sp * cr - cy * sr
    r[2, 0] = -sp
    r[2, 1] = cp * sr
    r[2, 2] = cp * cr
    return r


@numba.njit(cache=True)
def _legs(q, base, top, height):
    """Leg lengths and the Jacobian rows [n_i, (R t_i) x n_i] at pose q (columns 3-5 for the world angular velocity)."""
    r = _rotation(q[3], q[4], q[5])
    lengths = np.empty(6)
    jac = np.empty((6, 6))
    for i in range(6):
        arm = r @ top[i]
        v = np.array([q[0], q[1], q[2] + height]) + arm - base[i]
        length = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
        n = v / length
        lengths[i] = length
        jac[i, :3] = n
        jac[i, 3] = arm[1] * n[2] - arm[2] * n[1]
        jac[i, 4] = arm[2] * n[0] - arm[0] * n[2]
        jac[i, 5] = arm[0] * n[1] - arm[1] * n[0]
    return lengths, jac, r


@numba.njit(cache=True)
def _euler_rates(q):
    """(6, 6): pose rates (x', y', z', roll', pitch', yaw') -> (linear velocity, world angular velocity) of R = Rz Ry Rx."""
    cp, sp, cy, sy = math.cos(q[4]), math.sin(q[4]), math.cos(q[5]), math.sin(q[5])
    e = np.eye(6)
    e[3, 3], e[4, 3], e[5, 3] = cy * cp, sy * cp, -sp
    e[3, 4], e[4, 4], e[5, 4] = -sy, cy, 0.0
    e[3, 5], e[4, 5], e[5, 5] = 0.0, 0.0, 1.0
    return e


@numba.njit(cache=True)
def _body_mass(mass, com_world, inertia_world):
    m = np.zeros((6, 6))
    cx = np.array([[0.0, -com_world[2], com_world[1]], [com_world[2], 0.0, -com_world[0]],
                   [-com_world[1], com_world[0], 0.0]])
    for i in range(3):
        m[i, i] = mass
    m[:3, 3:] = -mass * cx
    m[3:, :3] = mass * cx
    m[3:, 3:] = inertia_world - mass * (cx @ cx)
    return m


@numba.njit(cache=True)
def _euler_rate_drift(q, qd):
    """(6,): (0, E' q'_angles), the part of the body's angular acceleration that the Euler angles' rates carry as they
    turn (omega' = E q''_angles + E' q'_angles)."""
    cp, sp, cy, sy = math.cos(q[4]), math.sin(q[4]), math.cos(q[5]), math.sin(q[5])
    roll_d, pitch_d, yaw_d = qd[3], qd[4], qd[5]
    out = np.zeros(6)
    out[3] = (-sy * cp * yaw_d - cy * sp * pitch_d) * roll_d - cy * yaw_d * pitch_d
    out[4] = (cy * cp * yaw_d - sy * sp * pitch_d) * roll_d - sy * yaw_d * pitch_d
    out[5] = -cp * pitch_d * roll_d
    return out


@numba.njit(cache=True)
def _body_speed_terms(mass, com_world, inertia_origin, omega):
    """(6,): the Newton-Euler speed terms about the top-frame origin: m omega x (omega x c), omega x (I_o omega)."""
    out = np.zeros(6)
    out[:3] = mass * np.cross(omega, np.cross(omega, com_world))
    out[3:] = np.cross(omega, inertia_origin @ omega)
    return out


@numba.njit(cache=True)
def _rod_drift(qd, lengths, jac, r, top, omega, omega_drift):
    """(6,): A' q', the part of each rod's acceleration l'' = A q'' + A' q' the motion carries without q'': the top
    joint's centripetal acceleration and the drift of its angular acceleration along the leg, and the leg's turning
    (the joint's speed across the leg, squared, over its length)."""
    out = np.zeros(6)
    for i in range(6):
        arm = r @ top[i]
        n = jac[i, :3]
        joint_speed = qd[:3] + np.cross(omega, arm)
        along = n @ joint_speed
        turning = (joint_speed @ joint_speed - along * along) / lengths[i]
        out[i] = n @ (np.cross(omega_drift, arm) + np.cross(omega, np.cross(omega, arm))) + turning
    return out


@numba.njit(cache=True)
def _gravity_wrench(mass, com_world):
    w = np.zeros(6)
    w[2] = -mass * G
    w[3] = com_world[1] * w[2]
    w[4] = -com_world[0] * w[2]
    return w


@numba.njit(cache=True)
def _other_friction(law, v, applied, bristle, slip_sign, stuck, fx, leg):
    """Friction force of the laws after the first (FRICTION_LAWS) and the bristles' rate; `applied`: the rest of the force."""
    fc, fe, viscous, vs = fx[0, leg], fx[1, leg], fx[11, leg], fx[12, leg]
    if law == 1 or law == 2:  # a stuck rod is held by whatever force it takes (below breakaway: checked per sub-step)
        if stuck:
            return -applied, 0.0
        level = fc if law == 1 else fc + fe * math.exp(-(v / vs) ** 2)
        return -slip_sign * level - viscous * v, 0.0
    if law == 3:
        sigma0, sigma1 = fx[14, leg], fx[15, leg]
        rate = v - sigma0 * abs(v) * bristle / (fc + fe * math.exp(-(v / vs) ** 2))
        return -(sigma0 * bristle + sigma1 * rate + viscous * v), rate
    level = fc + fe * math.exp(-abs(v) / vs)
    return -level * 2.0 / math.pi * math.atan(v / fx[13, leg]) - viscous * v, 0.0


@numba.njit(cache=True)
def _leg_forces(x_dot, spool, u_cmd, force_state, k, c, fx, bristle, slip_sign, stuck):
    """Per leg: the force on the rod, the spool's acceleration, the lagged force's rate, the direction (0 expanding,
    1 retracting), the bristles' rate and the force without friction."""
    coulomb, stribeck, deadband, spool_wn, spool_zeta = fx[0], fx[1], fx[2], fx[3], fx[4]
    lag, sat, load = fx[6], fx[7], fx[9]
    force = np.zeros(6)
    spool_acc = np.zeros(6)
    force_rate = np.zeros(6)
    bristle_rate = np.zeros(6)
    applied = np.zeros(6)
    direction = np.zeros(6, np.int64)
    for leg in range(6):
        u_valve = spool[leg] if spool_wn[leg] > 0 else u_cmd[leg]
        u_eff = min(max(u_valve, -sat[leg]), sat[leg])
        if deadband[leg] > 0:
            u_eff = u_eff - deadband[leg] if u_eff > deadband[leg] else (
                u_eff + deadband[leg] if u_eff < -deadband[leg] else 0.0)
        v = x_dot[leg]
        d = 0 if (v > 1e-3 or (abs(v) <= 1e-3 and u_eff >= 0)) else 1
        direction[leg] = d
        drive = k[leg, d] * u_eff - c[leg, d] * v
        if lag[leg] > 0:  # oil compressibility: the chamber pressures build with a time constant
            force_rate[leg] = (drive - force_state[leg]) / lag[leg]
            drive = force_state[leg]
        friction = 0.0
        applied[leg] = drive + load[leg]
        law = int(fx[10, leg])
        if (coulomb[leg] > 0 or stribeck[leg] > 0) and law == 0:
            friction = -(coulomb[leg] + stribeck[leg] * math.exp(-(v / 0.01) ** 2)) * math.tanh(v / 0.004)
        elif coulomb[leg] > 0 or stribeck[leg] > 0:
            friction, bristle_rate[leg] = _other_friction(law, v, applied[leg], bristle[leg], slip_sign[leg],
                                                          stuck[leg], fx, leg)
        force[leg] = drive + friction + load[leg]
        if spool_wn[leg] > 0:
            w = spool_wn[leg]
            spool_acc[leg] = w * w * (u_cmd[leg] - spool[leg]) - 2 * spool_zeta[leg] * w * spool[6 + leg]
    return force, spool_acc, force_rate, direction, bristle_rate, applied


@numba.njit(cache=True)
def _derivative(state, u_cmd, k, c, m, fx, coupled, base, top, height, mass, com, inertia, leg_mass, hold,
                slip_sign, stuck):
    """d/dt of [pos (leg strokes, or pose), vel (leg rates, or pose rates), spool, spool rate, lagged force,
    friction bristles]."""
    out = np.zeros(36)
    spool = state[12:24]
    if coupled:
        q, qd = state[0:6], state[6:12]
        lengths, legs_jac, r = _legs(q, base, top, height)
        euler = _euler_rates(q)
        jac = legs_jac @ euler  # leg rates from the pose's rates: the rods move as the sensors see them
        x_dot = jac @ qd
    else:
        x_dot = state[6:12]
    force, spool_acc, force_rate, direction, bristle_rate, _ = _leg_forces(x_dot, spool, u_cmd, state[24:30], k, c, fx,
                                                                           state[30:36], slip_sign, stuck)
    out[0:6] = state[6:12]
    if coupled:
        com_w = r @ com
        body = _body_mass(mass, com_w, r @ inertia @ r.T)
        mm = euler.T @ body @ euler + leg_mass * (jac.T @ jac)
        omega = np.ascontiguousarray(euler[3:, 3:]) @ np.ascontiguousarray(qd[3:])
        drift = _euler_rate_drift(q, qd)
        speed = body @ drift + _body_speed_terms(mass, com_w, np.ascontiguousarray(body[3:, 3:]), omega)
        rods = leg_mass * (jac.T @ _rod_drift(qd, lengths, legs_jac, r, top, omega, drift[3:]))
        out[6:12] = np.linalg.solve(mm, jac.T @ (force + hold) + euler.T @ (_gravity_wrench(mass, com_w) - speed) - rods)
    else:
        for leg in range(6):
            out[6 + leg] = 0.0 if stuck[leg] else force[leg] / m[leg, direction[leg]]
    out[12:18] = state[18:24]
    out[18:24] = spool_acc
    out[24:30] = force_rate
    out[30:36] = bristle_rate
    return out


@numba.njit(cache=True)
def _stick_or_slip(state, u_cmd, k, c, fx, slip_sign, stuck):
    """After a sub-step, independent legs under a law with a stuck state: a slip that stopped or reversed sticks when
    the force on the rod is below breakaway (its speed set to 0), a stuck rod breaks away above it."""
    for leg in range(6):
        law = int(fx[10, leg])
        if not (law == 1 or law == 2) or (fx[0, leg] <= 0 and fx[1, leg] <= 0):
            continue
        v = state[6 + leg]
        breakaway = fx[0, leg] + (fx[1, leg] if law == 2 else 0.0)
        if not stuck[leg] and v * slip_sign[leg] > 0:
            continue
        probe = state.copy()
        probe[6 + leg] = 0.0
        _, _, _, _, _, applied = _leg_forces(probe[6:12], probe[12:24], u_cmd, probe[24:30], k, c, fx, probe[30:36],
                                             slip_sign, stuck)
        if abs(applied[leg]) <= breakaway:
            stuck[leg] = True
            state[6 + leg] = 0.0
        else:
            stuck[leg] = False
            slip_sign[leg] = 1.0 if applied[leg] > 0 else -1.0


@numba.njit(cache=True)
def _simulate(ref, noise, k, c, m, fx, convention, coupled, base, top, height, mass, com, inertia, leg_mass, full_scale):
    """RK4 sub-steps between ticks; the logging loop samples, computes u_k, and the command acts `convention` ticks later."""
    n_ticks = ref.shape[0]
    dt = 1.0 / (RATE_HZ * SUBSTEPS)
    delay, play = fx[5], fx[8]
    pos_log = np.empty((n_ticks, 6))
    rod_log = np.empty((n_ticks, 6))  # the rod's stroke at each sample, before the play, the noise and the ADC
    u_log = np.zeros((n_ticks, 6))
    state = np.zeros(36)
    hold = np.zeros(6)
    slip_sign = np.ones(6)
    stuck = np.zeros(6, np.bool_)
    for leg in range(6):  # a leg with a stuck state starts at rest, stuck
        law = int(fx[10, leg])
        stuck[leg] = (law == 1 or law == 2) and (fx[0, leg] > 0 or fx[1, leg] > 0)
    l_min = np.zeros(6)
    if coupled:
        lengths, jac, r = _legs(state[0:6], base, top, height)
        l_min = lengths - MID_M
        hold = np.linalg.solve(jac.T, -_gravity_wrench(mass, r @ com))  # the hydraulics hold the start pose
    else:
        state[0:6] = MID_M
    sensed = np.full(6, MID_M)  # the LVDT core behind any play
    x = np.full(6, MID_M)
    u_cmd = np.zeros(6)
    for tick in range(n_ticks):
        for leg in range(6):
            rod_log[tick, leg] = x[leg]
            counts = round((sensed[leg] + noise[tick, leg]) / STROKE_M * full_scale)
            counts = min(max(counts, 0), full_scale)
            pos_log[tick, leg] = counts * STROKE_M / full_scale
            u_log[tick, leg] = min(max(KP * (ref[tick, leg] - pos_log[tick, leg]), -U_MAX_V), U_MAX_V)
        for sub in range(SUBSTEPS):
            t_now = (tick * SUBSTEPS + sub + 0.5) * dt  # commands change on sub-step edges: read mid-step
            for leg in range(6):
                k_cmd = int(math.floor((t_now - delay[leg]) * RATE_HZ)) - convention
                u_cmd[leg] = u_log[k_cmd, leg] if 0 <= k_cmd <= tick else 0.0
            args = (u_cmd, k, c, m, fx, coupled, base, top, height, mass, com, inertia, leg_mass, hold, slip_sign, stuck)
            k1 = _derivative(state, *args)
            k2 = _derivative(state + 0.5 * dt * k1, *args)
            k3 = _derivative(state + 0.5 * dt * k2, *args)
            k4 = _derivative(state + dt * k3, *args)
            state = state + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
            if not coupled:
                _stick_or_slip(state, u_cmd, k, c, fx, slip_sign, stuck)
            if coupled:
                lengths, jac, r = _legs(state[0:6], base, top, height)
                x = lengths - l_min
            else:
                x = state[0:6]
            for leg in range(6):
                half = 0.5 * play[leg]
                if x[leg] - sensed[leg] > half:
                    sensed[leg] = x[leg] - half
                elif sensed[leg] - x[leg] > half:
                    sensed[leg] = x[leg] + half
    return pos_log, u_log, rod_log


# --- hidden effects for tests and benches ------------------------------------------------------------
def leg_space_rho(platform: Platform) -> np.ndarray:
    """rho = m_ij / m_ii of the rigid body at its start pose (its own kinematics: what an estimate should find)."""
    base, top = platform.joints()
    mass, com, inertia = platform.body()
    _, jac, _ = _legs(np.zeros(6), base, top, platform.height_m)
    inverse = np.linalg.inv(jac)
    m_leg = inverse.T @ _body_mass(mass, com, inertia) @ inverse + platform.leg_mass_kg * np.eye(6)
    rho = m_leg / np.diag(m_leg)[:, None]
    np.fill_diagonal(rho, 0.0)
    return rho


def hidden_effect(name: str, rng: np.random.Generator, friction: str = "tanh_stribeck") -> tuple[Effects, list[int]]:
    """One effect of the diagnosis' vocabulary on one or two random legs, at a size a real rig shows (1-based legs).

    friction: the friction law of FRICTION_LAWS (the first draws exactly as before the others existed)."""
    effects = Effects()
    if name == "none":
        return effects, []
    legs = sorted(rng.choice(6, size=int(rng.integers(1, 3)), replace=False).tolist())
    for leg in legs:
        if name == "friction" and friction != "tanh_stribeck":
            other_friction_law(effects, leg, friction, rng)
        elif name == "friction":
            effects.coulomb_n[leg] = rng.uniform(200, 400)
            effects.stribeck_extra_n[leg] = rng.uniform(50, 150)
        elif name == "deadband":
            effects.deadband_v[leg] = rng.uniform(0.15, 0.3)
        elif name == "valve_dynamics":
            effects.spool_wn_rad_s[leg] = rng.uniform(35, 70)
            effects.spool_zeta[leg] = rng.uniform(0.6, 0.9)
        elif name == "delay":
            effects.transport_delay_s[leg] = rng.uniform(0.012, 0.025)
        elif name == "compressibility":
            effects.force_lag_s[leg] = rng.uniform(0.012, 0.025)
        elif name == "saturation":
            effects.saturation_v[leg] = rng.uniform(0.3, 0.5)
        elif name == "backlash":
            effects.play_m[leg] = rng.uniform(0.0006, 0.0015)
        elif name == "load_bias":
            effects.load_n[leg] = rng.choice([-1, 1]) * rng.uniform(150, 300)
        else:
            raise ValueError(f"unknown effect {name!r}")
    return effects, [leg + 1 for leg in legs]


def other_friction_law(effects: Effects, leg: int, law: str, rng: np.random.Generator) -> None:
    """Draw one leg's friction under a law other than the first: breakaway/Coulomb ratios of 1 to 3, some viscous part."""
    effects.friction_law[leg] = FRICTION_LAWS.index(law)
    coulomb = rng.uniform(150, 400)
    effects.coulomb_n[leg] = coulomb
    effects.viscous_n_s_per_m[leg] = rng.uniform(0, 2500)
    if law == "coulomb_viscous":
        return
    ratio = {"karnopp": rng.uniform(1.2, 2.5), "lugre": rng.uniform(1.2, 2.0), "atan_exp": rng.uniform(1.5, 3.0)}[law]
    effects.stribeck_extra_n[leg] = coulomb * (ratio - 1)
    effects.stribeck_velocity_m_per_s[leg] = rng.uniform(0.003, 0.02)
    if law == "lugre":  # a breakaway deflection of the seal of 0.1-0.3 mm
        effects.bristle_stiffness_n_per_m[leg] = coulomb * ratio / rng.uniform(1e-4, 3e-4)
    elif law == "atan_exp":
        effects.creep_velocity_m_per_s[leg] = rng.uniform(0.003, 0.008)


def diagnosis_logs(rig: StandIn, seed: int, only: str | None = None) -> dict[str, dict[str, np.ndarray]]:
    """The three runs of a diagnosis: an 80 s identification signal, then 60 s and 60 s of six-DOF-like motion
    (only: just the run of that name)."""
    plan = {"ident": lambda: periodic_test_signal(periods=19, seed=seed), "real": lambda: motion_run(60, seed=seed + 1),
            "hold": lambda: motion_run(60, seed=seed + 2)}
    return {name: rig.run(reference()) for name, reference in plan.items() if only in (None, name)}
