"""saturation's candidate form: u_eff = clip(u, -s_r, s_e)."""
from __future__ import annotations

import numpy as np

from identification.diagnosis.forms.base import Form, command_law_columns


class Saturation(Form):
    def command(self, ws, params, u):
        return np.clip(u, -params[:, 1:2], params[:, 0:1])

    def own_law_columns(self, series, params):
        return command_law_columns(series, self.command(None, params[None, :], series.u[None, :])[0])


FORM = Saturation()
