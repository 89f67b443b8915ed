"""A sensor form's rods: a platform's coupling re-estimated from the strokes its legs move with, not the played readings.

Sensor play is in the reading, not in the rod the platform moves with. On an estimated coupling the regression
(coupling_fit) and the windows' pull of the other legs read the played strokes: each turn of a played leg is a
few ticks late and half the width off in its reading, which corrupts every other leg's row and pull. On the
coupled stand-ins (bench/coupled_play.py) the nominal refit then left 0.4-1.5 mm on every leg where the same
platform with the stand-in's true rods leaves 0.15-0.19 mm on the legs without play, and the backlash candidate
fitted the widths half short and shrank no leg enough: `unexplained`.

So a form that rebuilds the rod behind its reading (Form.rods) is refitted a few times over: the rods of the
legs where its fitted play is wide enough are rebuilt from their readings, the coupling is re-estimated from
them (the estimate's own call, on the fit logs only), and the candidate is refitted on every leg in windows whose
targets stay the readings and whose pull comes from the rebuilt rods. Its held-out windows take the coupling as
it is and rebuild the held-out rods at its fitted widths. Its fix reaches every leg through the pull, so its
cylinders are the legs whose rods it rebuilt (engine.decide).
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from identification.diagnosis.coupling import for_logs
from identification.diagnosis.coupling_fit import coupling_estimate
from identification.diagnosis.data import LogArrays
from identification.diagnosis.fit import FitResult, fit
from identification.diagnosis.forms.base import Form
from identification.diagnosis.model import FORMS, N_NOM, WindowSet
from identification.diagnosis import own_rows
from identification.diagnosis.own_rows import OwnRowsFit
from identification.diagnosis.windows import build_windows, lvdt_quantum, measurement_sigma

# rebuild, re-estimate and refit, a few times over. The widths do not settle: on case 4007 leg 3 reads 1.03, 1.28,
# 1.50, 1.72, 1.91 mm after rounds 1-5 (the stand-in has 1.43; with its true rods the form fits 1.88, wide on a
# platform), the held-out shrink 17.6, 35.4, 47.6, 55.1, 59.3 %, and both played legs are located from the third.
# Each round costs ~2.5 s; at three, the near tie of case 4016 takes 28 s of its 30 s goal.
ROUNDS = 3
MIN_WIDTH_STEPS = 2.0  # a leg's rods are rebuilt where the fitted play is this many reading steps wide at least,
MIN_WIDTH_OF_GAP = 0.25  # and a quarter of the leg's refit gap: a narrower play is not what breaks the coupled model
# (cases 4007, 4016: 0.36-0.83 of the gap at the first fit; the clean stand-in with exact sensors: 16 um of 82, 0.20)


def has_rods(form: Form) -> bool:
    """The form rebuilds the rod behind its reading (Form.rods)."""
    return type(form).rods is not Form.rods


def reading_steps(logs: list[LogArrays]) -> np.ndarray:
    """(C,) each leg's reading resolution, m: the larger of its ADC step and twice its noise."""
    pos = np.concatenate([log.pos for log in logs], axis=1)
    return np.maximum([lvdt_quantum(row) for row in pos], 2.0 * measurement_sigma(logs))


def played_legs(theta: np.ndarray, steps: np.ndarray, gap: np.ndarray, gappy: np.ndarray) -> np.ndarray:
    """(C,) the gappy legs whose fitted play (the candidate's first parameter) is MIN_WIDTH_STEPS reading steps and
    MIN_WIDTH_OF_GAP of their refit gap (gap, (C,) m) wide at least."""
    return gappy & (theta[:, N_NOM] >= np.maximum(MIN_WIDTH_STEPS * steps, MIN_WIDTH_OF_GAP * gap))


def with_rods(logs: list[LogArrays], form: Form, params: np.ndarray, legs: np.ndarray, steps: np.ndarray) -> list[LogArrays]:
    """The logs with the rods of legs `legs` rebuilt from their readings at params (C, k)."""
    out = []
    for log in logs:
        pos = log.pos.copy()
        for leg in np.flatnonzero(legs):
            pos[leg] = form.rods(log.pos[leg], params[leg], float(steps[leg]))
        out.append(replace(log, pos=pos))
    return out


def refit_with_rebuilt_rods(result: FitResult, logs: list[LogArrays], held_logs: list[LogArrays],
                            plan: tuple[int, int, int, str], refit: FitResult, gappy: np.ndarray, iterations: int,
                            held: tuple[int, ...]) -> OwnRowsFit | None:
    """Alternate: the played legs' rods rebuilt at the candidate's fit, the coupling re-estimated from them, the
    candidate refitted on every leg in the windows they make (from its fit and from the nominal refit's). plan: the
    windows' horizon, fit and held-out strides in ticks and the direction rule. None where no leg's play is wide
    enough or the rebuilt logs support no estimated coupling."""
    form = FORMS[result.candidate.name]
    horizon, fit_stride, held_stride, rule = plan
    steps = reading_steps(logs)
    pattern = for_logs(logs[0])
    theta, legs = result.theta.copy(), played_legs(result.theta, steps, refit.rms, gappy)
    if not legs.any():
        return None
    for _ in range(ROUNDS):
        rebuilt = with_rods(logs, form, theta[:, N_NOM:], legs, steps)
        coupling, _, _ = coupling_estimate(rebuilt, pattern, own_effects=True)
        if not coupling.estimated:
            return None
        windows = cut(logs, rebuilt, horizon, fit_stride, coupling, rule)
        mine = fit(windows, theta[:, :N_NOM], result.candidate, iterations, held=held, also_from=(refit.theta,))
        theta = mine.theta
    held_windows = cut(held_logs, with_rods(held_logs, form, theta[:, N_NOM:], legs, steps), horizon, held_stride,
                       coupling, rule)
    return OwnRowsFit(mine, coupling, windows, held_windows, [int(leg) + 1 for leg in np.flatnonzero(legs)], rebuilt=legs)


def cut(logs: list[LogArrays], rebuilt: list[LogArrays], horizon: int, stride: int, coupling, rule: str) -> WindowSet:
    """Windows of the readings whose pull of the other legs comes from the rebuilt rods."""
    windows = own_rows.cut(logs, horizon, stride, coupling, rule)
    windows.pull = build_windows(rebuilt, horizon, stride, coupling).pull
    return windows
