"""Where the gap lies: direction, frequency band, regime and time segments, from dense short-horizon residuals."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import welch

from identification.diagnosis.data import LogArrays
from identification.diagnosis.model import Candidate, simulate
from identification.diagnosis.windows import build_windows

DENSE_HORIZON_S = 0.1  # residual series: 10-step-ahead prediction error at every tick
SEGMENT_S = 2.0
CONCENTRATION = 1.3  # a regime holds the gap when its share of the excess error beats its share of time by this


@dataclass
class Residuals:
    """Dense residual series of two models on the same ticks, located cylinders only."""

    before: np.ndarray  # (C, M) m
    after: np.ndarray  # (C, M) m
    velocity: np.ndarray  # (C, M) m/s at the residual tick
    slowest: np.ndarray  # (C, M) smallest |velocity| over the ticks leading to it, m/s
    command: np.ndarray  # (C, M) largest |command| applied over those ticks, V
    log_of: np.ndarray  # (M,)
    tick_of: np.ndarray  # (M,) tick within its log
    rate_hz: float


def dense_residuals(logs: list[LogArrays], direction_rule: str, before: np.ndarray, after: np.ndarray,
                    candidate: Candidate | None, mask: np.ndarray, coupling=None, after_coupling=None) -> Residuals:
    """after_coupling: the coupling the candidate was fitted beside, where not `coupling` (engine.own_row_fits)."""
    horizon = max(2, int(round(DENSE_HORIZON_S * logs[0].rate_hz)))
    ws = build_windows(logs, horizon, 1, coupling)
    ws.direction_rule = direction_rule
    ws_after = ws
    if after_coupling is not None and after_coupling is not coupling:
        ws_after = build_windows(logs, horizon, 1, after_coupling)
        ws_after.direction_rule = direction_rule
    e_before = (simulate(ws, before, None) - ws.y)[:, :, -1]
    e_after = (simulate(ws_after, after, candidate) - ws.y)[:, :, -1]
    last = ws.index[:, -1]
    slowest = np.abs(ws.velocity).min(axis=2)
    command = np.abs(ws.u_applied[:, ws.index]).max(axis=2)
    return Residuals(e_before[mask], e_after[mask], ws.velocity[:, :, -1][mask], slowest[mask], command[mask],
                     ws.log_of_window, last + 1 - ws.segment_start[last], logs[0].rate_hz)


def direction(res: Residuals) -> str:
    """Which motion direction the explained part of the dense residual sits in (mean excess per tick)."""
    gain = res.before**2 - res.after**2
    expanding = res.velocity >= 0
    share_e = max(float(gain[expanding].sum()), 0.0) / max(expanding.sum(), 1)
    share_r = max(float(gain[~expanding].sum()), 0.0) / max((~expanding).sum(), 1)
    if share_e > 3 * share_r:
        return "expansion"
    if share_r > 3 * share_e:
        return "retraction"
    return "both"


def band(res: Residuals, explained: bool) -> tuple[list[float], np.ndarray, np.ndarray, np.ndarray]:
    """Band holding the central 80% of the excess residual power (before minus after, or above the floor)."""
    nper = int(min(512, res.before.shape[1] // 4))
    f, p_before = welch(res.before, fs=res.rate_hz, nperseg=nper, axis=-1)
    _, p_after = welch(res.after, fs=res.rate_hz, nperseg=nper, axis=-1)
    p_before, p_after = p_before.mean(axis=0), p_after.mean(axis=0)
    reference = p_after if explained else np.full_like(p_before, np.median(p_before[f > 0.6 * f[-1]]))
    excess = np.maximum(p_before - reference, 0.0)
    if excess.sum() <= 0:
        return [0.0, 0.0], f, p_before, p_after
    cumulative = np.cumsum(excess) / excess.sum()
    lo = float(f[np.searchsorted(cumulative, 0.1)])
    hi = float(f[min(np.searchsorted(cumulative, 0.9), len(f) - 1)])
    return [round(lo, 3), round(max(hi, lo), 3)], f, p_before, p_after


def regime(res: Residuals, band_hz: list[float]) -> tuple[str, dict]:
    """The operating regime where the excess error concentrates beyond what the motion's size explains.

    A regime's ratio is its share of the excess error over its share of the command energy, so a plain
    gain-like mismatch (error proportional to the motion) scores about 1 everywhere.
    """
    excess = np.maximum(res.before**2 - res.after**2, 0.0)
    if excess.sum() <= 0:
        excess = res.before**2
    speed, command = res.slowest, res.command
    rms_speed = np.sqrt(np.mean(speed**2, axis=1, keepdims=True))
    rms_command = np.sqrt(np.mean(command**2, axis=1, keepdims=True))
    energy = command**2 + 0.01 * rms_command**2
    masks = {"low velocity / reversals": speed < 0.2 * rms_speed,
             "high velocity": speed > 1.2 * rms_speed,
             "large commands": command > 1.5 * rms_command}
    ratios = {name: float((excess[m].sum() / excess.sum()) / max(energy[m].sum() / energy.sum(), 1e-9))
              for name, m in masks.items()}
    slow = masks["low velocity / reversals"]
    ratios["steady offset"] = float(np.mean([abs(row[m].mean()) / max(np.sqrt(np.mean(row[m] ** 2)), 1e-12)
                                             for row, m in zip(res.before, slow) if m.any()] or [0.0]))
    if ratios["steady offset"] > 0.5:
        return "steady offset", ratios
    if band_hz[0] >= 3.0:
        return "high frequency", ratios
    best = max(masks, key=ratios.get)
    return (best if ratios[best] >= CONCENTRATION else "throughout"), ratios


def segments(res: Residuals, names: list[str], top: int = 3) -> list[dict]:
    """The time segments holding most of the excess error (log, start, end, share)."""
    excess = np.maximum(res.before**2 - res.after**2, 0.0).sum(axis=0)
    if excess.sum() <= 0:
        excess = (res.before**2).sum(axis=0)
    width = int(SEGMENT_S * res.rate_hz)
    keys = res.log_of * 10**7 + res.tick_of // width
    unique, inverse = np.unique(keys, return_inverse=True)
    totals = np.bincount(inverse, weights=excess)
    order = np.argsort(totals)[::-1][:top]
    out = []
    for i in order:
        log_no, seg = divmod(int(unique[i]), 10**7)
        out.append({"log": names[log_no], "t_start_s": seg * SEGMENT_S, "t_end_s": (seg + 1) * SEGMENT_S,
                    "share_pct": round(100 * totals[i] / totals.sum(), 1)})
    return out
