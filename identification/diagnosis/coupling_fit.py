"""How strongly the legs pull on each other, measured: the scale of a coupling pattern that the logs support.

Each leg's acceleration is regressed on its own force law (command and velocity per direction, a
constant) and the pull of the other legs through the platform in the given pattern
(coupling.pull_series: rho_ij l_j'' plus the gravity stiffness), one scale s shared by the legs:

    l_i'' = a_e,i u+ + a_r,i u- - b_e,i l'+ - b_r,i l'- + c_i - s P_i

s = 0: independent legs (a test stand of single cylinders); s = 1: the pattern as it is; other values
a lighter or heavier platform of a similar layout. It needs runs where the legs move differently (in
pure heave the pull is every leg's own acceleration times a constant and s is not separable from a_d).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from identification.diagnosis.coupling import Coupling, mean_tick_acceleration, pull_series
from identification.diagnosis.data import LogArrays
from identification.diagnosis.windows import smoothed_velocity

INDEPENDENT_BELOW = 0.25  # a measured scale under this: the legs are taken as independent
SEPARABLE_SHARE = 0.15  # the pull must vary apart from each leg's own motion by this share to be measured
SCALE_BOUNDS = (0.0, 3.0)


@dataclass(frozen=True)
class ScaleEstimate:
    scale: float | None  # None: the logs cannot tell (heave only, too little motion)
    separable_share: float  # how much of the pull is not explained by each leg's own acceleration (0..1)


def measure_scale(logs: list[LogArrays], pattern: Coupling) -> ScaleEstimate:
    """The coupling scale the logs support for this pattern (least squares, every leg at once)."""
    if not np.any(pattern.rho):
        return ScaleEstimate(None, 0.0)
    blocks = [leg_rows(log, pattern) for log in logs]
    n_leg = pattern.rho.shape[0]
    rows, targets, pulls, legs = (np.concatenate([b[k] for b in blocks]) for k in range(4))
    design = np.zeros((len(targets), 5 * n_leg + 1))
    for i in range(n_leg):
        mine = legs == i
        design[np.ix_(mine, range(5 * i, 5 * i + 5))] = rows[mine]
    design[:, -1] = -pulls
    share = separable_share(rows, pulls, legs, n_leg)
    if share < SEPARABLE_SHARE:
        return ScaleEstimate(None, share)
    solution, *_ = np.linalg.lstsq(design, targets, rcond=None)
    return ScaleEstimate(float(np.clip(solution[-1], *SCALE_BOUNDS)), share)


def leg_rows(log: LogArrays, pattern: Coupling):
    """(features (M, 5), acceleration (M,), pull (M,), leg index (M,)) of one log, every leg stacked."""
    acc = mean_tick_acceleration(log.pos, log.dt)
    vel = smoothed_velocity(log.pos, log.dt)
    u = log.applied_u()
    pull = pull_series(pattern, log.pos, log.dt)
    keep = slice(10, log.n - 10)  # the smoothing's ends
    feats, targets, pulls, legs = [], [], [], []
    for i in range(log.pos.shape[0]):
        up = vel[i, keep] > 0
        f = np.column_stack([u[i, keep] * up, u[i, keep] * ~up, -vel[i, keep] * up, -vel[i, keep] * ~up,
                             np.ones(up.size)])
        feats.append(f)
        targets.append(acc[i, keep])
        pulls.append(pull[i, keep])
        legs.append(np.full(up.size, i))
    return np.vstack(feats), np.concatenate(targets), np.concatenate(pulls), np.concatenate(legs)


def separable_share(rows: np.ndarray, pulls: np.ndarray, legs: np.ndarray, n_leg: int) -> float:
    """1 - R^2 of the pull on each leg's own force-law features: 0 when the pull moves with the leg alone."""
    left = 0.0
    total = float(np.sum(pulls**2)) or 1.0
    for i in range(n_leg):
        mine = legs == i
        coef, *_ = np.linalg.lstsq(rows[mine], pulls[mine], rcond=None)
        left += float(np.sum((pulls[mine] - rows[mine] @ coef) ** 2))
    return left / total


def scaled(pattern: Coupling, scale: float, source: str) -> Coupling:
    """The pattern's pull and gravity times scale; the heave factor of the scaled platform."""
    if scale < INDEPENDENT_BELOW:
        return replace(Coupling.none(pattern.rho.shape[0]), source=source)
    gravity = None if pattern.gravity is None else scale * pattern.gravity
    return replace(pattern, rho=scale * pattern.rho, heave_factor=1.0 + scale * (pattern.heave_factor - 1.0),
                   gravity=gravity, source=source)
