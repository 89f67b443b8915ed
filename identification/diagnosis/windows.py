"""Cut logs into multi-step-ahead prediction windows restarted from measured states; the noise floor they imply."""
from __future__ import annotations

import numpy as np
from scipy.signal import savgol_filter

from identification.diagnosis.data import LogArrays
from identification.diagnosis.coupling import Coupling, acceleration_kernel, pull_series
from identification.diagnosis.model import WindowSet

START_HALF = 4  # start state: local cubic over the 9 ticks centred on the start (a causal fit is biased by jerk)
START_ORDER = 3
BURN_IN_TICKS = 80  # model.WindowSet.burn_*: 0.8 s before each window, for where the rod sits in a sensor's play


def start_filters(dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weights giving position, velocity and acceleration at the centre of 2 * START_HALF + 1 samples (local cubic)."""
    tau = np.arange(-START_HALF, START_HALF + 1) * dt
    pinv = np.linalg.pinv(np.vander(tau, START_ORDER + 1, increasing=True))
    return pinv[0], pinv[1], 2.0 * pinv[2]


def smoothed_velocity(pos: np.ndarray, dt: float) -> np.ndarray:
    """Centred Savitzky-Golay velocity, for labelling direction and regime only."""
    return savgol_filter(pos, 11, 2, deriv=1, delta=dt, axis=-1, mode="interp")


def build_windows(logs: list[LogArrays], horizon: int, stride: int, coupling: Coupling | None = None) -> WindowSet:
    """Windows of `horizon` ticks every `stride` ticks in each log, never crossing a log boundary."""
    dt = logs[0].dt
    coupling = coupling or Coupling.none(logs[0].pos.shape[0])
    w_x, w_v, w_a = start_filters(dt)
    parts = {k: [] for k in ("index", "x0", "v0", "a0", "y", "vel", "log", "v_series", "last_dir", "pull", "b_index", "b_x0", "b_v0", "b_ahead", "b_ok")}
    u_all, seg_start, offset = [], [], 0
    for number, log in enumerate(logs):
        starts = np.arange(START_HALF, log.n - horizon - 1, stride)
        steps = np.arange(horizon)
        history = starts[:, None] + np.arange(-START_HALF, START_HALF + 1)[None, :]
        parts["x0"].append(log.pos[:, history] @ w_x)
        parts["v0"].append(log.pos[:, history] @ w_v)
        parts["a0"].append(log.pos[:, history] @ w_a)
        burn_starts = np.maximum(starts - BURN_IN_TICKS, START_HALF)
        burn_history = burn_starts[:, None] + np.arange(-START_HALF, START_HALF + 1)[None, :]
        # a window without its burn-in (b_ok False) never uses it: only keep its indices inside this log (a short one)
        burn_ticks = np.minimum(burn_starts[:, None] + np.arange(BURN_IN_TICKS)[None, :], log.n - 1)
        parts["b_index"].append(offset + burn_ticks)
        parts["b_x0"].append(log.pos[:, burn_history] @ w_x)
        parts["b_v0"].append(log.pos[:, burn_history] @ w_v)
        parts["b_ahead"].append(log.pos[:, burn_starts[:, None] + np.arange(1, 5)[None, :]])
        parts["b_ok"].append(starts - BURN_IN_TICKS >= START_HALF)
        parts["index"].append(offset + starts[:, None] + steps[None, :])
        parts["y"].append(log.pos[:, starts[:, None] + steps[None, :] + 1])
        velocity = smoothed_velocity(log.pos, dt)
        parts["vel"].append(velocity[:, starts[:, None] + steps[None, :] + 1])
        parts["v_series"].append(velocity)
        parts["pull"].append(pull_series(coupling, log.pos, dt))
        parts["last_dir"].append(last_clear_direction(velocity))
        parts["log"].append(np.full(len(starts), number))
        u_all.append(log.applied_u())
        seg_start.append(np.full(log.n, offset))
        offset += log.n
    return WindowSet(dt=dt, horizon=horizon, index=np.concatenate(parts["index"]),
                     segment_start=np.concatenate(seg_start), u_applied=np.concatenate(u_all, axis=1),
                     x0=np.concatenate(parts["x0"], axis=1), v0=np.concatenate(parts["v0"], axis=1),
                     a0=np.concatenate(parts["a0"], axis=1),
                     y=np.concatenate(parts["y"], axis=1), velocity=np.concatenate(parts["vel"], axis=1),
                     log_of_window=np.concatenate(parts["log"]), v_series=np.concatenate(parts["v_series"], axis=1),
                     pull=np.concatenate(parts["pull"], axis=1),
                     burn_index=np.concatenate(parts["b_index"]), burn_x0=np.concatenate(parts["b_x0"], axis=1),
                     burn_v0=np.concatenate(parts["b_v0"], axis=1), burn_ahead=np.concatenate(parts["b_ahead"], axis=1),
                     burn_ok=np.concatenate(parts["b_ok"]),
                     last_direction=np.concatenate(parts["last_dir"], axis=1))


def last_clear_direction(velocity: np.ndarray, threshold_m_per_s: float = 0.003) -> np.ndarray:
    """Sign of the most recent velocity beyond the threshold, carried forward (0 before the first)."""
    clear = np.abs(velocity) > threshold_m_per_s
    ticks = np.arange(velocity.shape[1])[None, :]
    last = np.maximum.accumulate(np.where(clear, ticks, -1), axis=1)
    signs = np.take_along_axis(np.sign(velocity), np.maximum(last, 0), axis=1)
    return np.where(last >= 0, signs, 0.0)


def measurement_sigma(logs: list[LogArrays]) -> np.ndarray:
    """Per-cylinder white measurement noise, m: robust third difference, never below the LVDT quantum / sqrt(12)."""
    pos = np.concatenate([log.pos for log in logs], axis=1)
    third = np.diff(pos, 3, axis=1)
    mad = np.median(np.abs(third - np.median(third, axis=1, keepdims=True)), axis=1)
    sigma_white = 1.4826 * mad / np.sqrt(20.0)
    rms_third = np.sqrt(np.mean(third**2, axis=1)) / np.sqrt(20.0)
    quantum = np.array([lvdt_quantum(row) for row in pos])
    # a quantised, slowly moving signal has a zero MAD: fall back on the quantum, capped by the plain RMS
    return np.maximum(sigma_white, np.minimum(quantum / np.sqrt(12.0), rms_third))


def lvdt_quantum(pos: np.ndarray) -> float:
    """Smallest step between distinct readings (the ADC quantum for quantised logs), m."""
    steps = np.abs(np.diff(np.unique(np.round(pos, 9))))
    steps = steps[steps > 1e-9]
    return float(np.percentile(steps, 5)) if steps.size else 0.0


def window_floor(sigma: np.ndarray, damping: np.ndarray, horizon: int, dt: float, rho: np.ndarray | None = None) -> np.ndarray:
    """RMS window error a perfect model would still show from measurement noise alone, per cylinder, m.

    The prediction at step h is linear in the noisy samples: x0 + v0 (1 - exp(-b t_h)) / b from the start
    window, minus the pull of the other legs, whose measured accelerations (rho_ij-weighted) enter through the
    response of l'' = -b l' + p. The error (target minus prediction) carries sigma_i^2 |delta_h - w_x - g_h w_v|^2
    of the leg's own noise plus sum_j rho_ij^2 sigma_j^2 |pull weights_h|^2 of the others' (independent noise).
    """
    rho = np.zeros((len(sigma), len(sigma))) if rho is None else rho
    w_x, w_v, _ = start_filters(dt)
    t_h = (np.arange(horizon) + 1) * dt
    kernel_offsets, _ = acceleration_kernel(dt)
    first = min(-START_HALF, int(kernel_offsets.min()))  # sample offsets from the window start: first .. last
    width = max(horizon + 1, horizon - 1 + int(kernel_offsets.max())) - first + 1
    start_cols = np.arange(-START_HALF, START_HALF + 1) - first
    out = np.empty(len(sigma))
    for c, b in enumerate(damping):
        own = np.zeros((horizon, width))
        own[np.arange(horizon), np.arange(horizon) + 1 - first] = 1.0
        own[:, start_cols] -= w_x[None, :] + ((1 - np.exp(-b * t_h)) / b)[:, None] * w_v[None, :]
        pulled = pull_weights(b, horizon, dt, first, width)
        others = float(np.sum(rho[c] ** 2 * sigma**2))
        variance = sigma[c] ** 2 * np.sum(own**2, axis=1) + others * np.sum(pulled**2, axis=1)
        out[c] = np.sqrt(np.mean(variance))
    return out


def pull_weights(b: float, horizon: int, dt: float, first: int, width: int) -> np.ndarray:
    """(horizon, width): position at the end of step h per unit sample of a pulling leg (offsets from `first`).

    The pull over tick k weighs the samples around k by coupling.acceleration_kernel, and an acceleration held
    over tick k moves the position at the end of tick h >= k by
    G = (dt - (1 - e^(-b dt)) / b) / b + (1 - e^(-b dt)) / b * (1 - e^(-b (h - k) dt)) / b.
    """
    offsets, weights = acceleration_kernel(dt)
    step_v = (1 - np.exp(-b * dt)) / b
    step_x = (dt - step_v) / b
    out = np.zeros((horizon, width))
    for k in range(horizon):
        tick = np.zeros(width)
        tick[k + offsets - first] = weights
        lags = np.arange(horizon - k) * dt
        response = step_x + step_v * (1 - np.exp(-b * lags)) / b
        out[k:] += response[:, None] * tick[None, :]
    return out
