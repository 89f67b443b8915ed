"""The points of the 1-DOF window simulation a candidate form may change, with the nominal model at each."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from identification.diagnosis.window_kernel import LoopForm
from rig.cylinder import segment

# the Form points that go with each sim hook (rig.effects.HOOKS): a form acts where its effect acts in the sim
POINTS: dict[str, frozenset[str]] = {
    "spool_dynamics": frozenset({"command"}),
    "spool_opening": frozenset({"command"}),
    "input_delay": frozenset({"command", "substep_commands"}),
    "chamber": frozenset({"start", "step"}),
    "leg_force": frozenset({"bias"}),
    "stick_slip": frozenset({"step"}),
    "sensor": frozenset({"start", "reading", "offset"}),
}


def linear_step(x, v, drive, b, decay, ds):
    """Exact step of l'' = drive - b l' over ds with constant drive (decay = exp(-b ds)): rig.cylinder's segment."""
    v_new, moved = segment(v, drive, b, decay, ds)
    return x + moved, v_new


@dataclass
class Run:
    """One window simulation as a form sees it: windows, parameters (C, N_NOM + k) and the nominal pieces."""

    ws: Any  # identification.diagnosis.model.WindowSet
    theta: np.ndarray
    params: np.ndarray  # the candidate's own columns of theta, (C, k)
    b_expansion: np.ndarray  # (C, 1) damping per direction, 1/s
    b_retraction: np.ndarray
    decay_expansion: np.ndarray  # (C, 1) exp(-b ds)
    decay_retraction: np.ndarray
    ds: float  # substep, s
    pull: np.ndarray  # (C, M, H) the platform's pull, m/s^2
    candidate: Any
    simulate: Callable  # the window simulation itself (a burn-in runs it again)


class Form:
    """The nominal model at every point; an effect's form overrides the points of its hook (POINTS)."""

    def command(self, ws, params: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The tick-averaged command that reaches the flow equation, (C, Ntot), from the applied one."""
        return u

    def substep_commands(self, ws, params: np.ndarray, substeps: int) -> list[np.ndarray] | None:
        """The command over each substep of a tick, [(C, M, H)] * substeps, where it steps inside a tick; else None."""
        return None

    def bias(self, params: np.ndarray):
        """A constant extra acceleration of the rod, m/s^2 ((C, 1) or 0.0)."""
        return 0.0

    def start(self, run: Run, x: np.ndarray, v: np.ndarray):
        """(x, v, state) at the windows' starts, from the measured ones (C, M)."""
        return x, v, None

    def step(self, run: Run, state, x, v, drive, b, expanding, h: int):
        """(x, v) after one substep of tick h under the drive (C, M) with damping b."""
        decay = np.where(expanding, run.decay_expansion, run.decay_retraction)
        return linear_step(x, v, drive, b, decay, run.ds)

    def reading(self, run: Run, state, x: np.ndarray) -> np.ndarray:
        """What the sensor shows at the end of a tick with the rod at x."""
        return x

    def loop_form(self, run: Run, state) -> LoopForm | None:
        """The loop points as the compiled window loop runs them (window_kernel), or None where they are not
        written there (the numpy loop then calls step and reading)."""
        return None if overridden(self) & {"step", "reading"} else LoopForm()

    def lag_s(self, params: np.ndarray) -> np.ndarray | None:
        """For a form that lags the drive: its low-frequency lag per cylinder, s ((C, k) params -> (C,)); else None."""
        return None

    def with_lag(self, lag_s: np.ndarray) -> np.ndarray | None:
        """For a form that lags the drive: parameters (C, k) with the low-frequency lag lag_s ((C,) s); else None."""
        return None

    def own_law_columns(self, series, params: np.ndarray) -> list[np.ndarray] | None:
        """The leg's own force law under this form as regression columns over one log (own_rows.LegSeries; params
        (k,) of that leg), for a form whose law the coupling estimate's own law cannot hold; else None."""
        return None

    def rods(self, reading: np.ndarray, params: np.ndarray, step: float) -> np.ndarray | None:
        """For a sensor form: one leg's rod strokes (N,) rebuilt from its readings (N,) at its parameters (k,), step
        the readings' resolution, m (played_rods); else None."""
        return None

    def offset(self, run: Run, state, x: np.ndarray) -> np.ndarray:
        """The rod minus the reading at the end (a sensor form's burn-in)."""
        raise ValueError(f"{type(self).__name__} has no sensor offset (only a sensor form does)")


def command_law_columns(series, u_eff: np.ndarray) -> list[np.ndarray]:
    """A law that changes only the command the valve sees, as regression columns (Form.own_law_columns): u_eff
    expanding, u_eff retracting, -l' expanding, -l' retracting, 1."""
    up = series.expanding
    return [u_eff * up, u_eff * ~up, -series.velocity * up, -series.velocity * ~up, np.ones_like(u_eff)]


def overridden(form: Form) -> frozenset[str]:
    """The points a form changes (the Form methods its class overrides)."""
    points = frozenset().union(*POINTS.values())
    return frozenset(name for name in points if getattr(type(form), name) is not getattr(Form, name))
