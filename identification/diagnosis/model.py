"""Nominal per-cylinder model plus one candidate effect, simulated over many short windows at once.

Model of one cylinder (paper Eq. 16/19 in acceleration form), the parameter set chosen by the motion
direction (by the spool sign while nearly at rest):  l'' = a_d u_eff - b_d l' (+ effect terms), a_d = wn_d^2 / Kp, b_d = 2 zeta_d wn_d.
Windows restart from the measured state (position, velocity from a causal local fit) and are driven by the
logged commands, so the prediction does not depend on the controller that produced them.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass, replace

import numpy as np
from scipy.linalg import expm
from scipy.signal import lfilter, lfilter_zi, ss2tf

from rig.cylinder import segment
from rig.effects import EFFECTS

# a_d (m/s^2)/V, b_d 1/s, and the static balance every real valve carries: a null offset u0 + s (l - MID_STROKE_M)
# in valve volts (pose-dependent weight), bounded to ~25 mV so that a real load bias stays an effect;
# the platform's pull, - kappa sum_j rho_ij l_j'' (identification.diagnosis.coupling), with rho from the
# kinematics and the measured accelerations of the other legs; kappa near 1 corrects a payload not quite as configured
NOMINAL_PARAMS = ("a_expansion", "a_retraction", "b_expansion", "b_retraction", "null_v", "null_slope_v_per_m",
                  "coupling_scale")
NOMINAL_LOWER = np.array([0.3, 0.3, 0.5, 0.5, -0.025, -0.4, 0.0])
NOMINAL_UPPER = np.array([60.0, 60.0, 120.0, 120.0, 0.025, 0.4, 2.0])
NOMINAL_SCALE = np.array([3.0, 3.0, 8.0, 8.0, 0.005, 0.1, 0.2])
COUPLING_COLUMN = 6
N_NOM = len(NOMINAL_PARAMS)
MID_STROKE_M = 0.15
SUBSTEPS = 2
DIRECTION_SPEED = 0.001  # m/s: faster, the motion direction selects the parameter set; slower, the spool sign


@dataclass(frozen=True)
class Candidate:
    """One effect of the vocabulary in its simple 1-DOF form: parameter names (SI), bounds, grid for the start."""

    name: str
    params: tuple[str, ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    grid: tuple[tuple[float, ...], ...]  # start values tried per parameter (all combinations)
    form: str  # equation shown in the report
    one_sided: bool = False  # two-sided limits: try each side alone (the other open) and both alike, not all pairs

    @property
    def k(self) -> int:
        return len(self.params)

    def start_points(self) -> list[tuple[float, ...]]:
        if not self.one_sided:
            return list(itertools.product(*self.grid))
        levels, open_side = self.grid[0][:-1], self.grid[0][-1]
        return [(s, open_side) for s in levels] + [(open_side, s) for s in levels] + [(s, s) for s in levels] + [
            (open_side, open_side)]


# the registry's candidates (rig.effects), in its order; their 1-DOF forms are the functions below
CANDIDATES: dict[str, Candidate] = {name: Candidate(name, **vars(spec.candidate)) for name, spec in EFFECTS.items()}
EFFECT_NAMES = tuple(CANDIDATES)


@dataclass
class WindowSet:
    """Short prediction windows cut from one or more logs, all cylinders at once."""

    dt: float
    horizon: int
    index: np.ndarray  # (M, H) tick index into the concatenated series of the input applied at step h
    segment_start: np.ndarray  # (Ntot,) first tick of the log each tick belongs to
    u_applied: np.ndarray  # (C, Ntot) u[k-d] over the concatenated logs
    x0: np.ndarray  # (C, M) start position estimate
    v0: np.ndarray  # (C, M) start velocity estimate
    a0: np.ndarray  # (C, M) start acceleration estimate (the lagged force state of compressibility starts there)
    y: np.ndarray  # (C, M, H) measured positions at the ends of the H ticks
    velocity: np.ndarray  # (C, M, H) smoothed measured velocity there (for direction / regime)
    log_of_window: np.ndarray  # (M,) which log a window comes from
    v_series: np.ndarray  # (C, Ntot) smoothed measured velocity over the concatenated logs
    pull: np.ndarray  # (C, Ntot) sum_j rho_ij l_j'' over each tick from the measured positions, m/s^2
    last_direction: np.ndarray  # (C, Ntot) sign of the last clear motion (+1 expanding, -1 retracting)
    direction_rule: str = "motion"
    # a burn-in of BURN_IN_TICKS before each window (its own start state), for sensor play: where the rod sits
    # inside the play at the window start follows from simulating the ticks before it
    burn_index: np.ndarray | None = None  # (M, B) tick index of the input applied at burn-in step b
    burn_x0: np.ndarray | None = None  # (C, M)
    burn_v0: np.ndarray | None = None  # (C, M)
    burn_ahead: np.ndarray | None = None  # (C, M, 4) measured positions at the ends of the first 4 burn-in ticks
    burn_ok: np.ndarray | None = None  # (M,) the log has the burn-in ticks before this window

    @property
    def n_cyl(self) -> int:
        return self.u_applied.shape[0]


def effective_input(ws: WindowSet, theta: np.ndarray, candidate: Candidate | None) -> np.ndarray:
    """Tick-averaged command that reaches the flow equation, (C, Ntot), after input-side effects."""
    u = ws.u_applied
    name = candidate.name if candidate else None
    if name == "deadband":
        we, wr = theta[:, N_NOM:N_NOM + 1], theta[:, N_NOM + 1:N_NOM + 2]
        return np.where(u > we, u - we, np.where(u < -wr, u + wr, 0.0))
    if name == "saturation":
        return np.clip(u, -theta[:, N_NOM + 1:N_NOM + 2], theta[:, N_NOM:N_NOM + 1])
    if name == "delay":
        return delayed(u, theta[:, N_NOM] / ws.dt, ws.segment_start)
    if name == "valve_dynamics":
        return spool(u, theta[:, N_NOM], theta[:, N_NOM + 1], ws.dt, ws.segment_start)
    return u


def delayed(u: np.ndarray, delay_ticks: np.ndarray, segment_start: np.ndarray) -> np.ndarray:
    """Tick average of u(t - T) for a zero-order-held u: interpolation between the two ticks it spans."""
    whole = np.floor(delay_ticks).astype(int)[:, None]
    frac = (delay_ticks - np.floor(delay_ticks))[:, None]
    k = np.arange(u.shape[1])[None, :]
    i0 = np.maximum(k - whole, segment_start[None, :])
    i1 = np.maximum(k - whole - 1, segment_start[None, :])
    return (1 - frac) * np.take_along_axis(u, i0, 1) + frac * np.take_along_axis(u, i1, 1)


def delayed_average(u: np.ndarray, delay_ticks: np.ndarray, lo: float, hi: float, segment_start: np.ndarray) -> np.ndarray:
    """Average of the delayed staircase u(t - T) over [k + lo, k + hi) of every tick k (fractions of a tick)."""
    k = np.arange(u.shape[1])[None, :]
    integral = np.concatenate([np.zeros((u.shape[0], 1)), np.cumsum(u, axis=1)], axis=1)

    def at(t):
        j = np.clip(np.floor(t).astype(int), segment_start[None, :], u.shape[1] - 1)
        return np.take_along_axis(integral, j, 1) + np.take_along_axis(u, j, 1) * (t - j)

    shift = delay_ticks[:, None]
    return (at(k + hi - shift) - at(k + lo - shift)) / (hi - lo)


def spool(u: np.ndarray, wn: np.ndarray, zeta: np.ndarray, dt: float, segment_start: np.ndarray) -> np.ndarray:
    """Tick average of a second-order spool driven by a zero-order-held u (at rest on u[0] at each log start)."""
    out = np.empty_like(u)
    starts = np.flatnonzero(np.r_[True, segment_start[1:] != segment_start[:-1]])
    ends = np.r_[starts[1:], u.shape[1]]
    for c in range(u.shape[0]):
        system = np.zeros((4, 4))  # states: spool, spool rate, integral of spool; input column last
        system[0, 1], system[1, 0], system[1, 1], system[1, 3], system[2, 0] = 1.0, -wn[c] ** 2, -2 * zeta[c] * wn[c], wn[c] ** 2, 1.0
        step = expm(system * dt)
        b, a = ss2tf(step[:2, :2], step[:2, 3:4], step[2:3, :2] / dt, step[2:3, 3:4] / dt)
        b, a = b[0], a
        for lo, hi in zip(starts, ends):
            seg = u[c, lo:hi]
            out[c, lo:hi] = lfilter(b, a, seg, zi=lfilter_zi(b, a) * seg[0])[0]
    return out


def simulate(ws: WindowSet, theta: np.ndarray, candidate: Candidate | None, play_offset: bool = False) -> np.ndarray:
    """Predicted measured position at the end of each tick of every window, (C, M, H).

    ws.direction_rule picks the parameter set: 'motion' (sign of l' beyond DIRECTION_SPEED, else of the
    spool) or 'spool' (sign of the effective command); the diagnosis keeps whichever fits the data better.
    With play_offset (backlash only) the rod's offset from the sensor and its speed at the windows' ends instead.
    """
    rule = ws.direction_rule
    u_eff = effective_input(ws, theta, candidate)[:, ws.index]  # (C, M, H)
    if candidate is not None and candidate.name == "delay":  # the delayed staircase steps inside a tick
        u_parts = [delayed_average(ws.u_applied, theta[:, N_NOM] / ws.dt, s / SUBSTEPS, (s + 1) / SUBSTEPS,
                                   ws.segment_start)[:, ws.index] for s in range(SUBSTEPS)]
    ae, ar, be, br = (theta[:, i][:, None] for i in range(4))
    name = candidate.name if candidate else None
    extra = theta[:, N_NOM][:, None] if candidate is not None else None
    null_gain = 0.5 * (ae + ar)
    null0, null_slope = null_gain * theta[:, 4][:, None], null_gain * theta[:, 5][:, None]
    pull = -theta[:, 6][:, None, None] * ws.pull[:, ws.index]
    ds = ws.dt / SUBSTEPS
    decay_e, decay_r = np.exp(-be * ds), np.exp(-br * ds)
    x, v = ws.x0.copy(), ws.v0.copy()
    extra_bias = extra if name == "load_bias" else 0.0
    coulomb = extra if name == "friction" else None
    breakaway = extra * theta[:, N_NOM + 1][:, None] if name == "friction" else None
    tau_p = extra if name == "compressibility" else None
    width = extra if name == "backlash" else None
    if width is not None:
        # where the rod sits in the play: at the side the sensor is about to move to (the start state already
        # looks 4 ticks ahead), else where the last clear motion left it
        shown = x.copy()
        offset, v = play_start(ws, theta, candidate, width, v)
        x = x + offset
    if tau_p is not None:
        share = theta[:, N_NOM + 1]
        # l'' = w - (1 - s) b l' + pull: the oil's force state read off the measured acceleration
        w = ws.a0 - pull[:, :, 0] + (1 - share[:, None]) * np.where(ws.v0 >= 0, be, br) * ws.v0
        coef_e, coef_r = (lag_coefficients(b[:, 0], share, tau_p[:, 0], ds) for b in (be, br))
    out = np.empty(ws.x0.shape + (ws.horizon,))
    for h in range(ws.horizon):
        ue = u_eff[:, :, h]
        gain = np.where(ue >= 0, ae, ar) * ue  # per-direction gain once per tick; damping per substep
        gain_other = np.where(ue >= 0, ar, ae) * ue
        bias = extra_bias + pull[:, :, h]
        for part in range(SUBSTEPS):
            if candidate is not None and candidate.name == "delay":
                ue = u_parts[part][:, :, h]
                gain, gain_other = np.where(ue >= 0, ae, ar) * ue, np.where(ue >= 0, ar, ae) * ue
            if rule == "spool":
                expanding, drive = ue >= 0, gain + bias + null0 + null_slope * (x - MID_STROKE_M)
            else:
                expanding = np.where(np.abs(v) > DIRECTION_SPEED, v > 0, ue >= 0)
                drive = (np.where(expanding == (ue >= 0), gain, gain_other) + bias + null0
                         + null_slope * (x - MID_STROKE_M))
            b = np.where(expanding, be, br)
            if tau_p is not None:  # the oil lags the valve's force; the platform's pull acts at once
                phi = [np.where(expanding, ce, cr) for ce, cr in zip(coef_e, coef_r)]
                direct = pull[:, :, h]
                lagged = drive - direct
                x, v, w = (phi[0] * x + phi[1] * v + phi[2] * w + phi[9] * lagged + phi[12] * direct,
                           phi[3] * x + phi[4] * v + phi[5] * w + phi[10] * lagged + phi[13] * direct,
                           phi[6] * x + phi[7] * v + phi[8] * w + phi[11] * lagged + phi[14] * direct)
                continue
            decay = np.where(expanding, decay_e, decay_r)
            if coulomb is not None:
                x, v = friction_step(x, v, drive, b, decay, ds, coulomb, breakaway)
            else:
                x, v = linear_step(x, v, drive, b, decay, ds)
        if width is not None:
            shown = np.clip(shown, x - 0.5 * width, x + 0.5 * width)
            out[:, :, h] = shown
        else:
            out[:, :, h] = x
    if play_offset:
        return x - shown, v
    return out


def play_start(ws: WindowSet, theta: np.ndarray, candidate: Candidate, width: np.ndarray,
               v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rod minus sensor and rod speed at each window start, (C, M) each: from the burn-in where the log has it.

    When the sensor is about to move (the start state already looks 4 ticks ahead) the rod sits at that side.
    Otherwise the rod may wander inside the play (a hold): the burn-in follows it with the model from the
    measured state BURN_IN_TICKS earlier; the play bounds its drift (without one, where the last clear motion left it).
    """
    ahead = ws.y[:, :, 3] - ws.x0
    moving = np.abs(ahead) > 1e-4
    guess = 0.5 * width * np.where(moving, np.sign(ahead), ws.last_direction[:, ws.index[:, 0]])
    if ws.burn_index is None:
        return guess, v
    burn = replace(ws, index=ws.burn_index, horizon=ws.burn_index.shape[1], x0=ws.burn_x0, v0=ws.burn_v0,
                   y=ws.burn_ahead, burn_index=None)
    followed, rod_speed = simulate(burn, theta, candidate, play_offset=True)
    use = ws.burn_ok[None, :] & ~moving  # a still sensor says nothing of the rod's speed either
    return (np.where(use, np.clip(followed, -0.5 * width, 0.5 * width), guess), np.where(use, rod_speed, v))


def lag_coefficients(b: np.ndarray, share: np.ndarray, tau: np.ndarray, ds: float) -> list[np.ndarray]:
    """Exact step of x' = v, v' = w - (1 - s) b v + p, tau w' = drive - s b v - w (p: the platform's pull).

    15 coefficients, (C, 1) each: 9 of the state transition, 3 of the drive, 3 of p.
    """
    out = np.empty((15, len(b)))
    for c, (bc, sc, tc) in enumerate(zip(b, share, tau)):
        system = np.zeros((5, 5))
        system[0, 1], system[1, 1], system[1, 2], system[1, 4] = 1.0, -(1 - sc) * bc, 1.0, 1.0
        system[2, 1], system[2, 2], system[2, 3] = -sc * bc / tc, -1.0 / tc, 1.0 / tc
        step = expm(system * ds)
        out[:9, c], out[9:12, c], out[12:, c] = step[:3, :3].ravel(), step[:3, 3], step[:3, 4]
    return [row[:, None] for row in out]


def linear_step(x, v, drive, b, decay, ds):
    """Exact step of l'' = drive - b l' over ds with constant drive (decay = exp(-b ds)): rig.cylinder's segment."""
    v_new, moved = segment(v, drive, b, decay, ds)
    return x + moved, v_new


def friction_step(x, v, drive, b, decay, ds, coulomb, breakaway):
    """Coulomb friction step: stick while the drive cannot break away, stop where velocity crosses zero."""
    moving = np.abs(v) > 1e-9
    direction = np.where(moving, np.sign(v), np.sign(drive))
    stuck = ~moving & (np.abs(drive) <= breakaway)
    x_new, v_new = linear_step(x, v, drive - coulomb * direction, b, decay, ds)
    stopped = stuck | (moving & (v_new * direction < 0) & (np.abs(drive) <= breakaway))
    return np.where(stuck, x, x_new), np.where(stopped, 0.0, v_new)
