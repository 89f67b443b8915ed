"""Reference trajectories: built-in pose motions and pose files, mapped analytically to l_d, l_d', l_d'' and pre-flight checked."""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rig import kinematics as kin
from rig import portable
from rig.config import RigConfig
from rig.errors import UserError


class TrajectoryError(UserError):
    """The trajectory is unreadable, or would leave the safe envelope (nothing has moved)."""


@dataclass
class Reference:
    """Desired motion at the control rate: stroke positions from full retraction, m, m/s, m/s^2."""

    t: np.ndarray  # (N,)
    stroke: np.ndarray  # (N, 6)
    vel: np.ndarray  # (N, 6)
    acc: np.ndarray  # (N, 6)
    pose: np.ndarray  # (N, 6); NaN where the reference is given per cylinder

    @property
    def n_ticks(self) -> int:
        return len(self.t)

    def then(self, other: "Reference") -> "Reference":
        """This reference followed by `other`, re-timed to one grid."""
        dt = self.t[1] - self.t[0] if len(self.t) > 1 else other.t[1] - other.t[0]
        joined = [np.concatenate([getattr(self, f), getattr(other, f)]) for f in ("stroke", "vel", "acc", "pose")]
        return Reference(np.arange(len(joined[0])) * dt, *joined)


def smoothstep(tau):
    """Quintic 0->1 blend and its first two derivatives w.r.t. tau (clipped outside [0, 1])."""
    tau = np.clip(tau, 0.0, 1.0)
    t3, t4, t5 = portable.power(tau, 3), portable.power(tau, 4), portable.power(tau, 5)
    return (10 * t3 - 15 * t4 + 6 * t5, 30 * tau**2 - 60 * t3 + 30 * t4, 60 * tau - 180 * tau**2 + 120 * t3)


def fade_window(t: np.ndarray, duration: float, ramp: float):
    """Window rising over [0, ramp] and falling over [duration - ramp, duration], with derivatives."""
    if ramp <= 0:
        one = np.ones_like(t)
        return one, 0 * one, 0 * one
    up, up_d, up_dd = smoothstep(t / ramp)
    down, down_d, down_dd = smoothstep((duration - t) / ramp)
    w = up * down
    w_d = up_d / ramp * down - up * down_d / ramp
    w_dd = up_dd / ramp**2 * down - 2 * up_d * down_d / ramp**2 + up * down_dd / ramp**2
    return w, w_d, w_dd


def windowed_sines(t, duration, ramp, amplitudes, omegas, phases):
    """Sum of windowed sines per DOF: amplitudes/omegas/phases (K, 6) -> pose and derivatives (N, 6)."""
    w, w_d, w_dd = (x[:, None] for x in fade_window(t, duration, ramp))
    x = np.zeros((len(t), 6))
    x_d, x_dd = np.zeros_like(x), np.zeros_like(x)
    for amp, om, ph in zip(amplitudes, omegas, phases):
        arg = om * t[:, None] + ph
        s, c = portable.sin(arg), portable.cos(arg)
        x += amp * s
        x_d += amp * om * c
        x_dd += -amp * om**2 * s
    return w * x, w_d * x + w * x_d, w_dd * x + 2 * w_d * x_d + w * x_dd


def demo_pose(t, duration, ramp):
    """Combined heave / roll / pitch motion like the paper's Fig. 22 test."""
    amps = np.array([[0, 0, 0.03, math.radians(2.0), math.radians(1.5), 0]])
    omegas = 2 * np.pi * np.array([[1, 1, 0.5, 0.3, 0.4, 1]])
    return windowed_sines(t, duration, ramp, amps, omegas, np.zeros((1, 6)))


def step_pose(t, amplitude, dwell):
    """Smoothed steps per DOF through the levels +A, 0, -A, 0, ... every `dwell` seconds."""
    levels = np.array([0.0, 1.0, 0.0, -1.0])
    blend = min(0.5 * dwell, 1.0)
    k = np.floor(t / dwell).astype(int)
    start = levels[k % 4]
    goal = levels[(k + 1) % 4]
    tau = (t - k * dwell) / blend
    s, s_d, s_dd = smoothstep(tau)
    amp = np.asarray(amplitude)
    x = (start + (goal - start) * s)[:, None] * amp
    return x, ((goal - start) * s_d / blend)[:, None] * amp, ((goal - start) * s_dd / blend**2)[:, None] * amp


def multisine_pose(t, duration, ramp, amplitude, top_hz, seed):
    """Random-phase multisine per DOF, 8 lines up to the top frequency, peak scaled to about the amplitude."""
    rng = np.random.default_rng(seed)
    lines = 8
    freqs = np.array(top_hz)[None, :] * (np.arange(1, lines + 1)[:, None] / lines)
    phases = rng.uniform(0, 2 * np.pi, size=(lines, 6))
    amps = np.tile(np.asarray(amplitude) / np.sqrt(lines) / 1.4, (lines, 1))
    return windowed_sines(t, duration, ramp, amps, 2 * np.pi * freqs, phases)


def file_pose(path: Path, t):
    """Pose CSV (t + 6 DOF, any rate) interpolated by a cubic spline; derivatives from the spline."""
    from scipy.interpolate import CubicSpline

    rows = read_pose_csv(path)
    times, poses = rows[:, 0], rows[:, 1:]
    if t[-1] > times[-1] + 1e-9:
        t = t[t <= times[-1] + 1e-9]
    spline = CubicSpline(times, poses, axis=0, bc_type="clamped")
    return t, spline(t), spline(t, 1), spline(t, 2)


def read_pose_csv(path: Path) -> np.ndarray:
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise TrajectoryError(f"{path}: cannot read pose file: {exc.strerror or exc}") from None
    rows = []
    for number, row in enumerate(csv.reader(lines), start=1):
        if not row or row[0].lstrip().startswith("#"):
            continue
        try:
            values = [float(x) for x in row]
        except ValueError:
            if not rows:
                continue  # header row
            raise TrajectoryError(f"{path}:{number}: not a number in {row!r}") from None
        if len(values) != 7:
            raise TrajectoryError(f"{path}:{number}: expected 7 columns (t, u, v, w, alpha, beta, gamma), got {len(values)}")
        bad = [i for i, v in enumerate(values) if not math.isfinite(v)]
        if bad:
            raise TrajectoryError(f"{path}:{number}: column {bad[0] + 1} is not finite")
        if rows and values[0] <= rows[-1][0]:
            raise TrajectoryError(f"{path}:{number}: time {values[0]} does not increase")
        rows.append(values)
    if len(rows) < 2:
        raise TrajectoryError(f"{path}: needs at least two pose rows")
    return np.array(rows)


def pose_trajectory(cfg: RigConfig, duration_s: float | None = None):
    """(t, pose, pose', pose'') at the control rate for the configured trajectory."""
    tr = cfg.trajectory
    duration = tr.duration_s if duration_s is None else min(duration_s, tr.duration_s)
    t = np.arange(int(round(duration * cfg.controller.rate_hz)) + 1) / cfg.controller.rate_hz
    ramp = min(tr.ramp_s, duration / 2)
    amp, freq = np.array(tr.amplitude), np.array(tr.frequency_hz)
    if tr.kind == "file":
        if not tr.file:
            raise TrajectoryError("trajectory.kind = 'file' needs trajectory.file")
        return file_pose(cfg.config_dir / tr.file, t)
    if tr.kind == "demo":
        x = demo_pose(t, duration, ramp)
    elif tr.kind == "hold":
        x = (np.zeros((len(t), 6)),) * 3
    elif tr.kind == "sine":
        x = windowed_sines(t, duration, ramp, amp[None], 2 * np.pi * freq[None], np.zeros((1, 6)))
    elif tr.kind == "steps":
        x = step_pose(t, amp, tr.step_time_s)
    else:
        x = multisine_pose(t, duration, ramp, amp, freq, tr.seed)
    return (t, *x)


def reference_from_pose(cfg: RigConfig, t, pose, pose_d, pose_dd) -> Reference:
    geom = kin.Geometry.from_config(cfg)
    length, vel, acc = kin.leg_motion(geom, pose, pose_d, pose_dd)
    return Reference(np.asarray(t, float), length - geom.min_length_m, vel, acc, np.asarray(pose, float))


def reference_from_strokes(cfg: RigConfig, stroke: np.ndarray, vel=None, acc=None) -> Reference:
    """Per-cylinder reference (e.g. the SCM test signal); derivatives by central differences of the clean signal."""
    stroke = np.asarray(stroke, float)
    dt = cfg.period_s
    vel = np.gradient(stroke, dt, axis=0) if vel is None else np.asarray(vel, float)
    acc = np.gradient(vel, dt, axis=0) if acc is None else np.asarray(acc, float)
    t = np.arange(len(stroke)) * dt
    return Reference(t, stroke, vel, acc, np.full_like(stroke, np.nan))


def configured_reference(cfg: RigConfig, duration_s: float | None = None) -> Reference:
    return reference_from_pose(cfg, *pose_trajectory(cfg, duration_s))


def move_between(cfg: RigConfig, start_stroke, goal_stroke, speed_m_per_s: float | None = None) -> Reference:
    """Smooth quintic move of every cylinder from start to goal, timed by the slowest at the given peak speed."""
    start, goal = np.asarray(start_stroke, float), np.asarray(goal_stroke, float)
    speed = cfg.safety.home_speed_m_per_s if speed_m_per_s is None else speed_m_per_s
    distance = float(np.max(np.abs(goal - start)))
    duration = max(1.875 * distance / speed, 2 * cfg.period_s)  # quintic peak speed is 1.875 * mean
    n = int(math.ceil(duration * cfg.controller.rate_hz)) + 1
    t = np.arange(n) * cfg.period_s
    s, s_d, s_dd = smoothstep(t / duration)
    delta = goal - start
    return Reference(t, start + s[:, None] * delta, (s_d / duration)[:, None] * delta,
                     (s_dd / duration**2)[:, None] * delta, np.full((n, 6), np.nan))


def preflight(cfg: RigConfig, ref: Reference) -> None:
    """Reject, before any motion, a reference that leaves the stroke margins or the velocity/acceleration limits."""
    sf = cfg.safety
    lo, hi = sf.stroke_margin_m, cfg.cylinders.stroke_m - sf.stroke_margin_m
    checks = (
        ("stroke", ref.stroke, lambda x: ~np.isfinite(x) | (x < lo - 1e-12) | (x > hi + 1e-12), f"outside the soft limits [{lo:.4f}, {hi:.4f}] m"),
        ("velocity", ref.vel, lambda x: ~np.isfinite(x) | (np.abs(x) > sf.velocity_limit_m_per_s), f"beyond the velocity limit {sf.velocity_limit_m_per_s} m/s"),
        ("acceleration", ref.acc, lambda x: ~np.isfinite(x) | (np.abs(x) > sf.acceleration_limit_m_per_s2), f"beyond the acceleration limit {sf.acceleration_limit_m_per_s2} m/s^2"),
    )
    problems = []
    for what, values, bad, limit in checks:
        mask = bad(values)
        for leg in range(6):
            hits = np.flatnonzero(mask[:, leg])
            if hits.size:
                k = hits[0]
                problems.append(f"t = {ref.t[k]:.3f} s, leg {leg + 1}: {what} {values[k, leg]:.4f} {limit}")
    if problems:
        raise TrajectoryError("trajectory rejected before motion:\n  " + "\n  ".join(problems))
