"""Platform coupling between the legs from the kinematics: leg-space mass matrix and the pull of the others' accelerations.

The platform couples the legs through its inertia: M_L l'' = F with the leg-space mass matrix
M_L = A^-T M_body A^-1 + diag(M_A) (A: rows (n_i, r_i x n_i) at home, docs/sim.md). Row i divided by m_ii,

    l_i'' = F_i / m_ii - sum_{j != i} rho_ij l_j'',   rho_ij = m_ij / m_ii,

so with the other legs' measured accelerations as an input, each leg keeps a model of its own (its own
force law only), and an effect on one leg leaves no gap on the legs it shakes through the platform.
In heave (all l'' equal) the leg sees the row sum of M_L: a model identified in heave has
a_heave = F / sum_j m_ij, so a_local = a_heave * heave_factor with heave_factor = sum_j m_ij / m_ii.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import savgol_coeffs, savgol_filter

from rig import rigid_body
from rig.config import CylindersSection
from rig.kinematics import Geometry


@dataclass(frozen=True)
class Coupling:
    """rho (C, C), zero diagonal; heave_factor (C,): sum_j m_ij / m_ii; gravity (C, C): the change of the static
    leg forces with the strokes over m_ii, 1/s^2 (a tilted platform loads its legs differently); source: where
    the masses came from."""

    rho: np.ndarray
    heave_factor: np.ndarray
    source: str
    gravity: np.ndarray | None = None
    mid_stroke_m: float = 0.5 * CylindersSection().stroke_m
    velocity: np.ndarray | None = None  # (C, C (C + 1) / 2) weights of the legs' velocity products, 1/m (estimated)
    pose_inertia: np.ndarray | None = None  # (C, C C) weights of l_j'' (l_k - mid): M_L changing with the pose, 1/m
    estimated: bool = False  # True: estimated from the logs (coupling_fit), not from a geometry
    own_law: np.ndarray | None = None  # (C, 4) leg-local a_e, a_r, b_e, b_r the estimate found beside it (a refit's start)

    @classmethod
    def none(cls, n_cyl: int) -> "Coupling":
        """Independent legs: no pull, heave-identified parameters used as they are."""
        return cls(np.zeros((n_cyl, n_cyl)), np.ones(n_cyl), "none (independent legs)", np.zeros((n_cyl, n_cyl)))


def leg_space_mass(cfg) -> np.ndarray:
    """M_L (6, 6) at home, kg: the top body's spatial inertia about the top-frame origin seen through the legs, plus M_A."""
    return rigid_body.leg_space_mass(Geometry.from_config(cfg), cfg.payload, cfg.sim.hydraulics.rod_mass_kg, np.zeros(6))


def gravity_stiffness(cfg) -> np.ndarray:
    """d(static leg forces)/d(strokes) at home, (6, 6) N/m, by central differences of 1 mm."""
    geom = Geometry.from_config(cfg)
    home = np.full(6, 0.5 * geom.stroke_m)
    out = np.empty((6, 6))
    for j in range(6):
        step = np.zeros(6)
        step[j] = 1e-3
        out[:, j] = (rigid_body.static_leg_forces_at_strokes(geom, cfg.payload, home + step)
                     - rigid_body.static_leg_forces_at_strokes(geom, cfg.payload, home - step)) / 2e-3
    return out


def from_config(cfg, cylinders: tuple[int, ...], source: str) -> Coupling:
    """Coupling of the logged cylinders (all six needed: with fewer, the others' accelerations are unknown)."""
    if tuple(sorted(cylinders)) != (1, 2, 3, 4, 5, 6):
        return Coupling.none(len(cylinders))
    mass = leg_space_mass(cfg)[np.ix_([c - 1 for c in cylinders], [c - 1 for c in cylinders])]
    diagonal = np.diag(mass)
    rho = mass / diagonal[:, None]
    np.fill_diagonal(rho, 0.0)
    gravity = gravity_stiffness(cfg) / diagonal[:, None]
    return Coupling(rho, mass.sum(axis=1) / diagonal, source, gravity, 0.5 * cfg.cylinders.stroke_m)


SMOOTH_TICKS = 11  # cubic Savitzky-Golay smoothing of the positions the pull is computed from (0.11 s at 100 Hz)
SMOOTH_ORDER = 3
# average acceleration over tick k from speeds at its ends: (x[k+2] - x[k+1] - x[k] + x[k-1]) / (2 dt^2)
STENCIL_OFFSETS = np.array([-1, 0, 1, 2])
STENCIL = np.array([1.0, -1.0, -1.0, 1.0]) / 2.0


def mean_tick_acceleration(pos: np.ndarray, dt: float) -> np.ndarray:
    """Average acceleration over each tick [t_k, t_k+1) of smoothed positions, (C, N), m/s^2.

    The raw second difference carries the LVDT noise of five legs into every leg's pull (in heave that noise,
    not the signal, dominated the windows); a cubic smoothing over 0.11 s keeps the platform's motion
    (its loop bandwidth is ~2 Hz) and removes most of it. acceleration_kernel gives the same filter as weights.
    """
    smooth = savgol_filter(pos, SMOOTH_TICKS, SMOOTH_ORDER, axis=1, mode="interp")
    acc = np.zeros_like(pos)
    for offset, weight in zip(STENCIL_OFFSETS, STENCIL):
        lo, hi = max(0, -offset + 1), pos.shape[1] - max(0, offset)
        acc[:, lo:hi] += weight * smooth[:, lo + offset:hi + offset]
    return acc / (dt * dt)


def acceleration_kernel(dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(offsets, weights): the interior of mean_tick_acceleration as weights on the raw samples around tick k."""
    half = SMOOTH_TICKS // 2
    smoothing = savgol_coeffs(SMOOTH_TICKS, SMOOTH_ORDER, use="dot")  # weights on samples m - half .. m + half
    weights = np.zeros(STENCIL_OFFSETS.max() - STENCIL_OFFSETS.min() + SMOOTH_TICKS)
    for offset, w in zip(STENCIL_OFFSETS, STENCIL):
        start = offset - STENCIL_OFFSETS.min()
        weights[start:start + SMOOTH_TICKS] += w * smoothing
    offsets = np.arange(len(weights)) + STENCIL_OFFSETS.min() - half
    return offsets, weights / (dt * dt)


def pull_series(coupling: Coupling, pos: np.ndarray, dt: float) -> np.ndarray:
    """sum_j rho_ij l_j'' + sum_j g_ij (l_j - mid) over each tick, (C, N), m/s^2: what the other legs take from leg i
    through the platform, and the extra weight a tilted or displaced platform puts on it (the valve null holds
    the weight at home)."""
    pull = coupling.rho @ mean_tick_acceleration(pos, dt)
    if coupling.gravity is not None:
        pull += coupling.gravity @ (pos - coupling.mid_stroke_m)
    if coupling.velocity is not None:
        pull += coupling.velocity @ velocity_products(mean_tick_velocity(pos, dt))
    if coupling.pose_inertia is not None:
        pull += coupling.pose_inertia @ acceleration_pose_products(mean_tick_acceleration(pos, dt), pos - coupling.mid_stroke_m)
    return pull


def acceleration_pose_products(acc: np.ndarray, stroke: np.ndarray) -> np.ndarray:
    """l_j'' (l_k - mid) for every j, k, (C C, N): the first-order change of the leg-space mass matrix with the pose
    (on a platform of 1 m legs M_L moves by about 5 % per 30 mm of heave)."""
    return (acc[:, None, :] * stroke[None, :, :]).reshape(acc.shape[0] * stroke.shape[0], -1)


def mean_tick_velocity(pos: np.ndarray, dt: float) -> np.ndarray:
    """Mean velocity over each tick [t_k, t_k+1) of the smoothed positions, (C, N), m/s (the last tick repeats)."""
    smooth = savgol_filter(pos, SMOOTH_TICKS, SMOOTH_ORDER, axis=1, mode="interp")
    vel = np.empty_like(smooth)
    vel[:, :-1] = np.diff(smooth, axis=1) / dt
    vel[:, -1] = vel[:, -2] if pos.shape[1] > 1 else 0.0
    return vel


def velocity_products(vel: np.ndarray) -> np.ndarray:
    """v_j v_k for j <= k, (C (C + 1) / 2, N), m^2/s^2: the platform's velocity terms in leg space (the legs'
    accelerations carry J' q' of the kinematics, and a real body its Coriolis and centripetal forces)."""
    j, k = np.triu_indices(vel.shape[0])
    return vel[j] * vel[k]


DEFAULT_CONFIG = "config/sim.toml"


def for_logs(ident, cfg=None, cfg_name: str = "") -> Coupling:
    """Coupling for the diagnosis: the given config, else the one embedded in the ident log, else the paper rig's.

    The geometry and payload fix rho; a log without them (a CSV from another tool) gets the paper rig of
    config/sim.toml, and Coupling.source says which was used (the report prints it).
    """
    from pathlib import Path

    from rig.config import ConfigError, load_config, parse_config

    if cfg is not None:
        return from_config(cfg, ident.cylinders, f"geometry and payload of {cfg_name or 'the given config'}")
    embedded = (ident.metadata or {}).get("config")
    if isinstance(embedded, dict):
        try:
            return from_config(parse_config("", ident.name, embedded), ident.cylinders,
                               f"geometry and payload recorded in {ident.name}")
        except (ConfigError, ValueError):
            pass  # an old or foreign config: fall back on the paper rig
    default = Path(__file__).resolve().parents[2] / DEFAULT_CONFIG
    return from_config(load_config(default), ident.cylinders,
                       f"{ident.name} records no rig geometry: paper rig of {DEFAULT_CONFIG} assumed")
