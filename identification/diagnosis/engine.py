"""The diagnosis itself: nominal refit, gap against each cylinder's noise floor, candidate ranking, held-out check."""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field

import numpy as np
import structlog

from identification.diagnosis.data import LogArrays
from identification.diagnosis import locate
from identification.diagnosis.own_rows import OwnRowsFit, has_own_law, keep_better_rows, refit_beside_own_rows
from identification.diagnosis.played_rods import has_rods, refit_with_rebuilt_rods
from identification.diagnosis.coupling import Coupling
from identification.diagnosis.fit import FitResult, fit, refine
from identification.parallel import map_fits, worker_count
from identification.diagnosis.model import (CANDIDATES, COUPLING_COLUMN, FORMS, N_NOM, NOMINAL_LOWER, NOMINAL_UPPER, Candidate, WindowSet,
                                            simulate)
from identification.diagnosis.windows import build_windows, measurement_sigma, window_floor
from rig.cylinder import TABLE3_KP_V_PER_M, coefficients

log = structlog.get_logger("diagnosis")

HORIZON_S = 0.4  # prediction window: several closed-loop time constants, short enough not to drift
FIT_STRIDE_S = 0.2
EVAL_STRIDE_S = 0.05
GAP_FACTOR = 1.5  # a nominal gap above 1.5x the noise floor is real (clean full-sim runs stay below ~1.25x)
MIN_SHRINK = 0.2  # the chosen effect must remove this share of a cylinder's gap above its floor
HOLDOUT_SPLIT = 0.7
MIN_REMOVED_SHARE = 0.1  # a located cylinder loses at least this share of the excess error the best one loses
# candidates scoring within this share of the best are fitted on to convergence before the choice: the lags (delay,
# spool, oil) explain a gap almost alike, and the budget's fits stop at different distances from their minima
POLISH_BAND = 0.2
POLISH_ITERATIONS = 25
# the coupling scale stays at the kinematics' value: in heave the pull is collinear with the leg's own
# acceleration, so a free scale trades against a and b and lets one leg's effect leak into its pull
HELD_ALWAYS = (COUPLING_COLUMN,)
# an estimated coupling whose own limit (what the best candidate leaves on the median cylinder) exceeds this many
# noise floors does not fit the rig: a gap it hides is not `none` (clean stand-in platforms: 1.5-1.6x; 1.4 mm of sensor
# play on two legs, which corrupts every leg's pull and the estimate itself: 8.8x)
STRUCTURE_FITS_WITHIN = 4.0
# the nominal refit on an estimated coupling leaves more than this many noise floors on the median cylinder: sensor
# play suspected, which corrupts every leg's pull as read (coupled stand-in cases with play: 3.55x with 0.75 mm on one
# leg, 7.5-8.9x with 1 mm and more on two; 21 cases without play: 1.53-2.07x, the highest a spool on two legs)
PLAY_SUSPECTED_ABOVE = 3.0


@dataclass
class Settings:
    horizon_s: float = HORIZON_S
    fit_stride_s: float = FIT_STRIDE_S
    eval_stride_s: float = EVAL_STRIDE_S
    gap_factor: float = GAP_FACTOR
    min_shrink: float = MIN_SHRINK
    iterations: int = 10
    progress: bool = True
    polish: bool = True  # the close candidates fitted on to convergence (a second look at a near tie skips it)
    own_rows: bool = True  # own_row_fits, own rows and rebuilt rods (the second look at a near tie skips it too)


@dataclass
class Diagnosis:
    """Everything the report and diagnosis.json are written from."""

    effect: str
    cylinders: list[int]
    direction: str
    holdout_name: str
    holdout_is_split: bool
    cylinder_ids: tuple[int, ...]
    nominal_theta: np.ndarray  # (C, N_NOM) the model the user had (given or identified), in leg-local form
    refit: FitResult  # nominal refit without effect on the fit data
    fits: dict[str, FitResult]
    floor: np.ndarray  # (C,) window noise floor, m
    sigma: np.ndarray  # (C,) measurement noise, m
    fit_gap: np.ndarray  # (C,) nominal refit gap on the fit data, m
    holdout: dict = field(default_factory=dict)  # per model name -> (C,) RMS on held-out windows
    ranking: list[dict] = field(default_factory=list)
    location: dict = field(default_factory=dict)
    per_cylinder: list[dict] = field(default_factory=list)
    windows_holdout: WindowSet | None = None
    windows_fit: WindowSet | None = None
    holdout_logs: list[LogArrays] = field(default_factory=list)
    fit_logs: list[LogArrays] = field(default_factory=list)
    floor_holdout: np.ndarray | None = None
    located_mask: np.ndarray | None = None
    summary: dict = field(default_factory=dict)
    residuals: locate.Residuals | None = None
    spectra: tuple = ()
    regime_ratios: dict = field(default_factory=dict)
    segments: list[dict] = field(default_factory=list)
    timings: dict = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    coupling: Coupling | None = None
    noise_floor: np.ndarray | None = None  # (C,) the window noise floor before any structure limit raised it, m
    structure_ratio: float = 0.0  # the estimated coupling's own limit over the median noise floor (0: not raised)
    own_rows: dict[str, OwnRowsFit] = field(default_factory=dict)  # candidates fitted beside coupling rows of their own

    def held_windows(self, name: str) -> WindowSet:
        """The held-out windows a fit is evaluated in: its own coupling rows' (own_rows), else the shared ones."""
        return self.own_rows[name].windows_held if name in self.own_rows else self.windows_holdout

    def coupling_of(self, name: str) -> Coupling | None:
        return self.own_rows[name].coupling if name in self.own_rows else self.coupling


def progress(settings: Settings, message: str) -> None:
    if settings.progress:
        print(f"diagnose: {message}", file=sys.stderr, flush=True)


def diagnose(ident: LogArrays, runs: list[LogArrays], holdout: LogArrays | None = None,
             nominal: np.ndarray | None = None, settings: Settings | None = None,
             coupling: Coupling | None = None) -> Diagnosis:
    """Name the unmodelled effect behind the gap between logs and the nominal model, and check it held out.

    nominal: (C, 4) rows (a_e, a_r, b_e, b_r) as identified in heave (all legs together); coupling: the
    platform's leg coupling (identification.diagnosis.coupling), None for independent legs.
    """
    settings = settings or Settings()
    started = time.perf_counter()
    coupling = coupling or Coupling.none(ident.pos.shape[0])
    fit_logs, held_logs, held_name, is_split = split_logs(ident, runs, holdout)
    horizon = max(5, int(round(settings.horizon_s * ident.rate_hz)))
    ws_fit = build_windows(fit_logs, horizon, max(1, int(round(settings.fit_stride_s * ident.rate_hz))), coupling)
    ws_held = build_windows(held_logs, horizon, max(1, int(round(settings.eval_stride_s * ident.rate_hz))), coupling)
    progress(settings, f"{ws_fit.x0.shape[1]} fit windows, {ws_held.x0.shape[1]} held-out windows of {horizon} ticks; "
                       f"coupling: {coupling.source}")
    notes = burn_in_notes({"fit": ws_fit, "held-out": ws_held}, {"fit": ", ".join(l.name for l in fit_logs),
                                                                  "held-out": held_name}, horizon, ident.dt)
    for note in notes:
        progress(settings, note)
    if nominal is not None:
        nominal = leg_local(nominal, coupling)
    start = nominal if nominal is not None else structure_start(coupling, ws_fit.n_cyl)
    refit = choose_direction_rule(ws_fit, ws_held, start, settings)
    if nominal is None:
        nominal = refit.theta.copy()
    sigma = measurement_sigma(fit_logs)
    floor = window_floor(sigma, refit.theta[:, 2:4].mean(axis=1), horizon, ident.dt, coupling.rho)
    default_local = leg_local(default_start(ws_fit.n_cyl)[:, :4], coupling)

    def fit_candidate(name: str) -> FitResult:
        # every nominal parameter starts from the model before the refit (which has absorbed part of the effect,
        # its null terms too) and is refit with the effect
        return fit(ws_fit, start, CANDIDATES[name], settings.iterations, held=HELD_ALWAYS,
                   also_from=(refit.theta, default_local))

    progress(settings, f"fitting {len(CANDIDATES)} candidates with the nominal parameters "
                       f"({min(worker_count(), len(CANDIDATES))} at a time)")
    fits = map_fits(fit_candidate, list(CANDIDATES), lambda name: progress(settings, f"fitted {name}"))
    if settings.polish:
        fits = polish_close(ws_fit, fits, refit, refit.rms > settings.gap_factor * floor, settings)
    plan = (horizon, max(1, int(round(settings.fit_stride_s * ident.rate_hz))),
            max(1, int(round(settings.eval_stride_s * ident.rate_hz))), ws_fit.direction_rule)
    own = own_row_fits(fits, fit_logs, held_logs, coupling, plan, refit, floor, settings) if settings.own_rows else {}
    fits = {**fits, **{name: own_fit.result for name, own_fit in own.items()}}
    notes += [own_fit_note(name, own_fit) for name, own_fit in own.items()]
    diag = Diagnosis(effect="none", cylinders=[], direction="none", holdout_name=held_name, holdout_is_split=is_split,
                     cylinder_ids=ident.cylinders, nominal_theta=nominal, refit=refit, fits=fits, floor=floor,
                     sigma=sigma, fit_gap=refit.rms, windows_holdout=ws_held, windows_fit=ws_fit,
                     holdout_logs=held_logs, fit_logs=fit_logs, coupling=coupling, notes=notes, own_rows=own)
    diag.floor_holdout = window_floor(measurement_sigma(held_logs), refit.theta[:, 2:4].mean(axis=1), horizon,
                                      ident.dt, coupling.rho)
    diag.holdout = holdout_gaps(ws_held, diag)
    structure_floor(diag, settings)
    decide(diag, settings)
    progress(settings, "locating the gap in direction, band, regime and time")
    locate_gap(diag)
    diag.summary = summary(diag)
    diag.timings["total_s"] = time.perf_counter() - started
    log.info("diagnosis_done", effect=diag.effect, cylinders=diag.cylinders, seconds=round(diag.timings["total_s"], 2))
    return diag


def own_row_fits(fits: dict[str, FitResult], fit_logs, held_logs, coupling: Coupling, plan: tuple, refit: FitResult,
                 floor: np.ndarray, settings: Settings) -> dict[str, OwnRowsFit]:
    """The candidates an estimated coupling cannot hold, each with a coupling of its own: a law the estimate cannot
    hold (an oil lag lags the damping too) beside coupling rows re-estimated under it (own_rows), on the cylinders
    with a gap whose mean square its first fit lowers by min_shrink at least (on the others its law is not what the
    rows stand beside), kept on the legs where they fit better than the first fit (own_rows.keep_better_rows); a
    sensor form with the coupling re-estimated from the rods it rebuilds (played_rods), where the refit leaves more
    than PLAY_SUSPECTED_ABOVE times the noise floor on the median cylinder."""
    if not coupling.estimated:
        return {}
    gappy = refit.rms > settings.gap_factor * floor
    out = {}
    broken = float(np.median(refit.rms / floor)) > PLAY_SUSPECTED_ABOVE
    for name in (name for name in fits if broken and has_rods(FORMS[name])):
        rebuilt = refit_with_rebuilt_rods(fits[name], fit_logs, held_logs, plan, refit, gappy, settings.iterations,
                                          HELD_ALWAYS)
        if rebuilt is not None:
            progress(settings, f"{name}: the rods of cylinders {rebuilt.cylinders} rebuilt from their readings, the "
                               "coupling re-estimated from them, and refitted in it")
            out[name] = rebuilt
    rows_of = {name: np.flatnonzero(gappy & (fits[name].rms**2 <= (1 - settings.min_shrink) * refit.rms**2))
               for name in fits if has_own_law(FORMS[name])}

    def own_rows_job(name: str) -> tuple[list[int], OwnRowsFit | None]:
        tried = refit_beside_own_rows(fits[name], fit_logs, held_logs, coupling, plan, rows_of[name], refit.theta,
                                      settings.iterations, HELD_ALWAYS)
        return tried.cylinders, keep_better_rows(tried, fits[name], coupling, fit_logs, held_logs, plan)

    # in line: side by side (map_fits) the forked workers' results, windows included, came back slower than the
    # fits themselves (case 5021 warm: 25.0 s against 19.1 s)
    done = {name: own_rows_job(name) for name, rows in rows_of.items() if rows.size}
    for name, (tried_cylinders, own_fit) in done.items():
        worse = sorted(set(tried_cylinders) - set(own_fit.cylinders if own_fit else []))
        if worse:
            progress(settings, f"{name}: coupling rows of its own for cylinders {worse} fit worse than the "
                               "estimate's: kept in the estimate's there")
        if own_fit is None:
            continue
        progress(settings, f"{name}: the coupling rows of cylinders {own_fit.cylinders} re-estimated beside its own "
                           "law, and refitted in them")
        out[name] = own_fit
    return out


def own_fit_note(name: str, own_fit: OwnRowsFit) -> str:
    if own_fit.rebuilt is not None:
        return (f"{name} is fitted with the rods of cylinders {own_fit.cylinders} rebuilt from their readings at its "
                "widths and the coupling re-estimated from them (the play corrupts every leg's pull as read)")
    return (f"{name} is fitted beside coupling rows of its own for cylinders {own_fit.cylinders} (re-estimated from the "
            "fit logs under its law, which the coupling estimate's own law cannot hold)")


def structure_floor(diag: Diagnosis, settings: Settings) -> None:
    """With a coupling estimated from the logs, the coupled model's own limit joins the noise floor.

    The windows take the other legs' pull from their measured motion (accelerations estimated from smoothed
    positions, through the estimated coupling), and on a platform that pull's error leaves every leg a gap above
    the noise that no candidate removes
    (bench/coupled_limit.py measures it; docs/diagnosis.md, "The limit"). The limit is the median over
    the cylinders of what the best candidate leaves on each (fit and held-out data alike): an effect on some legs
    leaves the others' limit, an effect on every leg that a candidate explains leaves the noise floor."""
    if diag.coupling is None or not diag.coupling.estimated or diag.floor.size < 3 or not diag.fits:
        return
    fit_left = np.min([result.rms for result in diag.fits.values()], axis=0)
    held_left = np.min([diag.holdout[name] for name in diag.fits], axis=0)
    fit_limit, held_limit = float(np.median(fit_left)), float(np.median(held_left))
    if fit_limit <= float(np.median(diag.floor)):
        return
    diag.noise_floor = diag.floor.copy()
    diag.structure_ratio = fit_limit / float(np.median(diag.floor))
    diag.floor = np.maximum(diag.floor, fit_limit)
    diag.floor_holdout = np.maximum(diag.floor_holdout, held_limit)
    note = (f"the estimated coupling's own limit: every cylinder's floor raised to what the best candidate leaves on "
            f"the median cylinder ({1e6 * fit_limit:.0f} um fit, {1e6 * held_limit:.0f} um held-out)")
    diag.notes.append(note)
    progress(settings, note)


def burn_in_notes(sets: dict[str, WindowSet], names: dict[str, str], horizon: int, dt: float) -> list[str]:
    """Say so when no window of a set has the backlash candidate's burn-in (its logs are all too short for one)."""
    from identification.diagnosis.windows import BURN_IN_TICKS, START_HALF

    needed_s = (BURN_IN_TICKS + START_HALF + horizon + 2) * dt
    return [f"skipped: the backlash candidate's {BURN_IN_TICKS * dt:g} s burn-in on the {label} data ({names[label]}): "
            f"a log part needs at least {needed_s:.2f} s for one; its {ws.burn_ok.size} windows start the play from "
            "the last clear motion instead"
            for label, ws in sets.items() if ws.burn_ok is not None and ws.burn_ok.size and not ws.burn_ok.any()]


def nominal_refit_rms(logs: list[LogArrays], nominal: np.ndarray | None, coupling: Coupling,
                      settings: Settings | None = None) -> float:
    """RMS (m) of the coupled nominal model refit on the logs' windows (no effect): how well the structure fits."""
    settings = settings or Settings(progress=False)
    ws = build_windows(logs, max(5, int(round(settings.horizon_s * logs[0].rate_hz))),
                       max(1, int(round(settings.fit_stride_s * logs[0].rate_hz))), coupling)
    start = leg_local(nominal, coupling) if nominal is not None else structure_start(coupling, ws.n_cyl)
    ws.direction_rule = "motion"
    result = fit(ws, start, None, max(3, settings.iterations // 2), held=HELD_ALWAYS)
    return float(np.sqrt(np.mean(result.rms**2)))


def choose_direction_rule(ws_fit: WindowSet, ws_held: WindowSet, start: np.ndarray, settings: Settings) -> FitResult:
    """Refit the nominal under both direction rules and keep the one that fits better (sets both window sets)."""
    def fit_rule(rule: str) -> FitResult:  # a short fit decides, the chosen rule's fit then continues
        ws_fit.direction_rule = rule
        return fit(ws_fit, start, None, max(3, settings.iterations // 2), held=HELD_ALWAYS)

    results = map_fits(fit_rule, ["motion", "spool"])
    best = min(results, key=lambda r: float(np.sum(results[r].rms**2)))
    ws_fit.direction_rule = ws_held.direction_rule = best
    results[best] = fit(ws_fit, results[best].theta, None, max(3, settings.iterations // 2), held=HELD_ALWAYS)
    progress(settings, f"direction rule '{best}' (nominal refit RMS {1e6 * np.sqrt(np.mean(results[best].rms**2)):.0f} um)")
    return results[best]


def leg_local(rows: np.ndarray, coupling: Coupling) -> np.ndarray:
    """Heave-identified (a_e, a_r, b_e, b_r) rows -> leg-local model rows (force per own mass), null 0, full pull."""
    rows = np.asarray(rows, float)[:, :4] * coupling.heave_factor[:, None]
    kappa = np.where(np.any(coupling.rho != 0, axis=1), 1.0, 0.0)
    return np.c_[rows, np.zeros((rows.shape[0], N_NOM - 5)), kappa]


def structure_start(coupling: Coupling, n_cyl: int) -> np.ndarray:
    """The refit's start without a nominal: the own laws the coupling estimate found beside it (already leg-local),
    else Table 3 made leg-local. From Table 3 the refit of an estimated coupling took more than its iterations."""
    if coupling.own_law is None:
        return leg_local(default_start(n_cyl)[:, :4], coupling)
    rows = np.clip(coupling.own_law, NOMINAL_LOWER[:4], NOMINAL_UPPER[:4])
    kappa = np.where(np.any(coupling.rho != 0, axis=1), 1.0, 0.0)
    return np.c_[rows, np.zeros((n_cyl, N_NOM - 5)), kappa]


def default_start(n_cyl: int) -> np.ndarray:
    """A typical Table 3 cylinder at the table's Kp (wn 15.3 / 13.2 rad/s, zeta 0.7 / 0.8) as (a_e, a_r, b_e, b_r)."""
    a_e, b_e = coefficients(15.3, 0.7, TABLE3_KP_V_PER_M)
    a_r, b_r = coefficients(13.2, 0.8, TABLE3_KP_V_PER_M)
    return np.tile([a_e, a_r, b_e, b_r] + [0.0] * (N_NOM - 4), (n_cyl, 1))


def split_logs(ident, runs, holdout):
    """Fit logs, held-out logs, the held-out name, and whether it is a time split of the last run."""
    if holdout is not None:
        return [ident, *runs], [holdout], holdout.name, False
    *others, last = runs
    head, tail = last.split(HOLDOUT_SPLIT)
    return [ident, *others, head], [tail], f"time split of {last.name}: last {100 - 100 * HOLDOUT_SPLIT:.0f}%", True


def holdout_gaps(ws: WindowSet, diag: Diagnosis) -> dict[str, np.ndarray]:
    """RMS window error on the held-out data of the user's nominal, the refit nominal and every candidate."""
    out = {"nominal": rms(ws, diag.nominal_theta, None), "refit": rms(ws, diag.refit.theta, None)}
    for name, result in diag.fits.items():
        out[name] = rms(diag.held_windows(name), result.theta, result.candidate)
    return out


def rms(ws: WindowSet, theta: np.ndarray, candidate: Candidate | None) -> np.ndarray:
    err = simulate(ws, theta, candidate) - ws.y
    return np.sqrt(np.mean(err.reshape(err.shape[0], -1) ** 2, axis=1))


def polish_close(ws_fit: WindowSet, fits: dict[str, FitResult], refit: FitResult, gappy: np.ndarray,
                 settings: Settings) -> dict[str, FitResult]:
    """The candidates within POLISH_BAND of the best score, fitted on until they converge (the rest as they are).

    A lag's form also starts from the lag each other close lag found: their fits reach the same low-frequency lag
    by different paths, and the spool's two parameters stall in a curved valley a delay's one parameter does not."""
    if not gappy.any():
        return fits
    scores = {name: gain_score(result, refit, gappy) for name, result in fits.items()}
    top = max(scores.values())
    close = [name for name, s in scores.items() if top > 0 and s >= (1 - POLISH_BAND) * top]
    if len(close) < 2:
        return fits
    progress(settings, f"fitting {', '.join(close)} on to convergence (within {100 * POLISH_BAND:.0f} % of the best)")
    rows = np.flatnonzero(gappy)
    polished = map_fits(lambda name: refine(ws_fit, fits[name], POLISH_ITERATIONS, HELD_ALWAYS, rows,
                                            same_lag_starts(fits, close, name)), close)
    return {**fits, **polished}


def same_lag_starts(fits: dict[str, FitResult], close: list[str], name: str) -> tuple[np.ndarray, ...]:
    """Start points of a lag candidate at the low-frequency lag of each other close lag candidate (its nominal too)."""
    form = FORMS[name]
    if form.lag_s(fits[name].theta[:, N_NOM:]) is None:
        return ()
    starts = []
    for other in close:
        lag = FORMS[other].lag_s(fits[other].theta[:, N_NOM:])
        if other != name and lag is not None:
            starts.append(np.c_[fits[other].theta[:, :N_NOM], form.with_lag(lag)])
    return tuple(starts)


def score(diag: Diagnosis, name: str, cyl_mask: np.ndarray) -> float:
    """BIC-like gain of a candidate over the refit nominal on the fit data, summed over the masked cylinders."""
    return gain_score(diag.fits[name], diag.refit, cyl_mask)


def gain_score(result: FitResult, refit: FitResult, cyl_mask: np.ndarray) -> float:
    n_eff = result.n_points / 10.0  # residuals along one window are strongly correlated
    gain = n_eff * np.log(refit.rms**2 / np.maximum(result.rms**2, 1e-30))
    return float(np.sum((gain - result.candidate.k * np.log(n_eff))[cyl_mask]))


def decide(diag: Diagnosis, settings: Settings) -> None:
    """Choose effect and cylinders; rank all candidates; per-cylinder gaps on the held-out data."""
    gappy = diag.fit_gap > settings.gap_factor * diag.floor
    diag.per_cylinder = per_cylinder_gaps(diag)
    scores = {name: score(diag, name, gappy) for name in diag.fits} if gappy.any() else {n: 0.0 for n in diag.fits}
    order = sorted(scores, key=scores.get, reverse=True)
    order = parsimonious_first(order, scores)
    best = order[0]
    located = located_cylinders(diag, best, gappy, settings)
    if gappy.any() and located.any():
        runner_up, note = held_out_breaks_near_tie(diag, order, scores, located)
        chosen = located_cylinders(diag, runner_up, gappy, settings) if runner_up else located
        if runner_up and chosen.any():  # (a runner-up that locates nothing leaves the best standing)
            order = [runner_up, *[n for n in order if n != runner_up]]
            best, located = runner_up, chosen
            diag.notes.append(note)
    if not gappy.any():
        diag.effect, mask = "none", np.zeros_like(gappy)
    elif not located.any():
        diag.effect, mask = "unexplained", gappy
    else:
        diag.effect, mask = best, located
    if diag.effect in diag.fits and worsens_holdout(diag, diag.effect, mask):
        # an effect whose fit makes the held-out gap worse explains nothing: never the answer (issue 15)
        held_gappy = diag.holdout["nominal"] > settings.gap_factor * diag.floor_holdout
        diag.notes.append(f"{best} fits the fit logs but makes the held-out gap worse on cylinders "
                          f"{[int(c) for c in np.array(diag.cylinder_ids)[mask]]}: not taken")
        diag.effect, mask = ("unexplained", gappy & held_gappy) if (gappy & held_gappy).any() else ("none", np.zeros_like(gappy))
    if diag.effect == "none" and diag.structure_ratio > STRUCTURE_FITS_WITHIN:
        diag.effect, mask = "unexplained", diag.fit_gap > settings.gap_factor * diag.noise_floor
        diag.notes.append(f"the estimated coupling leaves {diag.structure_ratio:.1f}x the noise floor on the median "
                          f"cylinder with every candidate (a fitting coupled model: under {STRUCTURE_FITS_WITHIN:g}x): the "
                          "platform's structure is not understood, so the gap it hides is unexplained, not `none`")
    diag.located_mask = mask
    diag.cylinders = [int(c) for c in np.array(diag.cylinder_ids)[mask]]
    diag.ranking = ranking(diag, order, scores, mask if mask.any() else np.ones_like(mask))


def located_cylinders(diag: Diagnosis, name: str, gappy: np.ndarray, settings: Settings) -> np.ndarray:
    """The gappy cylinders whose gap the candidate closes (min_shrink, and a fair share of its best)."""
    share = np.where(gappy, closed_share(diag, name), 0.0)
    # a cylinder disturbed only through the platform keeps most of its gap, and what the effect removes there is
    # small next to what it removes on the cylinder carrying it (a sensor effect corrupts the neighbours' pull)
    removed = share * np.maximum(diag.fit_gap**2 - diag.floor**2, 0.0)
    located = (gappy & (share >= max(settings.min_shrink, 0.35 * share.max()))
               & (removed >= MIN_REMOVED_SHARE * removed.max()))
    rebuilt = diag.own_rows[name].rebuilt if name in diag.own_rows else None
    if rebuilt is not None:  # rebuilt rods fix every leg's pull: the effect is on the legs whose rods were rebuilt
        located = gappy & rebuilt & (share >= settings.min_shrink)
    return located


# a runner-up scoring within this share of the best on the fit data, whose held-out gap on the best's cylinders is
# smaller by HELD_OUT_CLEARLY, is taken instead: the fit data cannot break that tie and the held-out run can. An oil
# lag on one leg of a platform, each lag beside coupling rows of its own: the delay 1-3 % ahead on the fit data
# (its identification record moves the legs in heave, where the lags look alike), the oil lag's held-out gap
# 26-30 % smaller (bench case 5023, the short-log test). On the other 46 cases of the benches of seeds 3 (independent)
# and 4, 5 (coupled) no runner-up within 5-10 % of the best score was 10-20 % better held out (a spool and a delay
# differ by 1-6 % there); with a band of 20 % and 10 % better, a spool on one leg would have gone to the delay
HELD_OUT_TIE_BAND = 0.05
HELD_OUT_CLEARLY = 0.15


def held_out_breaks_near_tie(diag: Diagnosis, order: list[str], scores: dict,
                             mask: np.ndarray) -> tuple[str | None, str]:
    """A close runner-up the held-out data clearly prefer to the best (HELD_OUT_TIE_BAND), and the note saying so;
    (None, "") where there is none."""
    best = order[0]
    if scores[best] <= 0:
        return None, ""

    def held(name: str) -> float:
        return float(np.sqrt(np.mean(diag.holdout[name][mask] ** 2)))

    close = [n for n in order[1:] if scores[n] >= (1 - HELD_OUT_TIE_BAND) * scores[best]
             and held(n) < (1 - HELD_OUT_CLEARLY) * held(best)]
    if not close:
        return None, ""
    chosen = min(close, key=held)
    return chosen, (f"{best} and {chosen} fit the fit logs within {100 * (1 - scores[chosen] / scores[best]):.1f} % of "
                    f"each other, and {chosen} leaves {1e6 * held(chosen):.0f} um on the held-out data against "
                    f"{1e6 * held(best):.0f} um: {chosen} taken (the held-out data broke a tie the fit data could not, "
                    "so its held-out shrink is not independent of the choice)")


def worsens_holdout(diag: Diagnosis, effect: str, mask: np.ndarray) -> bool:
    """The effect's held-out gap over the masked cylinders is larger than the nominal's."""
    before = float(np.sqrt(np.mean(diag.holdout["nominal"][mask] ** 2)))
    after = float(np.sqrt(np.mean(diag.holdout[effect][mask] ** 2)))
    return after > before


def locate_gap(diag: Diagnosis) -> None:
    """Direction, band, regime and segments of the gap on the fit data (located cylinders, else all)."""
    mask = diag.located_mask if diag.located_mask.any() else np.ones_like(diag.located_mask)
    chosen = diag.fits.get(diag.effect)
    after_theta = chosen.theta if chosen else diag.refit.theta
    candidate = chosen.candidate if chosen else None
    res = locate.dense_residuals(diag.fit_logs, diag.windows_fit.direction_rule, diag.refit.theta, after_theta,
                                 candidate, mask, diag.coupling, diag.coupling_of(diag.effect))
    band_hz, f, p_before, p_after = locate.band(res, explained=chosen is not None)
    regime, ratios = locate.regime(res, band_hz)
    diag.residuals, diag.spectra, diag.regime_ratios = res, (f, p_before, p_after), ratios
    diag.segments = locate.segments(res, [log.name for log in diag.fit_logs])
    if diag.effect == "none":
        diag.location = {"cylinders": [], "direction": "none", "band_hz": [0.0, 0.0], "regime": "none"}
        return
    direction = locate.direction(res) if chosen else "both"
    diag.direction = direction
    diag.location = {"cylinders": diag.cylinders, "direction": direction, "band_hz": band_hz, "regime": regime}


def summary(diag: Diagnosis) -> dict:
    """diagnosis.json, keys as fixed by issue #8; gap figures over the located cylinders on the held-out data."""
    mask = diag.located_mask if diag.located_mask.any() else np.ones_like(diag.located_mask)
    before = float(np.sqrt(np.mean(diag.holdout["nominal"][mask] ** 2)))
    after = float(np.sqrt(np.mean(diag.holdout[diag.effect][mask] ** 2))) if diag.effect in diag.fits else before
    return {
        "effect": diag.effect,
        "location": diag.location,
        "gap_before_rms_m": before,
        "gap_after_rms_m": after,
        "shrink_pct": 100.0 * (1.0 - after / before) if before > 0 else 0.0,
        "noise_floor_rms_m": float(np.sqrt(np.mean(diag.floor_holdout[mask] ** 2))),
        "holdout": diag.holdout_name,
        "ranking": [{k: row[k] for k in ("effect", "cylinders", "params", "holdout_gap_after_rms_m", "shrink_pct", "weight")}
                    for row in diag.ranking],
        "per_cylinder": diag.per_cylinder,
    }


NEAR_TIE = 0.01  # scores this close are a tie the data cannot break (delay vs spool: 1-2 % apart either way)


def parsimonious_first(order: list[str], scores: dict) -> list[str]:
    """On a near tie of the top two, the candidate with fewer parameters first (delay before a two-parameter spool)."""
    if len(order) < 2 or scores[order[0]] <= 0:
        return order
    first, second = order[0], order[1]
    tie = scores[first] - scores[second] <= NEAR_TIE * abs(scores[first])
    if tie and CANDIDATES[second].k < CANDIDATES[first].k:
        return [second, first, *order[2:]]
    return order


def closed_share(diag: Diagnosis, name: str) -> np.ndarray:
    """Share of each cylinder's fit-data gap above its floor that the candidate removes."""
    excess = np.maximum(diag.fit_gap**2 - diag.floor**2, 1e-30)
    after = np.maximum(diag.fits[name].rms**2 - diag.floor**2, 0.0)
    return 1.0 - after / excess


def ranking(diag: Diagnosis, order: list[str], scores: dict, mask: np.ndarray) -> list[dict]:
    top = max(scores.values())
    weights = {n: np.exp(np.clip((scores[n] - top) / 2, -700, 0)) for n in order}
    total = sum(weights.values())
    before = float(np.sqrt(np.mean(diag.holdout["nominal"][mask] ** 2)))
    rows = []
    for name in order:
        after = float(np.sqrt(np.mean(diag.holdout[name][mask] ** 2)))
        cand = diag.fits[name].candidate
        params = {p: [float(v) for v in diag.fits[name].theta[mask, N_NOM + i]] for i, p in enumerate(cand.params)}
        rows.append({"effect": name, "cylinders": [int(c) for c in np.array(diag.cylinder_ids)[mask]], "params": params,
                     "holdout_gap_after_rms_m": after, "shrink_pct": 100 * (1 - after / before) if before else 0.0,
                     "weight": float(weights[name] / total), "score": scores[name]})
    return rows


def per_cylinder_gaps(diag: Diagnosis) -> list[dict]:
    ws = diag.windows_holdout
    err = simulate(ws, diag.nominal_theta, None) - ws.y
    rows = []
    for c, cyl in enumerate(diag.cylinder_ids):
        expanding = ws.velocity[c] >= 0
        e = err[c]
        rows.append({"cylinder": int(cyl), "gap_rms_m": float(np.sqrt(np.mean(e**2))),
                     "expansion_rms_m": float(np.sqrt(np.mean(e[expanding] ** 2))) if expanding.any() else 0.0,
                     "retraction_rms_m": float(np.sqrt(np.mean(e[~expanding] ** 2))) if (~expanding).any() else 0.0})
    return rows
