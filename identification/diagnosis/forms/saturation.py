"""saturation's candidate form: u_eff = clip(u, -s_r, s_e)."""
from __future__ import annotations

import numpy as np

from identification.diagnosis.forms.base import Form


class Saturation(Form):
    def command(self, ws, params, u):
        return np.clip(u, -params[:, 1:2], params[:, 0:1])


FORM = Saturation()
