"""Bounded Levenberg-Marquardt fit of nominal + effect parameters, every cylinder at once (independent rows)."""
from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from identification.diagnosis.model import (
    NOMINAL_LOWER, NOMINAL_SCALE, NOMINAL_UPPER, Candidate, WindowSet, simulate,
)

HORIZON_STEP = 2  # residuals use every 2nd step of each window: half the work, same information


@dataclass
class FitResult:
    """Fitted parameters and window residual RMS per cylinder."""

    candidate: Candidate | None
    theta: np.ndarray  # (C, N_NOM + k)
    rms: np.ndarray  # (C,) m on the fit windows
    n_points: int  # residuals per cylinder


def residuals(ws: WindowSet, theta: np.ndarray, candidate: Candidate | None) -> np.ndarray:
    pred = simulate(ws, theta, candidate)
    return (pred - ws.y)[:, :, ::HORIZON_STEP].reshape(theta.shape[0], -1)


def bounds(candidate: Candidate | None, n_cyl: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    lower, upper, scale = NOMINAL_LOWER, NOMINAL_UPPER, NOMINAL_SCALE
    if candidate is not None:
        lo, hi = np.array(candidate.lower), np.array(candidate.upper)
        lower, upper = np.r_[lower, lo], np.r_[upper, hi]
        scale = np.r_[scale, np.maximum(np.abs(hi - lo) * 0.05, 1e-4)]
    return (np.tile(lower, (n_cyl, 1)), np.tile(upper, (n_cyl, 1)), scale)


def fit(ws: WindowSet, nominal: np.ndarray, candidate: Candidate | None, iterations: int = 12,
        held: tuple[int, ...] = (), also_from: tuple[np.ndarray, ...] = ()) -> FitResult:
    """Fit nominal parameters (start `nominal`, (C, N_NOM)) jointly with the candidate's, per cylinder.

    Columns in `held` keep their start values. The candidate's grid is tried on `nominal` and on every row set
    of `also_from` (e.g. the refit nominal): non-smooth effects have local minima, and a start biased by the
    effect can sit in the wrong one.
    """
    n_cyl = nominal.shape[0]
    lower, upper, scale = bounds(candidate, n_cyl)
    theta = nominal.copy() if candidate is None else grid_start(ws, (nominal, *also_from), candidate)
    theta = np.clip(theta, lower, upper)
    free = [j for j in range(theta.shape[1]) if j not in held]
    theta = levenberg_marquardt(ws, theta, candidate, lower, upper, scale, iterations, free)
    r = residuals(ws, theta, candidate)
    return FitResult(candidate, theta, np.sqrt(np.mean(r**2, axis=1)), r.shape[1])


def refine(ws: WindowSet, result: FitResult, iterations: int, held: tuple[int, ...] = (),
           rows: np.ndarray | None = None, also_from: tuple[np.ndarray, ...] = (), trial_iterations: int = 8) -> FitResult:
    """Continue a fit's Levenberg-Marquardt from where it stopped (its iteration budget, not convergence), on the
    cylinders `rows` only (all by default; the others keep their fit). With other start points (`also_from`, (C, N)
    like its theta) each start first gets trial_iterations, and per cylinder the best of them goes on."""
    rows = np.arange(result.theta.shape[0]) if rows is None else np.asarray(rows)
    part = ws.of_cylinders(rows)
    lower, upper, scale = bounds(result.candidate, rows.size)
    free = [j for j in range(result.theta.shape[1]) if j not in held]

    def run(theta: np.ndarray, budget: int) -> tuple[np.ndarray, np.ndarray]:
        theta = levenberg_marquardt(part, np.clip(theta, lower, upper), result.candidate, lower, upper, scale, budget, free)
        return theta, np.mean(residuals(part, theta, result.candidate) ** 2, axis=1)

    best, best_cost = result.theta[rows].copy(), np.full(rows.size, np.inf)
    if also_from:
        for start in (result.theta, *also_from):
            trial, cost = run(start[rows], trial_iterations)
            better = cost < best_cost
            best[better], best_cost[better] = trial[better], cost[better]
    best, cost = run(best, iterations)
    theta, rms = result.theta.copy(), result.rms.copy()
    theta[rows], rms[rows] = best, np.sqrt(cost)
    return FitResult(result.candidate, theta, rms, result.n_points)


def grid_start(ws: WindowSet, bases: tuple[np.ndarray, ...], candidate: Candidate) -> np.ndarray:
    """Best start per cylinder over the candidate's grid on each base (nominal held): non-smooth effects need one."""
    best_cost = np.full(bases[0].shape[0], np.inf)
    best = None
    distinct = [b for i, b in enumerate(bases) if not any(np.array_equal(b, a) for a in bases[:i])]
    for nominal, point in itertools.product(distinct, candidate.start_points()):
        theta = np.c_[nominal, np.tile(point, (nominal.shape[0], 1))]
        cost = np.sum(residuals(ws, theta, candidate) ** 2, axis=1)
        if best is None:
            best = theta.copy()
        better = cost < best_cost
        best[better], best_cost[better] = theta[better], cost[better]
    return best


def levenberg_marquardt(ws, theta, candidate, lower, upper, scale, iterations, free):
    """Projected LM with forward-difference Jacobians; one simulation per parameter serves all cylinders."""
    r = residuals(ws, theta, candidate)
    cost = np.sum(r**2, axis=1)
    damping = np.full(theta.shape[0], 1e-2)
    n_par = len(free)
    for _ in range(iterations):
        jac = np.empty(r.shape + (n_par,))
        for col, j in enumerate(free):
            step = 1e-3 * scale[j]
            probe = theta.copy()
            sign = np.where(probe[:, j] + step > upper[:, j], -1.0, 1.0)
            probe[:, j] += sign * step
            jac[:, :, col] = (residuals(ws, probe, candidate) - r) / (sign * step)[:, None]
        jtj = np.einsum("cnp,cnq->cpq", jac, jac)
        grad = np.einsum("cnp,cn->cp", jac, r)
        diag = np.einsum("cpp->cp", jtj) + 1e-12
        system = jtj + damping[:, None, None] * np.einsum("cp,pq->cpq", diag, np.eye(n_par))
        delta = -np.linalg.solve(system, grad[:, :, None])[:, :, 0]
        trial = theta.copy()
        trial[:, free] = np.clip(theta[:, free] + delta, lower[:, free], upper[:, free])
        r_trial = residuals(ws, trial, candidate)
        cost_trial = np.sum(r_trial**2, axis=1)
        better = cost_trial < cost
        theta[better], r[better], cost_old = trial[better], r_trial[better], cost.copy()
        cost[better] = cost_trial[better]
        damping = np.where(better, damping / 3, damping * 4)
        if np.all((cost_old - cost) <= 1e-5 * cost_old) and np.all(damping < 1):
            break
    return theta
