"""friction's candidate form: l'' = a u - b l' - Fc sign(l'), sticking until |a u| > Fs = r Fc."""
from __future__ import annotations

import numpy as np

from identification.diagnosis.forms.base import Form, linear_step


def friction_step(x, v, drive, b, decay, ds, coulomb, breakaway):
    """Coulomb friction step: stick while the drive cannot break away, stop where velocity crosses zero."""
    moving = np.abs(v) > 1e-9
    direction = np.where(moving, np.sign(v), np.sign(drive))
    stuck = ~moving & (np.abs(drive) <= breakaway)
    x_new, v_new = linear_step(x, v, drive - coulomb * direction, b, decay, ds)
    stopped = stuck | (moving & (v_new * direction < 0) & (np.abs(drive) <= breakaway))
    return np.where(stuck, x, x_new), np.where(stopped, 0.0, v_new)


class Friction(Form):
    def step(self, run, state, x, v, drive, b, expanding, h):
        coulomb = run.params[:, 0][:, None]
        decay = np.where(expanding, run.decay_expansion, run.decay_retraction)
        return friction_step(x, v, drive, b, decay, run.ds, coulomb, coulomb * run.params[:, 1][:, None])


FORM = Friction()
