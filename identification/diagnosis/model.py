"""Nominal per-cylinder model plus one candidate effect, simulated over many short windows at once.

Model of one cylinder (paper Eq. 16/19 in acceleration form), the parameter set chosen by the motion
direction (by the spool sign while nearly at rest):  l'' = a_d u_eff - b_d l' (+ effect terms), a_d = wn_d^2 / Kp, b_d = 2 zeta_d wn_d.
Windows restart from the measured state (position, velocity from a causal local fit) and are driven by the
logged commands, so the prediction does not depend on the controller that produced them.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass, replace

import numpy as np

from identification.diagnosis import forms
from identification.diagnosis.forms.base import Form, Run, linear_step  # noqa: F401 (linear_step: callers import it here)
from identification.diagnosis.forms.delay import delayed  # noqa: F401 (callers import it from here)
from identification.diagnosis.window_kernel import NO_PARTS, READ_PLAY, per_cylinder, simulate_windows
from rig.effects import EFFECTS

# a_d (m/s^2)/V, b_d 1/s, and the static balance every real valve carries: a null offset u0 + s (l - MID_STROKE_M)
# in valve volts (pose-dependent weight), bounded to ~25 mV so that a real load bias stays an effect;
# the platform's pull, - kappa sum_j rho_ij l_j'' (identification.diagnosis.coupling), with rho from the
# kinematics and the measured accelerations of the other legs; kappa near 1 corrects a payload not quite as configured
NOMINAL_PARAMS = ("a_expansion", "a_retraction", "b_expansion", "b_retraction", "null_v", "null_slope_v_per_m",
                  "coupling_scale")
NOMINAL_LOWER = np.array([0.3, 0.3, 0.5, 0.5, -0.025, -0.4, 0.0])
NOMINAL_UPPER = np.array([60.0, 60.0, 120.0, 120.0, 0.025, 0.4, 2.0])
NOMINAL_SCALE = np.array([3.0, 3.0, 8.0, 8.0, 0.005, 0.1, 0.2])
COUPLING_COLUMN = 6
N_NOM = len(NOMINAL_PARAMS)
MID_STROKE_M = 0.15
SUBSTEPS = 2
DIRECTION_SPEED = 0.001  # m/s: faster, the motion direction selects the parameter set; slower, the spool sign


@dataclass(frozen=True)
class Candidate:
    """One effect of the vocabulary in its simple 1-DOF form: parameter names (SI), bounds, grid for the start."""

    name: str
    params: tuple[str, ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    grid: tuple[tuple[float, ...], ...]  # start values tried per parameter (all combinations)
    form: str  # equation shown in the report
    one_sided: bool = False  # two-sided limits: try each side alone (the other open) and both alike, not all pairs

    @property
    def k(self) -> int:
        return len(self.params)

    def start_points(self) -> list[tuple[float, ...]]:
        if not self.one_sided:
            return list(itertools.product(*self.grid))
        levels, open_side = self.grid[0][:-1], self.grid[0][-1]
        return [(s, open_side) for s in levels] + [(open_side, s) for s in levels] + [(s, s) for s in levels] + [
            (open_side, open_side)]


# the registry's candidates (rig.effects), in its order; their 1-DOF forms are in forms/<name>.py
CANDIDATES: dict[str, Candidate] = {name: Candidate(name, **vars(spec.candidate)) for name, spec in EFFECTS.items()}
EFFECT_NAMES = tuple(CANDIDATES)
FORMS: dict[str, Form] = forms.forms()
NOMINAL = Form()


@dataclass
class WindowSet:
    """Short prediction windows cut from one or more logs, all cylinders at once."""

    dt: float
    horizon: int
    index: np.ndarray  # (M, H) tick index into the concatenated series of the input applied at step h
    segment_start: np.ndarray  # (Ntot,) first tick of the log each tick belongs to
    u_applied: np.ndarray  # (C, Ntot) u[k-d] over the concatenated logs
    x0: np.ndarray  # (C, M) start position estimate
    v0: np.ndarray  # (C, M) start velocity estimate
    a0: np.ndarray  # (C, M) start acceleration estimate (the lagged force state of compressibility starts there)
    y: np.ndarray  # (C, M, H) measured positions at the ends of the H ticks
    velocity: np.ndarray  # (C, M, H) smoothed measured velocity there (for direction / regime)
    log_of_window: np.ndarray  # (M,) which log a window comes from
    v_series: np.ndarray  # (C, Ntot) smoothed measured velocity over the concatenated logs
    pull: np.ndarray  # (C, Ntot) sum_j rho_ij l_j'' over each tick from the measured positions, m/s^2
    last_direction: np.ndarray  # (C, Ntot) sign of the last clear motion (+1 expanding, -1 retracting)
    direction_rule: str = "motion"
    # a burn-in of BURN_IN_TICKS before each window (its own start state), for sensor play: where the rod sits
    # inside the play at the window start follows from simulating the ticks before it
    burn_index: np.ndarray | None = None  # (M, B) tick index of the input applied at burn-in step b
    burn_x0: np.ndarray | None = None  # (C, M)
    burn_v0: np.ndarray | None = None  # (C, M)
    burn_ahead: np.ndarray | None = None  # (C, M, 4) measured positions at the ends of the first 4 burn-in ticks
    burn_ok: np.ndarray | None = None  # (M,) the log has the burn-in ticks before this window

    @property
    def n_cyl(self) -> int:
        return self.u_applied.shape[0]

    def of_cylinders(self, rows: np.ndarray) -> "WindowSet":
        """The same windows on some cylinders only (rows: their indices); every per-cylinder array cut to them."""
        per_cylinder = ("u_applied", "x0", "v0", "a0", "y", "velocity", "v_series", "pull", "last_direction",
                        "burn_x0", "burn_v0", "burn_ahead")
        cut = {name: getattr(self, name)[rows] for name in per_cylinder if getattr(self, name) is not None}
        return replace(self, **cut)


def form_of(candidate: Candidate | None) -> Form:
    """The candidate's 1-DOF form (the nominal model for None)."""
    return FORMS[candidate.name] if candidate is not None else NOMINAL


def effective_input(ws: WindowSet, theta: np.ndarray, candidate: Candidate | None) -> np.ndarray:
    """Tick-averaged command that reaches the flow equation, (C, Ntot), after input-side effects."""
    return form_of(candidate).command(ws, theta[:, N_NOM:], ws.u_applied)


def simulate(ws: WindowSet, theta: np.ndarray, candidate: Candidate | None, play_offset: bool = False) -> np.ndarray:
    """Predicted measured position at the end of each tick of every window, (C, M, H).

    ws.direction_rule picks the parameter set: 'motion' (sign of l' beyond DIRECTION_SPEED, else of the
    spool) or 'spool' (sign of the effective command); the diagnosis keeps whichever fits the data better.
    The candidate's form (forms/<name>.py) changes the points where its effect acts: the command, the
    command within a tick, a bias, the start state, the step, the reading. With play_offset (a sensor
    form's burn-in) the rod's offset from the reading and its speed at the windows' ends instead.
    """
    rule = ws.direction_rule
    form = form_of(candidate)
    params = theta[:, N_NOM:]
    u_eff, u_parts, pull_windows = window_inputs(ws, form, params)
    ae, ar, be, br = (theta[:, i][:, None] for i in range(4))
    null_gain = 0.5 * (ae + ar)
    null0, null_slope = null_gain * theta[:, 4][:, None], null_gain * theta[:, 5][:, None]
    pull = -theta[:, 6][:, None, None] * pull_windows
    ds = ws.dt / SUBSTEPS
    run = Run(ws, theta, params, be, br, np.exp(-be * ds), np.exp(-br * ds), ds, pull, candidate, simulate)
    extra_bias = form.bias(params)
    x, v, state = form.start(run, ws.x0.copy(), ws.v0.copy())
    loop = loop_of(form, run, state)
    if loop is not None:
        return _compiled(run, rule, x, v, loop, u_eff, u_parts, (ae, ar, be, br), null0, null_slope, extra_bias, play_offset)
    out = np.empty(ws.x0.shape + (ws.horizon,))
    for h in range(ws.horizon):
        ue = u_eff[:, :, h]
        gain = np.where(ue >= 0, ae, ar) * ue  # per-direction gain once per tick; damping per substep
        gain_other = np.where(ue >= 0, ar, ae) * ue
        bias = extra_bias + pull[:, :, h]
        for part in range(SUBSTEPS):
            if u_parts is not None:
                ue = u_parts[part][:, :, h]
                gain, gain_other = np.where(ue >= 0, ae, ar) * ue, np.where(ue >= 0, ar, ae) * ue
            if rule == "spool":
                expanding, drive = ue >= 0, gain + bias + null0 + null_slope * (x - MID_STROKE_M)
            else:
                expanding = np.where(np.abs(v) > DIRECTION_SPEED, v > 0, ue >= 0)
                drive = (np.where(expanding == (ue >= 0), gain, gain_other) + bias + null0
                         + null_slope * (x - MID_STROKE_M))
            b = np.where(expanding, be, br)
            x, v = form.step(run, state, x, v, drive, b, expanding, h)
        out[:, :, h] = form.reading(run, state, x)
    if play_offset:
        return form.offset(run, state, x), v
    return out


INPUTS_KEPT = 4  # a window set and its burn-in windows (backlash) each keep theirs, with room for the held-out set
_recent_inputs: list = []  # (the arrays they came from, the form and its parameters, the inputs), the newest first


def window_inputs(ws: WindowSet, form: Form, params: np.ndarray) -> tuple:
    """The windows' command (C, M, H), its substep parts (S, C, M, H) or None, and the measured pull (C, M, H): they
    depend on the windows and the effect's own parameters only. A fit's Jacobian probes the nominal columns one by
    one with the effect's parameters unchanged, so the last few calls' inputs are kept and reused (a delay's
    staircase averages were half its fit's time). An entry holds the arrays it came from, so a match by identity is
    the same data."""
    sources = (ws.u_applied, ws.index, ws.pull, ws.segment_start)
    key = (form, params.shape, params.tobytes())
    for i, (kept_sources, kept_key, inputs) in enumerate(_recent_inputs):
        if kept_key == key and all(a is b for a, b in zip(kept_sources, sources)):
            _recent_inputs.insert(0, _recent_inputs.pop(i))
            return inputs
    parts = form.substep_commands(ws, params, SUBSTEPS)
    inputs = (form.command(ws, params, ws.u_applied)[:, ws.index],
              None if parts is None else np.ascontiguousarray(np.stack(parts), dtype=float), ws.pull[:, ws.index])
    _recent_inputs.insert(0, (sources, key, inputs))
    del _recent_inputs[INPUTS_KEPT:]
    return inputs


def loop_of(form: Form, run: Run, state):
    """The form's loop for window_kernel, or None: simulate's numpy loop then runs (tests compare the two)."""
    return form.loop_form(run, state)


def _compiled(run: Run, rule: str, x, v, loop, u_eff, u_parts, gains, null0, null_slope, extra_bias, play_offset: bool):
    """simulate's loop in window_kernel, the same arithmetic: linear_windows for the nominal step, windows for
    friction's and the oil lag's."""
    ws, n_cyl = run.ws, run.theta.shape[0]
    ae, ar, be, br = (per_cylinder(g, n_cyl) for g in gains)
    parts = NO_PARTS if u_parts is None else u_parts  # (S, C, M, H), contiguous (window_inputs)
    out = np.empty(ws.x0.shape + (ws.horizon,))
    common = (np.ascontiguousarray(u_eff, dtype=float), parts, ae, ar, be, br, per_cylinder(run.decay_expansion, n_cyl),
              per_cylinder(run.decay_retraction, n_cyl), per_cylinder(null0, n_cyl), per_cylinder(null_slope, n_cyl),
              per_cylinder(extra_bias, n_cyl), np.ascontiguousarray(run.pull, dtype=float),
              np.ascontiguousarray(x, dtype=float), np.ascontiguousarray(v, dtype=float), run.ds, SUBSTEPS,
              rule == "spool", DIRECTION_SPEED, MID_STROKE_M)
    x_end, v_end, shown_end = simulate_windows(common, loop.arrays(n_cyl), out)
    if not play_offset:
        return out
    if loop.read != READ_PLAY:
        return form_of(run.candidate).offset(run, None, x_end), v_end  # raises: only a sensor form has an offset
    return x_end - shown_end, v_end
