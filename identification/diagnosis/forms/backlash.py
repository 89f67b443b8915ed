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


FORM = Backlash()
