"""A candidate's own coupling rows: the estimated leg coupling re-estimated beside the candidate's own force law.

coupling_fit estimates each leg's row of the leg-space coupling beside a nominal own law that also takes the
command's past (a spool or a transport delay is a filter of the command, which those columns absorb), but not the
velocity's past: its difference with the present is the acceleration, the regression's target. An oil lag lags the
leg's damping too, l'' = lag(a u - s b l') + pull, and below the lag's corner a lag-free law reads that as a lighter
leg: the leg's whole row, its pull included, comes out larger by about 1 / (1 - s tau b). On stand-in case 4005
(oil lags of 20 and 22 ms on legs 3 and 5 of a platform) those rows came out 15-18 % larger than the same rig's
without the lags, and with them the oil lag's form fitted worse than a spool's; with the rows of the rig without
the lags, it fitted best, at the true time constants.

So a form whose law the structure estimate cannot hold (Form.own_law_columns) gets the rows of the legs it is
fitted on re-estimated beside its own law at its fitted parameters, then is refitted in the windows those rows
make, a few times over. The rows come from the fit logs only; the held-out windows take them as they are.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from identification.diagnosis import coupling_fit
from identification.diagnosis.coupling import Coupling, mean_tick_velocity
from identification.diagnosis.data import LogArrays
from identification.diagnosis.forms.base import Form
from identification.diagnosis.fit import FitResult, fit, refine, residuals
from identification.diagnosis.model import FORMS, N_NOM, WindowSet
from identification.diagnosis.windows import build_windows

ROUNDS = 3  # re-estimate and refit: on case 4005 the rows settle within 1 % by the third round


@dataclass(frozen=True)
class LegSeries:
    """One leg of one log as the regression sees it: its applied command, tick-mean velocity and motion direction."""

    u: np.ndarray
    velocity: np.ndarray
    expanding: np.ndarray
    dt: float


@dataclass(frozen=True)
class LogMotion:
    """Every leg of one log as coupling_fit.regression_blocks forms them, (C, N) each; leg(i) gives one."""

    u: np.ndarray
    velocity: np.ndarray
    expanding: np.ndarray
    dt: float

    @classmethod
    def of(cls, log: LogArrays) -> "LogMotion":
        u, velocity = log.applied_u(), mean_tick_velocity(log.pos, log.dt)
        return cls(u, velocity, coupling_fit.expanding_by_motion(u, velocity), log.dt)

    def leg(self, i: int) -> LegSeries:
        return LegSeries(self.u[i], self.velocity[i], self.expanding[i], self.dt)


def regression_inputs(logs: list[LogArrays], coupling: Coupling) -> tuple[list, list[LogMotion]]:
    """What rows_beside reads of the logs, whatever the form's parameters: formed once for all its rounds."""
    return [coupling_fit.regression_blocks(log, coupling.mid_stroke_m) for log in logs], [LogMotion.of(log) for log in logs]


def rows_beside(logs: list[LogArrays], coupling: Coupling, form: Form, params: np.ndarray, rows: np.ndarray,
                formed: tuple | None = None) -> Coupling:
    """The coupling with the rows of legs `rows` re-estimated beside the form's own law (params (len(rows), k)).

    The regression is coupling_fit.estimate_matrix's for those legs (the same band, the same coupling columns, the
    same weak pull towards none), with the form's own columns in place of the nominal ones. formed: the logs'
    (coupling_fit.regression_blocks, LogMotion), where already formed."""
    blocks, motions = formed or regression_inputs(logs, coupling)
    cross_all = np.vstack([block[1] for block in blocks])
    parts = [coupling.rho, coupling.gravity, coupling.velocity, coupling.pose_inertia]
    sizes = [part.shape[1] for part in parts]
    found = np.hstack(parts).copy()
    for leg, leg_params in zip(rows, params):
        own = np.vstack([coupling_fit.in_band(np.array(form.own_law_columns(motion.leg(leg), leg_params)),
                                              log.rate_hz).T for log, motion in zip(logs, motions)])
        cross = np.delete(cross_all, leg, axis=1)  # the leg's own acceleration is the target
        target = np.concatenate([block[2][leg] for block in blocks])
        theta, _ = coupling_fit.ridge_towards(np.hstack([own, cross]), target, own.shape[1], np.zeros(cross.shape[1]))
        found[leg] = np.insert(theta[own.shape[1]:], leg, 0.0)
    rho, gravity, velocity, pose_inertia = np.split(found, np.cumsum(sizes)[:-1], axis=1)
    return replace(coupling, rho=rho, gravity=gravity, velocity=velocity, pose_inertia=pose_inertia,
                   heave_factor=1.0 + rho.sum(axis=1))


@dataclass
class OwnRowsFit:
    """A candidate fitted in the windows of its own coupling rows: the fit, that coupling and its windows."""

    result: FitResult
    coupling: Coupling
    windows_fit: WindowSet
    windows_held: WindowSet
    cylinders: list[int]  # 1-based positions (among the logged cylinders) whose rows are the candidate's own
    rebuilt: np.ndarray | None = None  # (C,) for a sensor form (played_rods): the legs whose rods it rebuilt


def refit_beside_own_rows(result: FitResult, logs: list[LogArrays], held_logs: list[LogArrays], coupling: Coupling,
                          plan: tuple[int, int, int, str], rows: np.ndarray, start: np.ndarray, iterations: int,
                          held: tuple[int, ...]) -> OwnRowsFit:
    """Alternate: the rows of legs `rows` re-estimated beside the candidate's law at its fit, the candidate refitted
    on those legs in the windows the rows make (from its fit and from `start`). plan: the windows' horizon, fit and
    held-out strides in ticks and the direction rule. The form has its own law (has_own_law)."""
    form = FORMS[result.candidate.name]
    horizon, fit_stride, held_stride, rule = plan
    theta = result.theta.copy()
    formed = regression_inputs(logs, coupling)
    for _ in range(ROUNDS):
        coupling = rows_beside(logs, coupling, form, theta[rows, N_NOM:], rows, formed)
        windows = cut(logs, horizon, fit_stride, coupling, rule)
        theta[rows] = refit_rows(windows.of_cylinders(rows), theta[rows], result.candidate, start[rows], iterations,
                                 held)
    r = residuals(windows, theta, result.candidate)
    mine = FitResult(result.candidate, theta, np.sqrt(np.mean(r**2, axis=1)), r.shape[1])
    return OwnRowsFit(mine, coupling, windows, cut(held_logs, horizon, held_stride, coupling, rule),
                      [int(r) + 1 for r in rows])


def keep_better_rows(own_fit: OwnRowsFit, first: FitResult, estimate: Coupling, logs: list[LogArrays],
                     held_logs: list[LogArrays], plan: tuple[int, int, int, str]) -> OwnRowsFit | None:
    """The candidate's own rows kept on the legs where its fit beside them is better than its first fit in the
    estimate's rows, the estimate's row and that first fit back on the others (a leg's windows see its own row
    only); None where no leg's is better.

    Kept or dropped as a whole, an oil lag's own rows on two legs of a platform (the one with the lag and a clean
    one) made the clean leg's fit 156 -> 168 um and the lagged one's 300 -> 246 um: the clean leg kept the worse fit
    (on that short-log case it was not among the scored legs, so the verdict there turned on the held-out tie rule,
    engine.held_out_breaks_near_tie, not on this)."""
    rows = np.array(own_fit.cylinders) - 1
    better = own_fit.result.rms[rows] < first.rms[rows]
    if better.all() or not better.any():
        return own_fit if better.all() else None
    back = rows[~better]
    coupling = own_fit.coupling
    parts = {}
    for name in ("rho", "gravity", "velocity", "pose_inertia"):
        part = getattr(coupling, name)
        if part is not None:
            part = part.copy()
            part[back] = getattr(estimate, name)[back]
        parts[name] = part
    coupling = replace(coupling, **parts, heave_factor=1.0 + parts["rho"].sum(axis=1))
    theta = own_fit.result.theta.copy()
    theta[back] = first.theta[back]
    horizon, fit_stride, held_stride, rule = plan
    windows = cut(logs, horizon, fit_stride, coupling, rule)
    r = residuals(windows, theta, first.candidate)
    result = FitResult(first.candidate, theta, np.sqrt(np.mean(r**2, axis=1)), r.shape[1])
    return OwnRowsFit(result, coupling, windows, cut(held_logs, horizon, held_stride, coupling, rule),
                      [int(leg) + 1 for leg in rows[better]])


def refit_rows(windows: WindowSet, theta: np.ndarray, candidate, start: np.ndarray, iterations: int,
               held: tuple[int, ...]) -> np.ndarray:
    """The candidate refitted on the rows' windows, per leg the better of two starts: its grid on the nominal it
    had and on `start` (as a first fit), and where it stood, effect parameters included.

    From the grid alone, a friction fitted at 0.56 m/s^2 with a static ratio of 3 restarted at the grid's points
    and stopped at one (bench-like coupled cases 5001, 5010: the leg's fit went from 645 and 626 um at the first fit
    to 1211 and 2050 um beside its own rows, worse than the nominal's 1107 and 1960)."""
    fresh = fit(windows, theta[:, :N_NOM], candidate, iterations, held=held, also_from=(start,))
    carried = refine(windows, FitResult(candidate, theta.copy(), np.full(theta.shape[0], np.inf), 0), iterations, held)
    return np.where((carried.rms < fresh.rms)[:, None], carried.theta, fresh.theta)


def has_own_law(form: Form) -> bool:
    """The form writes its own law's regression columns (Form.own_law_columns)."""
    return type(form).own_law_columns is not Form.own_law_columns


def cut(logs: list[LogArrays], horizon: int, stride: int, coupling: Coupling, rule: str) -> WindowSet:
    windows = build_windows(logs, horizon, stride, coupling)
    windows.direction_rule = rule
    return windows
