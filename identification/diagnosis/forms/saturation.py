"""saturation's candidate form: u_eff = clip(u, -s_r, s_e)."""
from __future__ import annotations

import numpy as np

from identification.diagnosis.forms.base import Form, command_law_columns


class Saturation(Form):
    def command(self, ws, params, u):
        return np.clip(u, -params[:, 1:2], params[:, 0:1])

    def own_law_columns(self, series, params):
        """The leg's law for its own coupling rows (own_rows): the valve passes the command clipped at its limits
        (command_law_columns of the command it passes)."""
        return command_law_columns(series, self.command(None, params[None, :], series.u[None, :])[0])


FORM = Saturation()
