"""delay: transport delay tau between DAC and valve; u_valve(t) = u_dac(t - tau), any tau (fractional ticks).

The kernel keeps a ring buffer of the DAC input of each integration step h and feeds the valve the
exact mean of the delayed (piecewise-constant) input over the step: with D = tau / h = m + f,
u_valve = (1 - f) u[k - m] + f u[k - m - 1].
"""
from __future__ import annotations

import math

import numpy as np

from sim_backend.jit import njit
from sim_backend.params import ROW

DL_S = ROW["DL_S"]


def delay_s(cp, i) -> float:
    """The transport delay of cylinder i, s (0 where the effect is off)."""
    return cp[DL_S, i]


def make_history(delay_steps: np.ndarray, u0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ring buffer (m, 6) filled with u0 and its head index (1,)."""
    size = int(math.floor(float(np.max(delay_steps)))) + 2
    return np.tile(np.asarray(u0, float), (size, 1)), np.zeros(1, np.int64)


@njit
def push_and_read(hist, head, u, delay_steps, out):
    """Store this step's DAC input and write the delayed valve input of each cylinder to out."""
    size = hist.shape[0]
    head[0] = (head[0] + 1) % size
    for i in range(6):
        hist[head[0], i] = u[i]
    for i in range(6):
        d = delay_steps[i]
        m = int(math.floor(d))
        f = d - m
        a = hist[(head[0] - m) % size, i]
        b = hist[(head[0] - m - 1) % size, i]
        out[i] = (1.0 - f) * a + f * b
