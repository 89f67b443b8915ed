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


@dataclass(frozen=True)
class Coupling:
    """rho (C, C), zero diagonal; heave_factor (C,): sum_j m_ij / m_ii; source: where the masses came from."""

    rho: np.ndarray
    heave_factor: np.ndarray
    source: str

    @classmethod
    def none(cls, n_cyl: int) -> "Coupling":
        """Independent legs: no pull, heave-identified parameters used as they are."""
        return cls(np.zeros((n_cyl, n_cyl)), np.ones(n_cyl), "none (independent legs)")


def skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def leg_space_mass(cfg) -> np.ndarray:
    """M_L (6, 6) at home, kg: the top body's spatial inertia about the top-frame origin seen through the legs, plus M_A."""
    from rig.kinematics import Geometry, leg_vectors

    geom = Geometry.from_config(cfg)
    legs, arms = leg_vectors(geom, np.zeros(6))
    units = legs / np.linalg.norm(legs, axis=1, keepdims=True)
    wrench = np.hstack([units, np.cross(arms, units)])  # leg speeds l' = A nu
    pay = cfg.payload
    mass, com = pay.mass_kg, skew(np.array([0.0, 0.0, pay.com_height_m]))
    body = np.zeros((6, 6))
    body[:3, :3] = mass * np.eye(3)
    body[3:, 3:] = np.diag(pay.inertia_kg_m2) - mass * com @ com
    body[3:, :3], body[:3, 3:] = mass * com, -mass * com
    inverse = np.linalg.inv(wrench)
    rods = np.asarray(cfg.sim.hydraulics.rod_mass_kg, float)
    return inverse.T @ body @ inverse + np.diag(rods)


def from_config(cfg, cylinders: tuple[int, ...], source: str) -> Coupling:
    """Coupling of the logged cylinders (all six needed: with fewer, the others' accelerations are unknown)."""
    if tuple(sorted(cylinders)) != (1, 2, 3, 4, 5, 6):
        return Coupling.none(len(cylinders))
    mass = leg_space_mass(cfg)[np.ix_([c - 1 for c in cylinders], [c - 1 for c in cylinders])]
    diagonal = np.diag(mass)
    rho = mass / diagonal[:, None]
    np.fill_diagonal(rho, 0.0)
    return Coupling(rho, mass.sum(axis=1) / diagonal, source)


def mean_tick_acceleration(pos: np.ndarray, dt: float) -> np.ndarray:
    """Average acceleration over each tick [t_k, t_k+1) from central-difference speeds at its ends, (C, N), m/s^2.

    Summed twice it telescopes back to positions, so the measurement noise it carries into a window stays at
    the position noise (no smoothing needed, and none that would blur a stick-slip of a neighbour).
    """
    speed = np.gradient(pos, dt, axis=1)
    acc = np.zeros_like(pos)
    acc[:, :-1] = np.diff(speed, axis=1) / dt
    return acc


def pull_series(coupling: Coupling, pos: np.ndarray, dt: float) -> np.ndarray:
    """sum_j rho_ij l_j'' over each tick, (C, N): the acceleration the other legs take from leg i through the platform."""
    return coupling.rho @ mean_tick_acceleration(pos, dt)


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
