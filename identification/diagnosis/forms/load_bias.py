"""load_bias's candidate form: l'' = a u - b l' + g, a constant load force over the moving mass."""
from __future__ import annotations

from identification.diagnosis.forms.base import Form


class LoadBias(Form):
    def bias(self, params):
        return params[:, 0][:, None]


FORM = LoadBias()
