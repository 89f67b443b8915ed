"""friction's candidate form: l'' = a u - b l' - F, |F| <= Fc [1 + (r - 1) exp(-(l'/v_s)^2)]: stick, creep or slip."""
from __future__ import annotations

import numpy as np

from identification.diagnosis.forms.base import Form, command_law_columns, linear_step
from identification.diagnosis.window_kernel import STEP_FRICTION, LoopForm


FRICTION_SIGN_M_PER_S = 0.001  # the friction's sign reached over this speed where the law has no creep


def friction_level(v, coulomb, ratio, stribeck_v):
    """The friction a motion at speed v meets, m/s^2: the breakaway level r Fc at rest, Fc well above v_s (Stribeck)."""
    return coulomb * (1.0 + (ratio - 1.0) * np.exp(-((v / stribeck_v) ** 2)))


def end_speed(free, reach, creep_v):
    """Speed at the step's end from the speed without friction (`free`) and what friction can take off it (`reach`).

    Beyond creep_v + reach the rod slips: friction takes its whole reach against the motion. Below it the rod sticks
    (creep_v 0: the friction holds whatever force is below its level) or creeps: inside |l'| < creep_v the friction
    grows linearly with the speed up to its level (the smooth zero crossing of a regularised or bristle-like law).
    """
    slipping = np.abs(free) > creep_v + reach
    creeping = free * creep_v / np.maximum(creep_v + reach, 1e-30)
    return np.where(slipping, free - np.sign(free) * reach, creeping)


def friction_step(x, v, drive, b, decay, ds, coulomb, ratio, stribeck_v, creep_v):
    """One substep with the friction solved at its end speed (implicit: no chatter at a stop, any size of Fc).

    The level is taken at the start speed, so a rod at rest must exceed r Fc to break away and then meets less as it
    speeds up. The friction found is held over the step in the exact linear step, which moves the rod to its end speed
    (taken as solved, so that a stopped rod is exactly at rest).
    """
    gain = (1.0 - decay) / b  # speed gained per unit of constant acceleration over the step
    free = v * decay + drive * gain
    reach = friction_level(v, coulomb, ratio, stribeck_v) * gain
    v_end = end_speed(free, reach, creep_v)
    x_end, _ = linear_step(x, v, drive - (free - v_end) / gain, b, decay, ds)
    return x_end, v_end


class Friction(Form):
    def step(self, run, state, x, v, drive, b, expanding, h):
        coulomb, ratio, stribeck_v, creep_v = (run.params[:, j][:, None] for j in range(4))
        decay = np.where(expanding, run.decay_expansion, run.decay_retraction)
        return friction_step(x, v, drive, b, decay, run.ds, coulomb, ratio, stribeck_v, creep_v)

    def loop_form(self, run, state):
        return LoopForm(step=STEP_FRICTION, friction=run.params[:, :4])

    def own_law_columns(self, series, params):
        """The command's law (command_law_columns) and the fitted friction against the measured motion: its level at
        the speed, reached linearly inside the creep speed (a stuck rod's holding force is not in it)."""
        coulomb, ratio, stribeck_v, creep_v = (float(p) for p in params[:4])
        v = series.velocity
        against = np.clip(v / max(creep_v, FRICTION_SIGN_M_PER_S), -1.0, 1.0)
        return command_law_columns(series, series.u) + [-friction_level(v, coulomb, ratio, stribeck_v) * against]


FORM = Friction()
