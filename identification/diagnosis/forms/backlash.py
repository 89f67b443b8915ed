"""backlash's candidate form: the measured position follows l with play of total width w."""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from identification.diagnosis.forms.base import Form
from identification.diagnosis.window_kernel import READ_PLAY, LoopForm


def play_start(run, width: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rod minus sensor and rod speed at each window start, (C, M) each: from the burn-in where the log has it.

    When the sensor is about to move (the start state already looks 4 ticks ahead) the rod sits at that side.
    Otherwise the rod may wander inside the play (a hold): the burn-in follows it with the model from the
    measured state BURN_IN_TICKS earlier; the play bounds its drift (without one, where the last clear motion left it).
    """
    ws = run.ws
    ahead = ws.y[:, :, 3] - ws.x0
    moving = np.abs(ahead) > 1e-4
    guess = 0.5 * width * np.where(moving, np.sign(ahead), ws.last_direction[:, ws.index[:, 0]])
    if ws.burn_index is None:
        return guess, v
    burn = replace(ws, index=ws.burn_index, horizon=ws.burn_index.shape[1], x0=ws.burn_x0, v0=ws.burn_v0,
                   y=ws.burn_ahead, burn_index=None)
    followed, rod_speed = run.simulate(burn, run.theta, run.candidate, play_offset=True)
    use = ws.burn_ok[None, :] & ~moving  # a still sensor says nothing of the rod's speed either
    return (np.where(use, np.clip(followed, -0.5 * width, 0.5 * width), guess), np.where(use, rod_speed, v))


class Backlash(Form):
    def start(self, run, x, v):
        """Where the rod sits in the play: at the side the sensor is about to move to (the start state already
        looks 4 ticks ahead), else where the burn-in or the last clear motion left it."""
        width = run.params[:, 0][:, None]
        shown = x.copy()
        offset, v = play_start(run, width, v)
        return x + offset, v, {"width": width, "shown": shown}

    def reading(self, run, state, x):
        half = 0.5 * state["width"]
        state["shown"] = np.clip(state["shown"], x - half, x + half)
        return state["shown"]

    def offset(self, run, state, x):
        return x - state["shown"]

    def loop_form(self, run, state):
        return LoopForm(read=READ_PLAY, shown0=state["shown"], half_play=0.5 * state["width"][:, 0])

    def rods(self, reading, params, step):
        return rebuilt_rods(reading, float(params[0]), step)


# --- the rod behind the reading (played_rods) -------------------------------------------------------------------------
HYSTERESIS_STEPS = 2.5  # the reading has turned once it is this many steps back from its last extreme
STILL_STEPS = 1.5  # a reading within this many steps of where it stopped is still
STILL_TICKS = 3  # and a stop is this many ticks at least
RESTART_TICKS = 3  # the reading's speed after a stop: a straight line over these ticks


def rebuilt_rods(reading: np.ndarray, width: float, step: float) -> np.ndarray:
    """One leg's rod strokes (N,) rebuilt from its readings (N,) through play of total width `width`, m.

    Moving, the rod is half the width beyond the reading in the direction of motion. A stop of the reading begins
    where the rod turns (speed 0). Where the reading then moves the other way, the rod has crossed the play on a
    parabola that ends at the reading's speed after the stop (4 half / speed long, never longer than the stop); where
    it moves on the same way, the rod went back into the play and returned, on a parabola of depth speed T / 4 (the
    stop's length T), never deeper than the play. step: the readings' resolution (the larger of the ADC step and
    twice the noise), m."""
    half = 0.5 * width
    direction = hysteresis_direction(reading, HYSTERESIS_STEPS * step)
    rod = reading + half * direction
    ticks = np.arange(reading.size, dtype=float)
    for first, last in still_runs(reading, STILL_STEPS * step):
        if first == 0 or last + 1 >= reading.size:
            continue
        before, after = direction[first - 1], direction[min(last + RESTART_TICKS + 1, reading.size - 1)]
        if before == 0 or after == 0:
            continue
        level = float(np.median(reading[first:last + 1]))
        speed, end = restart(reading, last, level, after)
        if before != after:
            start = min(max(end - 4 * half / speed, first - 1), end - 0.5)
            span = (ticks > start) & (ticks < end)
            rod[span] = level - after * half + after * 2 * half * ((ticks[span] - start) / (end - start)) ** 2
        else:
            start = first - 1.0
            depth = min(speed * (end - start) / 4, 2 * half)
            span = (ticks > start) & (ticks < end)
            tau = (ticks[span] - start) / (end - start)
            rod[span] = level + after * half - after * 4 * depth * tau * (1 - tau)
    return rod


def restart(reading: np.ndarray, last: int, level: float, after: int) -> tuple[float, float]:
    """The reading's speed (m per tick, > 0) after a stop that ends at tick `last`, and when (in ticks) it left its level."""
    ticks = np.arange(last + 1, min(last + 1 + RESTART_TICKS, reading.size))
    slope = np.polyfit(ticks, reading[ticks], 1)[0] if ticks.size >= 2 else 0.0
    speed = max(after * slope, 1e-5)
    left = (last + 1) - after * (reading[last + 1] - level) / speed
    return speed, min(max(left, last + 0.01), last + 1.0)


def hysteresis_direction(reading: np.ndarray, hysteresis: float) -> np.ndarray:
    """Per tick +1 / -1 for the reading's direction of motion (0 before it has moved), turning only once the reading
    is `hysteresis` back from its last extreme."""
    direction = np.zeros(reading.size, dtype=int)
    now, low, high = 0, reading[0], reading[0]
    for tick, x in enumerate(reading):
        if now >= 0:
            high = max(high, x)
            if high - x > hysteresis:
                now, low = -1, x
        if now <= 0:
            low = min(low, x)
            if x - low > hysteresis:
                now, high = 1, x
        direction[tick] = now
    return direction


def still_runs(reading: np.ndarray, tolerance: float) -> list[tuple[int, int]]:
    """(first, last) ticks of each run of STILL_TICKS or more readings within tolerance of the run's first."""
    runs, first = [], 0
    while first < reading.size:
        last = first
        while last + 1 < reading.size and abs(reading[last + 1] - reading[first]) <= tolerance:
            last += 1
        if last - first + 1 >= STILL_TICKS:
            runs.append((first, last))
        first = last + 1
    return runs


FORM = Backlash()
