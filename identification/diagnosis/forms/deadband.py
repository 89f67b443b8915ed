"""deadband's candidate form: u_eff = u - w_e above w_e, u + w_r below -w_r, else 0."""
from __future__ import annotations

import numpy as np

from identification.diagnosis.forms.base import Form, command_law_columns


class Deadband(Form):
    def command(self, ws, params, u):
        we, wr = params[:, 0:1], params[:, 1:2]
        return np.where(u > we, u - we, np.where(u < -wr, u + wr, 0.0))

    def own_law_columns(self, series, params):
        """The leg's law for its own coupling rows (own_rows): the valve passes nothing inside the band
        (command_law_columns of the command it passes)."""
        return command_law_columns(series, self.command(None, params[None, :], series.u[None, :])[0])


FORM = Deadband()
