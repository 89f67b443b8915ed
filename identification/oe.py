"""Default estimator 'oe': switched second-order output-error fit of the sampled P loop over the whole record.

For each cylinder the parameters (wn_e, zeta_e, wn_r, zeta_r, g_e, g_r) of rig.cylinder are
fitted with scipy.optimize.least_squares so that the simulated closed loop, driven by the recorded
reference with the log's Kp and command delay, reproduces the measured positions. Every residual
evaluation simulates the base parameters and the forward-difference perturbations in one compiled
batch (rig.cylinder.simulate_p_loop), so the Jacobian comes with it. Uncertainties: the Gauss-Newton
covariance s^2 (J^T J)^-1 per cylinder with s^2 from the residuals, inflated by the residuals'
correlation time (1 + 2 sum of their autocorrelation), since closed-loop filtered sensor noise is
not white.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from rig.cylinder import N_PARAMS, simulate_p_loop

LOWER = np.array([1.0, 0.05, 1.0, 0.05, -50.0, -50.0])
UPPER = np.array([100.0, 5.0, 100.0, 5.0, 50.0, 50.0])  # clip of the starting point
LOG_SCALED = np.array([True, True, True, True, False, False])
REL_STEP = 1e-6


@dataclass(frozen=True)
class OeProblem:
    """Arrays of one fit: the simulated span [start, end) and the residual span [score_from, end)."""

    ref: np.ndarray  # (c, n) reference over the simulated span
    pos: np.ndarray  # (c, n) measured positions over the simulated span
    u_before: np.ndarray | None  # (c, d) commands applied over the first d ticks
    kp: float
    dt: float | np.ndarray  # tick, or per-row durations when the loop skipped ticks
    delay: int
    score_from: int  # index into the span
    weight: np.ndarray | None = None  # (c, n) 1 where the position is a fresh sample, 0 where the board missed


@dataclass(frozen=True)
class OeFit:
    """Fitted parameters (c, 6), their standard deviations, the model response and the RMS misfit per cylinder."""

    params: np.ndarray
    stds: np.ndarray
    model_pos: np.ndarray  # (c, n)
    rms_m: np.ndarray
    evaluations: int


def problem_from_record(ref: np.ndarray, pos: np.ndarray, u: np.ndarray | None, kp: float, dt: float, delay: int,
                        start: int, score_from: int, end: int, valid: np.ndarray | None = None) -> OeProblem:
    """Cut (n, c) record arrays to the span and work out the commands pending at its start."""
    ref_s = np.ascontiguousarray(ref[start:end].T)
    pos_s = np.ascontiguousarray(pos[start:end].T)
    u_before = None
    if delay:
        idx = np.arange(start - delay, start)
        if u is not None and idx[0] >= 0:
            u_before = u[idx].T.copy()
        else:
            safe = np.clip(idx, 0, None)
            u_before = (kp * (ref[safe] - pos[safe])).T.copy()
    weight = None if valid is None else np.ascontiguousarray(valid[start:end].T, dtype=float)
    return OeProblem(ref_s, pos_s, u_before, kp, dt, delay, score_from - start, weight)


def simulate(problem: OeProblem, params: np.ndarray) -> np.ndarray:
    """Model positions (B, n) for params (B, 6), B a multiple of the cylinder count (cylinder-major repeats)."""
    cylinders = problem.ref.shape[0]
    repeats = params.shape[0] // cylinders
    ref = np.repeat(problem.ref, repeats, axis=0)
    y0 = np.repeat(problem.pos[:, 0], repeats)
    u_before = np.repeat(problem.u_before, repeats, axis=0) if problem.u_before is not None else None
    return simulate_p_loop(ref, params, problem.kp, problem.dt, problem.delay, y0, u_before)


def fit_oe(problem: OeProblem, init: np.ndarray, max_evaluations: int = 30) -> OeFit:
    """Least-squares fit of (c, 6) parameters starting from init (c, 6), one small problem per cylinder."""
    fits = [fit_one(problem, c, init[c], max_evaluations) for c in range(problem.ref.shape[0])]
    params = np.vstack([f[0] for f in fits])
    return OeFit(params, np.vstack([f[1] for f in fits]), np.vstack([f[2] for f in fits]),
                 np.array([f[3] for f in fits]), sum(f[4] for f in fits))


def fit_one(problem: OeProblem, c: int, init: np.ndarray, max_evaluations: int):
    """(params, stds, model, rms, evaluations) of cylinder column c."""
    one = OeProblem(problem.ref[c:c + 1], problem.pos[c:c + 1],
                    None if problem.u_before is None else problem.u_before[c:c + 1],
                    problem.kp, problem.dt, problem.delay, problem.score_from,
                    None if problem.weight is None else problem.weight[c:c + 1])
    params, stds, model, rms, evaluations = fit_shared(one, init, max_evaluations)
    return params, stds, model[0], rms, evaluations


def fit_shared(problem: OeProblem, init: np.ndarray, max_evaluations: int = 30, bias_per_record: bool = False):
    """(params, stds, model (R, n), rms, evaluations) of one parameter set shared by all R rows (records) of problem.

    params: (wn_e, zeta_e, wn_r, zeta_r, g_e, g_r); with bias_per_record (wn_e, zeta_e, wn_r, zeta_r, g_1..g_R),
    one bias g_j = g_e = g_r per record instead of one per direction (a load that changes with each record's pose).
    Levenberg-Marquardt (MINPACK) on x = (ln wn_e, ln zeta_e, ln wn_r, ln zeta_r, g_e, g_r): the logs
    keep wn and zeta positive without bounds, and MINPACK's own QR avoids LAPACK calls, which are
    slow when BLAS threads contend on a loaded machine.
    """
    records = problem.ref.shape[0]
    measured = problem.pos[:, problem.score_from:]
    weight = np.ones(measured.shape) if problem.weight is None else problem.weight[:, problem.score_from:]
    start = np.clip(init, LOWER, UPPER)
    log_scaled = LOG_SCALED
    if bias_per_record:
        start, log_scaled = np.r_[start[:4], np.zeros(records)], np.r_[LOG_SCALED[:4], np.zeros(records, bool)]
    x0 = to_search(start, log_scaled)
    n_search = len(x0)
    steps = np.where(log_scaled, REL_STEP, np.maximum(np.abs(x0) * REL_STEP, 1e-7))
    cache: dict[bytes, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def record_rows(x):
        """(R, 6) model parameters of every record at search point x."""
        p = from_search(x, log_scaled)
        if bias_per_record:
            return np.column_stack([np.tile(p[:4], (records, 1)), p[4:], p[4:]])
        return np.tile(p, (records, 1))

    def evaluate(x):
        key = x.tobytes()
        if key not in cache:
            # the base and the forward-difference perturbations in one batch, for every record
            batch = np.repeat(x[None, :], n_search + 1, axis=0)
            batch[1:] += np.diag(steps)
            trial = np.stack([record_rows(b) for b in batch], axis=1).reshape(-1, N_PARAMS)
            whole = simulate(problem, trial).reshape(records, n_search + 1, -1)
            sim = np.nan_to_num(whole[:, :, problem.score_from:], nan=1e3, posinf=1e3, neginf=-1e3)  # an unstable trial loop
            jac = (sim[:, 1:] - sim[:, :1]) * weight[:, None, :] / steps[None, :, None]
            cache.clear()
            cache[key] = (((sim[:, 0] - measured) * weight).ravel(), jac.transpose(0, 2, 1).reshape(-1, n_search), whole[:, 0])
        return cache[key]

    result = least_squares(lambda x: evaluate(x)[0], x0, jac=lambda x: evaluate(x)[1], method="lm",
                           x_scale="jac", max_nfev=max_evaluations, xtol=1e-7, ftol=1e-4, gtol=1e-9)
    residual, jac, model = evaluate(result.x)
    used = weight.ravel() > 0
    residual, jac = residual[used], jac[used]
    params = from_search(result.x, log_scaled)
    stds = parameter_std(residual, jac.T) * np.where(log_scaled, params, 1.0)  # d wn = wn d ln wn
    return params, stds, model, float(np.sqrt(np.mean(residual**2))), int(result.nfev)


def to_search(params: np.ndarray, log_scaled: np.ndarray = LOG_SCALED) -> np.ndarray:
    """The search vector: logarithms of the log-scaled parameters."""
    x = np.array(params, float)
    x[log_scaled] = np.log(x[log_scaled])
    return x


def from_search(x: np.ndarray, log_scaled: np.ndarray = LOG_SCALED) -> np.ndarray:
    """The parameters of a search vector (inverse of to_search)."""
    params = np.array(x, float)
    params[log_scaled] = np.exp(np.clip(params[log_scaled], -20, 20))
    return params


def parameter_std(residual: np.ndarray, jac_rows: np.ndarray) -> np.ndarray:
    """Standard deviations from the Gauss-Newton covariance, inflated for correlated residuals."""
    m, p = len(residual), jac_rows.shape[0]
    s2 = float(residual @ residual) / max(m - p, 1)
    info = jac_rows @ jac_rows.T
    try:
        cov = np.linalg.inv(info) * s2 * correlation_time(residual)
    except np.linalg.LinAlgError:
        return np.full(p, np.inf)
    return np.sqrt(np.clip(np.diag(cov), 0, None))


def correlation_time(residual: np.ndarray, max_lag: int = 200) -> float:
    """1 + 2 * sum of the residual autocorrelation up to its first zero crossing (>= 1)."""
    r = residual - residual.mean()
    n = len(r)
    spec = np.fft.rfft(r, 2 * n)
    acf = np.fft.irfft(np.abs(spec) ** 2)[:min(max_lag, n)]
    if acf[0] <= 0:
        return 1.0
    acf = acf / acf[0]
    below = np.flatnonzero(acf[1:] <= 0)
    stop = below[0] + 1 if len(below) else len(acf)
    return max(1.0, 1.0 + 2.0 * float(acf[1:stop].sum()))
