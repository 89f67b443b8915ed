"""Identification API: per-cylinder, per-direction (wn, zeta) from recorded arrays, by method 'oe' (default), 'paper' or 'scm'.

Python API (used by the diagnosis):

    from identification.estimate import identify_arrays
    est = identify_arrays(t, ref, pos, u, kp=25.0, command_delay_ticks=1, method="oe")
    est.expansion.wn, est.expansion.zeta, est.expansion.wn_std, est.expansion.zeta_std
    est.retraction.wn, ...; est.fit_rms_m

t (n,) s on the tick grid (rows of skipped ticks may be missing); ref, pos (n,) stroke positions
in m; u (n,) valve commands in V, or None (then the controller is taken to be u = Kp (ref - pos)).
The record must hold a periodic test signal (TSP or multisine, >= 1 full period, better 2); give
period_samples / lead_in_samples when known, otherwise they are found from ref. Also returned:
est.bias_m_per_s2 (g_e, g_r; load + Coulomb friction per direction, 'oe' only). Methods:
- 'paper': pre-processor + compression + Bode comparison + cross-correlation maximisation
  (paper section 2.2), one model per direction; ignores the loop's sampling and delay.
- 'scm': compression of the whole response, one model for both directions (Table 1's baseline).
- 'oe': switched output-error fit of the exact sampled loop (identification.oe), started from
  'paper' and 'scm'; returns the plant's Eq. (19) values per direction with standard deviations.
`identify_record` does the same for several cylinders of one record at once (faster for 'oe').
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from identification.compress import PulseResponse, compress
from identification.layout import LayoutError, SignalLayout, find_layout
from identification.oe import fit_oe, problem_from_record, simulate
from identification.paper_fit import PaperFit, paper_fit
from identification.preprocess import SplitResponse, preprocess
from rig.cylinder import eq21
from rig.errors import UserError

METHODS = ("oe", "paper", "scm")
DEFAULT_METHOD = "oe"


class EstimateError(UserError):
    """The record cannot be identified (bad arrays, unknown method)."""


@dataclass(frozen=True)
class DirectionEstimate:
    """Closed-loop natural frequency (rad/s) and damping ratio of one motion direction, with standard deviations."""

    wn: float
    zeta: float
    wn_std: float | None = None
    zeta_std: float | None = None


@dataclass
class PaperPipeline:
    """Intermediate results of the paper's pipeline on one cylinder (for the report)."""

    split: SplitResponse
    pulse_expansion: PulseResponse
    pulse_retraction: PulseResponse
    pulse_whole: PulseResponse
    expansion: PaperFit
    retraction: PaperFit
    whole: PaperFit


@dataclass
class CylinderEstimate:
    """Estimates of one cylinder and what they came from."""

    cylinder: int
    method: str
    expansion: DirectionEstimate
    retraction: DirectionEstimate
    fit_rms_m: float
    layout: SignalLayout
    bias_m_per_s2: tuple[float, float] = (0.0, 0.0)  # g_e, g_r: constant Psi_d / M_TL per direction (Eq. 16)
    paper: PaperPipeline | None = None
    span: slice = field(default_factory=lambda: slice(0))  # rows simulated by the model
    model_pos: np.ndarray = field(default_factory=lambda: np.zeros(0))
    window_rows: slice = field(default_factory=lambda: slice(0))  # rows of the analysed period
    span_steps: float | np.ndarray = 0.01  # row durations over span (s)
    span_input: np.ndarray = field(default_factory=lambda: np.zeros(0))  # what the model's P law followed over span
    span_u_before: np.ndarray | None = None  # commands pending at the span's start


def run_paper_pipeline(ref: np.ndarray, pos: np.ndarray, layout: SignalLayout, rate_hz: float, window_s: float = 7.0) -> PaperPipeline:
    """Pre-processor, compression and the paper's fit on the last full period."""
    w = layout.window
    split = preprocess(pos[w])
    window_s = min(window_s, 0.5 * layout.period / rate_hz)
    pulses = [compress(part, ref[w], rate_hz, window_s) for part in (split.upper, split.lower, pos[w] - split.centre_m)]
    fits = [paper_fit(p) for p in pulses]
    return PaperPipeline(split, *pulses, *fits)


def check_arrays(t, ref, pos, u) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None, float]:
    """(n, c) float arrays and the sample period; raises EstimateError on shape, NaN or irregular time."""
    t = np.asarray(t, float)
    ref = np.asarray(ref, float).reshape(len(t), -1)
    pos = np.asarray(pos, float).reshape(len(t), -1)
    if u is not None:
        u = np.asarray(u, float).reshape(len(t), -1)
    for name, arr in (("t", t), ("ref", ref), ("pos", pos)) + ((("u", u),) if u is not None else ()):
        if not np.all(np.isfinite(arr)):
            raise EstimateError(f"{name} contains NaN or infinite values")
    steps = np.diff(t)
    if len(t) < 16 or np.any(steps <= 0):
        raise EstimateError("t must be increasing and hold at least 16 samples")
    dt = float(np.median(steps))
    multiples = steps / dt
    if np.max(np.abs(multiples - np.rint(multiples))) > 0.05:
        raise EstimateError(f"t is not on a constant-rate tick grid (steps {steps.min():.6f}..{steps.max():.6f} s)")
    return t, ref, pos, u, dt


@dataclass(frozen=True)
class TickGrid:
    """Rows of a record on the loop's tick grid; a real-time run may have skipped ticks (no row)."""

    ticks: np.ndarray  # tick index of each row, from 0
    dt: float

    @property
    def complete(self) -> bool:
        return int(self.ticks[-1]) == len(self.ticks) - 1

    def regular(self, x: np.ndarray) -> np.ndarray:
        """Columns of x (rows, c) on every tick, linear in time across skipped ticks."""
        if self.complete:
            return x
        every = np.arange(int(self.ticks[-1]) + 1)
        return np.column_stack([np.interp(every, self.ticks, x[:, j]) for j in range(x.shape[1])])

    def row(self, tick: int) -> int:
        """The first row at or after a tick."""
        return int(np.searchsorted(self.ticks, tick))

    def row_steps(self) -> np.ndarray | float:
        """Duration of each row until the next (s); a scalar when no tick was skipped."""
        if self.complete:
            return self.dt
        return np.append(np.diff(self.ticks), 1) * self.dt


def fit_span(layout: SignalLayout, n: int, rate_hz: float) -> tuple[int, int, int]:
    """(start, score_from, end) of the OE span.

    With two or more periods the first is discarded as the protocol says: the fit scores the later
    periods (plus up to 1 s after the signal), simulating from 2 s before them so the model's state
    has forgotten its start. With one period it starts at the preceding hold (up to 1 s).
    """
    end = min(n, layout.end + int(rate_hz))
    if layout.periods >= 2:
        score_from = layout.start + layout.period
        return max(0, score_from - int(2 * rate_hz)), score_from, end
    hold = min(layout.start, int(rate_hz))
    start = layout.start - hold
    score_from = layout.start if hold >= int(0.3 * rate_hz) else start + int(0.5 * rate_hz)
    return start, score_from, end


def identify_record(t, ref, pos, u, kp: float, command_delay_ticks: int = 1, method: str = DEFAULT_METHOD,
                    cylinders: list[int] | None = None, period_samples: int | None = None,
                    lead_in_samples: int | None = None, window_s: float = 7.0,
                    valid: np.ndarray | None = None) -> list[CylinderEstimate]:
    """Estimates for every column of (n, c) arrays; cylinders labels the columns (default 1..c).

    valid (n, c) bool: False where the position is not a fresh sample (the board's reply was missed);
    those rows are left out of the fit and their positions interpolated for the model's input.
    """
    if method not in METHODS:
        raise EstimateError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    if kp <= 0:
        raise EstimateError(f"kp_v_per_m = {kp}: the P gain of the identification run must be positive")
    t, ref, pos, u, dt = check_arrays(t, ref, pos, u)
    if valid is not None:
        valid = np.asarray(valid, bool).reshape(pos.shape)
        pos = fill_invalid(t, pos, valid)
    rate = 1.0 / dt
    grid = TickGrid(np.rint((t - t[0]) / dt).astype(np.int64), dt)
    ref_raw, pos_raw = ref, pos
    ref, pos = grid.regular(ref_raw), grid.regular(pos_raw)
    labels = list(cylinders) if cylinders is not None else list(range(1, ref.shape[1] + 1))
    layouts = [layout_of(ref[:, c], label, period_samples, lead_in_samples) for c, label in enumerate(labels)]
    papers = [run_paper_pipeline(ref[:, c], pos[:, c], layouts[c], rate, window_s) for c in range(len(labels))]
    starts = {"paper": np.array([[p.expansion.wn, p.expansion.zeta, p.retraction.wn, p.retraction.zeta, 0.0, 0.0] for p in papers]),
              "scm": np.array([[p.whole.wn, p.whole.zeta, p.whole.wn, p.whole.zeta, 0.0, 0.0] for p in papers])}
    groups: dict[tuple[int, int, int], list[int]] = {}
    for c, lay in enumerate(layouts):
        groups.setdefault(fit_span(lay, len(ref), rate), []).append(c)
    out: list[CylinderEstimate | None] = [None] * len(labels)
    for span_ticks, cols in groups.items():
        start, score_from, end = (grid.row(k) for k in span_ticks)
        steps = grid.row_steps()
        steps = steps if np.isscalar(steps) else steps[start:end]
        problem = problem_from_record(loop_input(ref_raw, pos_raw, u, kp)[:, cols], pos_raw[:, cols],
                                      None if u is None else u[:, cols], kp, steps, command_delay_ticks, start, score_from, end,
                                      None if valid is None else valid[:, cols])
        params, stds, model, rms = fit_group(problem, method, {k: v[cols] for k, v in starts.items()})
        for i, c in enumerate(cols):
            est = make_estimate(labels[c], method, params[i], None if stds is None else stds[i], float(rms[i]),
                                layouts[c], papers[c], slice(start, end), model[i])
            w = layouts[c].window
            est.window_rows, est.span_steps = slice(grid.row(w.start), grid.row(w.stop)), steps
            est.span_input = problem.ref[i]
            est.span_u_before = None if problem.u_before is None else problem.u_before[i]
            out[c] = est
    return out


def layout_of(ref: np.ndarray, label: int, period: int | None, lead_in: int | None) -> SignalLayout:
    try:
        return find_layout(ref, period, lead_in)
    except LayoutError as exc:
        raise LayoutError(f"cylinder {label}: {exc}") from None


def fit_group(problem, method: str, starts: dict[str, np.ndarray]):
    """(params, stds or None, model positions, rms) of one span's cylinders by the method."""
    if method == "oe":
        return best_oe_fit(problem, [starts["paper"], starts["scm"]])
    params = starts[method]
    model = simulate(problem, params)
    rms = np.sqrt(np.mean((model - problem.pos)[:, problem.score_from:] ** 2, axis=1))
    return params, None, model, rms


def best_oe_fit(problem, inits: list[np.ndarray]):
    """OE fits from each start (the paper method's, plain SCM's); per cylinder the one with the smaller misfit.

    The fit is cheap (~10 ms per cylinder), and a second start guards against the paper method's
    pre-processor giving a poor start on a plant it does not suit.
    """
    fits = [fit_oe(problem, init) for init in inits]
    best = np.argmin(np.vstack([f.rms_m for f in fits]), axis=0)
    pick = lambda attr: np.vstack([getattr(fits[b], attr)[c] for c, b in enumerate(best)])  # noqa: E731
    return pick("params"), pick("stds"), pick("model_pos"), np.array([fits[b].rms_m[c] for c, b in enumerate(best)])


def fill_invalid(t: np.ndarray, pos: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Positions with the rows that are not fresh samples replaced by interpolation in time."""
    out = pos.copy()
    for j in range(pos.shape[1]):
        good = valid[:, j]
        if not good.all() and good.sum() >= 2:
            out[~good, j] = np.interp(t[~good], t[good], pos[good, j])
    return out


def loop_input(ref: np.ndarray, pos: np.ndarray, u: np.ndarray | None, kp: float) -> np.ndarray:
    """The reference the model's P law follows: ref itself, or pos + u/Kp when the commands were logged.

    With logged commands the model's command is u_k + Kp (pos_k - y_k) = Kp ((pos_k + u_k/Kp) - y_k):
    exactly Kp (ref_k - y_k) when the controller was the plain P law on the raw LVDT, and otherwise
    the commands the boards really got (a filtered position, a clamp, a supervisor override) plus
    the P law's correction of the model's own error, which keeps the simulated loop from drifting.
    """
    return ref if u is None else pos + u / kp


def law_mismatch_v(ref: np.ndarray, pos: np.ndarray, u: np.ndarray | None, kp: float) -> np.ndarray | None:
    """RMS (V) per column of logged u minus Kp (ref - pos): 0 for the plain P law on the raw LVDT."""
    if u is None:
        return None
    return np.sqrt(np.mean((u - kp * (ref - pos)) ** 2, axis=0))


def make_estimate(label, method, params, stds, rms, layout, paper, span, model) -> CylinderEstimate:
    def direction(k):
        if stds is None:
            return DirectionEstimate(float(params[k]), float(params[k + 1]))
        return DirectionEstimate(float(params[k]), float(params[k + 1]), float(stds[k]), float(stds[k + 1]))
    return CylinderEstimate(label, method, direction(0), direction(2), rms, layout, (float(params[4]), float(params[5])), paper, span, model)


def identify_arrays(t, ref, pos, u, kp: float, command_delay_ticks: int = 1, method: str = DEFAULT_METHOD,
                    period_samples: int | None = None, lead_in_samples: int | None = None) -> CylinderEstimate:
    """Estimates of one cylinder from 1-D arrays (see the module docstring)."""
    ref = np.asarray(ref, float).ravel()
    if np.asarray(pos).size != ref.size or (u is not None and np.asarray(u).size != ref.size) or np.asarray(t).size != ref.size:
        raise EstimateError("t, ref, pos and u must have the same length")
    return identify_record(t, ref[:, None], np.asarray(pos, float).reshape(-1, 1),
                           None if u is None else np.asarray(u, float).reshape(-1, 1), kp, command_delay_ticks,
                           method, [1], period_samples, lead_in_samples)[0]


def direction_entry(est: DirectionEstimate, kp: float, k_ksv: float) -> dict:
    mass, damping = eq21(est.wn, est.zeta, kp, k_ksv)
    return {"wn": est.wn, "zeta": est.zeta, "M_TL": float(mass), "C_TL": float(damping),
            "wn_std": finite_or_none(est.wn_std), "zeta_std": finite_or_none(est.zeta_std)}


def finite_or_none(value: float | None) -> float | None:
    """A standard deviation as JSON carries it: null when unbounded (a singular fit), never Infinity or NaN, which
    strict JSON readers refuse."""
    return None if value is None or not np.isfinite(value) else float(value)


def result_document(estimates: list[CylinderEstimate], kp: float, method: str, k_ksv_expansion: float,
                    k_ksv_retraction: float, **extra) -> dict:
    """The identification.json document (keys fixed by issue #7; extra top-level keys are informative)."""
    return {
        "kp_v_per_m": kp,
        "method": method,
        "cylinders": [
            {"cylinder": e.cylinder,
             "expansion": direction_entry(e.expansion, kp, k_ksv_expansion),
             "retraction": direction_entry(e.retraction, kp, k_ksv_retraction),
             "fit_rms_m": e.fit_rms_m}
            for e in estimates
        ],
        **extra,
    }
