"""Synthetic identify runs for tests and the Table 1 bench: the nominal direction-dependent plant under the sampled P loop.

Independent of the estimator's per-tick model (rig.cylinder.tick): the plant is integrated on a
fine sub-step grid (rig.cylinder.segment per sub-step) with the mode chosen by the sign of velocity
at each sub-step, and the controller sees the LVDT through noise and an ADC quantiser, as on the rig.
"""
from __future__ import annotations

import numpy as np

from rig.cylinder import coefficients, segment


def simulate_nominal_rig(ref: np.ndarray, expansion: tuple[float, float], retraction: tuple[float, float], kp: float,
                         rate_hz: float = 100.0, delay_ticks: int = 1, noise_m: float = 5e-5, adc_lsb_m: float = 0.33 / 4096,
                         substeps: int = 10, seed: int = 0, continuous: bool = False,
                         coulomb_m_per_s2: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Measured positions and commands (both (n, c)) of P-controlled cylinders following ref (n, c) in m.

    expansion / retraction: (wn rad/s, zeta) of Eq. 19 per direction (the same for every column).
    continuous=True is the paper's own simulation setting: the P law acts on the true position at
    every sub-step without delay (reference interpolated), so Eq. (20) holds exactly.
    coulomb_m_per_s2: Coulomb friction (as acceleration) opposing the motion; at rest the rod sticks
    until the drive a_d u exceeds it, and a velocity reversal inside a sub-step stops the rod there.
    """
    ref = np.atleast_2d(np.asarray(ref, float).T).T
    n, cols = ref.shape
    rng = np.random.default_rng(seed)
    (a_e, b_e), (a_r, b_r) = coefficients(expansion[0], expansion[1], kp), coefficients(retraction[0], retraction[1], kp)
    a, b = {+1: a_e, -1: a_r}, {+1: b_e, -1: b_r}
    h = 1.0 / rate_hz / substeps
    decay = {s: np.exp(-b[s] * h) for s in (1, -1)}
    pos = ref[0].copy()
    vel = np.zeros(cols)
    measured = np.empty((n, cols))
    commands = np.empty((n, cols))
    queue = [np.zeros(cols)] * delay_ticks
    for k in range(n):
        reading = pos + noise_m * rng.standard_normal(cols)
        if adc_lsb_m > 0:
            reading = np.round(reading / adc_lsb_m) * adc_lsb_m
        measured[k] = reading
        commands[k] = kp * (ref[k] - reading)
        queue.append(commands[k])
        u = queue.pop(0)
        ref_next = ref[min(k + 1, n - 1)]
        for step in range(substeps):
            if continuous:
                u = kp * (ref[k] + (ref_next - ref[k]) * step / substeps - pos)
            sign = np.where(vel > 0, 1, np.where(vel < 0, -1, np.sign(u)))
            out = sign > 0
            a_s = np.where(out, a[1], a[-1])
            b_s = np.where(out, b[1], b[-1])
            dec = np.where(out, decay[1], decay[-1])
            drive = a_s * u - coulomb_m_per_s2 * sign
            stuck = (vel == 0) & (np.abs(a_s * u) <= coulomb_m_per_s2)
            moved_vel, moved = segment(vel, drive, b_s, dec, h)
            new_vel = np.where(stuck, 0.0, moved_vel)
            pos = pos + np.where(stuck, 0.0, moved)
            if coulomb_m_per_s2 > 0:
                new_vel = np.where(new_vel * vel < 0, 0.0, new_vel)  # friction stops the rod at a reversal
            vel = new_vel
    return measured, commands
