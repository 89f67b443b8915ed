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

from scipy.signal import butter, sosfiltfilt

from identification.diagnosis.coupling import (Coupling, acceleration_pose_products, mean_tick_acceleration,
                                                mean_tick_velocity, pull_series, velocity_products)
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


# --- the leg-space coupling itself, estimated -------------------------------------------------------------
# Row i of M_L l'' = F + dG/dl (l - mid), divided by m_ii, with the others' accelerations and every leg's
# stroke as regressors beside the leg's own force law:
#     l_i'' = a_e u+ + a_r u- - b_e l'+ - b_r l'- + c - sum_{j != i} rho_ij l_j'' - sum_j g_ij (l_j - mid)
# rho_ij = m_ij / m_ii (the normalised leg-space mass matrix) and g_ij (the gravity stiffness over m_ii) are
# linear in the data, so one least-squares problem per leg gives them, pulled towards a prior (the config's
# kinematics, else none) where the data say little. Velocity and acceleration are tick means of the
# smoothed positions, so the model holds over each tick as the diagnosis' windows integrate it.
N_OWN = 5
# A geometry's pattern whose residual is within 2x the free estimate's is kept (the prior holds): band-limited, the
# free estimate also fits the pose dependence the pattern carries exactly, so the project's own paper-rig sim reads
# 1.42 (delay case, short logs), while the foreign stand-in's other layout and payload read 40-50.
PATTERN_AGREES = 2.0
COUPLED_SHARE = 0.6  # the others' accelerations and strokes, in step, explain this share of what they leave shifted out of
# step (coupling_fit.chance_residual_ss): coupled (a rigid platform: > 0.98; independent legs with an own misfit: < 0.4)
PRIOR_WEIGHT = 1e-3  # ridge towards the prior, relative to each coupling column's energy


@dataclass(frozen=True)
class MatrixEstimate:
    """The coupling the logs support: rho (C, C) zero diagonal, gravity (C, C) 1/s^2, and how sure."""

    rho: np.ndarray
    gravity: np.ndarray
    rss_own: float  # residual sum of squares of the legs' own force laws alone, (m/s^2)^2
    rss_coupled: float  # ... with the coupling terms
    n_samples: int
    explained_share: float  # median over the legs: share of what the others' accelerations and strokes leave shifted out
    # of step that they explain in step (0: independent legs; a rigid platform over legs of similar mass: 0.98 and more)
    separable: np.ndarray  # (C,) per leg: share of the others' accelerations not explained by its own motion
    own_law: np.ndarray  # (C, 5) per leg: a_e, a_r, b_e, b_r (leg-local, with the coupling), constant
    velocity: np.ndarray  # (C, C (C + 1) / 2) weights of the velocity products (coupling.velocity_products)
    pose_inertia: np.ndarray  # (C, C C) weights of the acceleration-stroke products (coupling.acceleration_pose_products)
    pattern_fit_ratio: float = 1.0  # median over the legs: residual with the given pattern's pull / with the estimated
    # accelerations and strokes terms (1: the pattern fits as well as the estimate)
    rss_by_leg: np.ndarray | None = None  # (C,) each leg's share of rss_coupled, (m/s^2)^2

    @property
    def significant(self) -> bool:
        return self.explained_share >= COUPLED_SHARE


MOTION_THRESHOLD_M_PER_S = 1e-3  # the engine's 'motion' direction rule: the velocity's sign beyond this, else the command's


EDGE_TICKS = 10  # the smoothing's ends
BAND_HZ = 6.0  # the regression's band: the platform's motion (loop bandwidth ~2 Hz, test signals to ~4 Hz) lies below it
BAND_ORDER = 4
BAND_SETTLE_TICKS = 25  # the band filter's ends, trimmed after filtering


def in_band(series: np.ndarray, rate_hz: float) -> np.ndarray:
    """The regression's view of a (..., N) series: the smoothing's ends cut, zero-phase low-pass below BAND_HZ, ends cut.

    Every column of the regression (target and regressors alike) goes through the same linear filter, so the
    relation between them, linear in its coefficients, holds unchanged; what the filter takes away is the
    band above the platform's motion, where the acceleration noise of white position noise (rising as f^4)
    lives. Unfiltered, that noise sits in every other leg's acceleration and pulled the estimated coupling
    ~20 % short (errors in the regressors), and it hid the one tick between the timing conventions."""
    series = series[..., EDGE_TICKS:series.shape[-1] - EDGE_TICKS]
    cutoff = min(BAND_HZ, 0.4 * rate_hz)
    if series.shape[-1] <= 6 * BAND_SETTLE_TICKS:
        return series
    sos = butter(BAND_ORDER, cutoff, fs=rate_hz, output="sos")
    return sosfiltfilt(sos, series, axis=-1)[..., BAND_SETTLE_TICKS:-BAND_SETTLE_TICKS]


def regression_blocks(log: LogArrays, mid_m: float, own_effects: bool = False):
    """Per log: own features (C, M, 5, more with own_effects), the coupling's regressors (M, K) shared by the legs,
    target (C, M), in band.

    Regressors, in the order of the estimate's blocks: the legs' accelerations (C), strokes (C), velocity products
    (C (C + 1) / 2) and acceleration-stroke products (C C), each negated (the pull is subtracted). Each column is
    formed tick by tick from the tick means, then band-limited (in_band). own_effects: the leg's own features get
    the shapes of its own effects (own_effect_features)."""
    acc = mean_tick_acceleration(log.pos, log.dt)
    vel = mean_tick_velocity(log.pos, log.dt)
    u = log.applied_u()
    up = expanding_by_motion(u, vel)
    extra = own_effect_features(u, vel) if own_effects else []
    own = np.stack([u * up, u * ~up, -vel * up, -vel * ~up, np.ones_like(u)] + extra, axis=-1)
    stroke = log.pos - mid_m
    cross = -np.vstack([acc, stroke, velocity_products(vel), acceleration_pose_products(acc, stroke)])
    own = np.moveaxis(in_band(np.moveaxis(own, 1, -1), log.rate_hz), -1, 1)
    return own, in_band(cross, log.rate_hz).T, in_band(acc, log.rate_hz)


def expanding_by_motion(u: np.ndarray, vel: np.ndarray) -> np.ndarray:
    """The engine's 'motion' direction rule tick by tick: expanding by the velocity beyond the threshold, else by the
    command's sign."""
    return (vel > MOTION_THRESHOLD_M_PER_S) | ((np.abs(vel) <= MOTION_THRESHOLD_M_PER_S) & (u >= 0))


OWN_LAG_TICKS = 4  # a leg's own command this far back (40 ms: the spools, oil lags and delays of the vocabulary)
COULOMB_VELOCITY_M_PER_S = 0.005  # the smooth sign of the velocity that stands for a leg's friction
DEADBAND_COMMAND_V = 0.02  # the smooth sign of the command that stands for a valve's dead-band


def own_effect_features(u: np.ndarray, vel: np.ndarray) -> list[np.ndarray]:
    """The shapes of a leg's own effects, linear in their size: the command 1..OWN_LAG_TICKS ticks back (the first
    sample held at each log's start), a Coulomb force and a dead-band's step.

    An effect on one leg is then that leg's own law's, not the pull's: without them the leg's regression row took
    the effect into its coupling terms (the others follow similar references, so their motion stands in for the
    leg's own) and the candidates were left to fight a pull fitted around it (a spool or a delay on one leg of a
    platform shrank by 20-30 %, read as compressibility). Not the velocity's past: its difference with the present
    is the acceleration, the regression's target."""
    columns = []
    for lag in range(1, OWN_LAG_TICKS + 1):
        late = np.empty_like(u)
        late[:, lag:], late[:, :lag] = u[:, :-lag], u[:, :1]
        columns.append(late)
    return columns + [-np.tanh(vel / COULOMB_VELOCITY_M_PER_S), np.tanh(u / DEADBAND_COMMAND_V)]


def estimate_matrix(logs: list[LogArrays], prior: Coupling, pattern: Coupling | None = None,
                    own_effects: bool = False) -> MatrixEstimate:
    """The coupling terms per leg by least squares, ridge-pulled towards the prior's (zero where it has none).

    pattern: a coupling from a geometry to hold against the estimate (prior_fit_ratio). own_effects: the legs' own
    effect shapes beside their laws (own_effect_features); not where the regression decides the command timing,
    which a lagged command would absorb."""
    n_leg = prior.rho.shape[0]
    blocks = [regression_blocks(log, prior.mid_stroke_m, own_effects) for log in logs]
    n_own = blocks[0][0].shape[-1]
    pulls = None if pattern is None else np.hstack([in_band(pull_series(pattern, log.pos, log.dt), log.rate_hz) for log in logs])
    pattern_ratio = np.ones(n_leg)
    sizes = (n_leg, n_leg, n_leg * (n_leg + 1) // 2, n_leg * n_leg)
    priors = [prior.rho, prior.gravity, prior.velocity, prior.pose_inertia]
    priors = [np.zeros((n_leg, k)) if p is None else p for p, k in zip(priors, sizes)]
    prior_all = np.hstack(priors)
    found = np.zeros((n_leg, sum(sizes)))
    own_law = np.zeros((n_leg, N_OWN))
    rss_own = rss_coupled = 0.0
    separable, explained, rss_leg = np.zeros(n_leg), np.zeros(n_leg), np.zeros(n_leg)
    n_total = 0
    cross_all = np.vstack([b[1] for b in blocks])
    for i in range(n_leg):
        own = np.vstack([b[0][i] for b in blocks])
        cross = np.delete(cross_all, i, axis=1)  # the leg's own acceleration is the target
        target = np.concatenate([b[2][i] for b in blocks])
        theta, rss_c = ridge_towards(np.hstack([own, cross]), target, n_own, np.delete(prior_all[i], i))
        own_only, *_ = np.linalg.lstsq(own, target, rcond=None)
        rss_i = float(np.sum((target - own @ own_only) ** 2))
        rss_own += rss_i
        rss_pair = residual_ss(np.hstack([own, cross[:, :2 * n_leg - 1]]), target)
        explained[i] = 1.0 - rss_pair / max(chance_residual_ss(own, cross[:, :2 * n_leg - 1], target, n_leg - 1 + i), 1e-300)
        if pulls is not None:
            pattern_ratio[i] = residual_ss(own, target + pulls[i]) / max(rss_pair, 1e-300)
        rss_coupled += rss_c
        rss_leg[i] = rss_c
        own_law[i] = own_law_of(theta[:n_own])
        found[i] = np.insert(theta[n_own:], i, 0.0)
        separable[i] = unexplained_share(own, cross[:, :n_leg - 1])
        n_total += target.size
    rho, gravity, velocity, pose_inertia = np.split(found, np.cumsum(sizes)[:-1], axis=1)
    return MatrixEstimate(rho, gravity, rss_own, rss_coupled, n_total, float(np.median(explained)), separable, own_law, velocity,
                          pose_inertia, float(np.median(pattern_ratio)), rss_leg)


def own_law_of(coefficients: np.ndarray) -> np.ndarray:
    """a_e, a_r, b_e, b_r, c of a leg's own features: the lagged command terms added at their steady gain."""
    law = coefficients[:N_OWN].copy()
    law[:2] += coefficients[N_OWN:N_OWN + OWN_LAG_TICKS].sum()
    return law


CHANCE_SHIFTS_TICKS = (97, 151, 211, 293, 389)  # the other legs' motion shifted in time by these: in step by chance only


def chance_residual_ss(own: np.ndarray, others: np.ndarray, target: np.ndarray, own_stroke: int) -> float:
    """What the other legs' accelerations and strokes leave of a leg's acceleration when shifted out of step with it.

    An identification signal repeats a few harmonics on every leg, so any ten of its signals fit much of what a
    leg's own law misses (a delay, an effect: 30-80 % on independent legs), aligned or not. The pull of a platform
    is there only in step; the smallest residual over a few shifts is the chance level to measure it against. The
    shifts are primes, so a periodic signal is put back in step by none of them unless its period is one of them
    in ticks (a few ticks off already leaves a rigid platform's pull far from fitted: 30 ms is 40 deg at 4 Hz).
    Column own_stroke (the leg's own stroke) stays in step: it is the leg's own position."""
    moved = [k for k in range(others.shape[1]) if k != own_stroke]
    left = []
    for shift in CHANCE_SHIFTS_TICKS:
        shifted = others.copy()
        shifted[:, moved] = np.roll(others[:, moved], shift % max(len(target), 1), axis=0)
        left.append(residual_ss(np.hstack([own, shifted]), target))
    return float(min(left))


def ridge_towards(design: np.ndarray, target: np.ndarray, n_free: int, prior: np.ndarray) -> tuple[np.ndarray, float]:
    """Least squares with the columns after n_free pulled weakly towards prior; (theta, residual sum of squares)."""
    energy = np.sum(design[:, n_free:] ** 2, axis=0)
    weight = np.sqrt(PRIOR_WEIGHT * energy + 1e-12)
    rows = np.zeros((prior.size, design.shape[1]))
    rows[:, n_free:] = np.diag(weight)
    theta, *_ = np.linalg.lstsq(np.vstack([design, rows]), np.concatenate([target, weight * prior]), rcond=None)
    return theta, float(np.sum((target - design @ theta) ** 2))


def residual_ss(design: np.ndarray, target: np.ndarray) -> float:
    """Residual sum of squares of the plain least-squares fit."""
    theta, *_ = np.linalg.lstsq(design, target, rcond=None)
    return float(np.sum((target - design @ theta) ** 2))


def unexplained_share(own: np.ndarray, others: np.ndarray) -> float:
    """Smallest share (over the other legs) of an other leg's acceleration that the leg's own features leave."""
    coef, *_ = np.linalg.lstsq(own, others, rcond=None)
    left = np.sum((others - own @ coef) ** 2, axis=0) / np.maximum(np.sum(others**2, axis=0), 1e-300)
    return float(np.min(left))


def coupling_estimate(logs: list[LogArrays], paper: Coupling, own_effects: bool = False) -> tuple[Coupling, dict, MatrixEstimate]:
    """estimated_coupling with the regression it came from (its residual times the logs' convention)."""
    est = estimate_matrix(logs, Coupling.none(paper.rho.shape[0]), paper, own_effects)
    coupling, report = coupling_from_estimate(est, paper)
    return coupling, report, est


def coupling_from_estimate(est: MatrixEstimate, paper: Coupling) -> tuple[Coupling, dict]:
    """The coupling the estimate supports and the report's `coupling` object."""
    scale = pattern_scale(est.rho, paper.rho)
    report = {"measured_scale": round(scale, 3), "separable_share": round(float(np.min(est.separable)), 3),
              "explained_share": round(est.explained_share, 3)}
    if np.min(est.separable) < SEPARABLE_SHARE:
        note = (f"the logs cannot tell the coupling (legs moving alike, separable share {np.min(est.separable):.2f}): "
                f"{paper.source}")
        return replace(paper, source=note), {"scale": 1.0, "payload_kg": None, "source": "assumed", **report, "note": note}
    if not est.significant:
        note = (f"independent legs: the other legs' accelerations and strokes, in step, explain {100 * est.explained_share:.0f} % "
                f"of what they leave of each leg's own force law's residual shifted out of step (median; coupled from "
                f"{100 * COUPLED_SHARE:.0f} %)")
        return replace(Coupling.none(paper.rho.shape[0]), source=note), {"scale": 0.0, "payload_kg": None,
                                                                          "source": "inferred", **report, "note": note}
    report["pattern_fit_ratio"] = round(est.pattern_fit_ratio, 3)
    if est.pattern_fit_ratio <= PATTERN_AGREES:
        note = (f"the data agree with the paper rig's coupling (its pull fits within {100 * (est.pattern_fit_ratio - 1):.0f} "
                f"% of the estimated one's residual): {paper.source}, used as it is")
        return replace(paper, source=note), {"scale": 1.0, "payload_kg": None, "source": "inferred", **report, "note": note}
    coupling = Coupling(est.rho, 1.0 + est.rho.sum(axis=1), "", est.gravity, paper.mid_stroke_m, est.velocity,
                        est.pose_inertia, estimated=True, own_law=est.own_law[:, :4].copy())
    note = (f"leg-space coupling estimated from the logs (in step, the others' motion explains {100 * est.explained_share:.0f} % of "
            f"what it leaves out of step; rho up to {np.abs(est.rho).max():.2f}, heave factors "
            f"{coupling.heave_factor.min():.2f}-{coupling.heave_factor.max():.2f}; the paper rig's pattern fits it at "
            f"scale {scale:.2f})")
    matrix = {"rho": np.round(est.rho, 4).tolist(), "gravity_per_s2": np.round(est.gravity, 3).tolist(),
              "heave_factor": np.round(coupling.heave_factor, 4).tolist()}
    return replace(coupling, source=note), {"scale": round(scale, 3), "payload_kg": None, "source": "inferred", **report,
                                            "note": note, "matrix": matrix}


def pattern_scale(rho: np.ndarray, pattern: np.ndarray) -> float:
    """Least-squares scale of a pattern in an estimated rho (0: nothing of it, 1: the pattern as it is)."""
    norm = float(np.sum(pattern**2))
    return float(np.sum(rho * pattern) / norm) if norm > 0 else 0.0
