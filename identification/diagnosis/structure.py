"""The rig's structure a diagnosis runs on, checked against the logs: the command timing and the leg coupling.

Timing: as `identify --from-log` finds it (identification/timing.py), from the ident log, and used for
every log of the diagnosis (one logging loop wrote them). Coupling: a configured or recorded geometry
is used as given (and its measured scale reported beside it); a log of an unknown rig gets the paper
rig's pattern only at the scale the data support (coupling_fit.py): none for independent legs.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from identification.diagnosis.coupling import Coupling, for_logs
from identification.diagnosis.coupling_fit import (INDEPENDENT_BELOW, MatrixEstimate, coupling_estimate, measure_scale,
                                                   scaled)
from identification.diagnosis.data import LogArrays
from identification.from_log import p_gain_of, timing_search
from identification.timing import Timing, TimingSearch


def ident_timing_search(ident: LogArrays, insisted: int | None = None) -> TimingSearch | None:
    """The search for the timing the ident log's data support (timing.TimingSearch), or None when its commands
    follow no P law (then as stated)."""
    kp = ident.kp_v_per_m
    if not kp:
        return None
    stated = ident.metadata.get("command_delay_ticks")
    t = np.arange(ident.n) * ident.dt
    return timing_search(t, ident.ref.T, ident.pos.T, ident.u.T, kp, list(ident.cylinders),
                         None if stated is None else int(stated), insisted)


def timing_and_structure(ident: LogArrays, real: LogArrays, search: TimingSearch | None, nominal, cfg=None,
                         cfg_name: str = "") -> tuple[Timing | None, Coupling, dict, bool]:
    """resolve_structure under the timing the search settles on (TimingSearch.settle: the whole ticks first, the
    fractional search only where no coupled model decides). (timing, coupling, the report's coupling object, True
    when the coupled model decided the timing)."""
    def resolve(timing: Timing | None):
        logs = with_timing([ident, real], timing)
        return resolve_structure(logs[0], logs, timing, nominal, cfg, cfg_name)

    if search is None:
        return (*resolve(None), False)
    (timing, coupling, report), by_coupling = search.settle(resolve)
    return timing, coupling, report, by_coupling


PRIOR_AGREES = 0.2  # a measured scale within 20 % of 1 is the prior pattern itself (the regression's spread)
UNDECIDED_RATIO = 1.1  # oe fits of both conventions within 10 %: the uncoupled model cannot tell (a coupled platform)


def undecided(timing: Timing | None) -> bool:
    return timing is not None and timing.conventions_within(UNDECIDED_RATIO)


def coupled_timing(timing: Timing, logs: list[LogArrays], nominal, couplings: dict[int, Coupling]) -> Timing:
    """Decide the convention with the coupled model when the uncoupled fits cannot: each convention's refit with the
    coupling estimated under it, the better."""
    from identification.diagnosis.engine import nominal_refit_rms
    from identification.timing import decide

    rms = {d: nominal_refit_rms(with_timing(logs, replace(timing, command_delay_ticks=d)), nominal, couplings[d])
           for d in (0, 1)}
    delay, source = decide(rms, min(rms, key=rms.get), timing.stated, timing.insisted)
    by_delay = {"0": rms[0], "1": rms[1]}  # the coupled model's refit RMS replaces the uncoupled fits
    return replace(timing, command_delay_ticks=delay, source=source, fit_rms_m_by_delay=by_delay, excess_delay_s=0.0)


def with_inferred_kp(ident: LogArrays) -> tuple[LogArrays, str]:
    """The ident log with Kp from its own commands when it states none (u = Kp (ref - pos)), and a note."""
    if ident.kp_v_per_m:
        return ident, ""
    kp = p_gain_of(ident.ref.T, ident.pos.T, ident.u.T)
    if kp is None:
        return ident, f"{ident.name} states no Kp and its commands follow no P law"
    return replace(ident, kp_v_per_m=kp), f"{ident.name} states no Kp; inferred Kp = {kp:.4g} V/m from its commands"


def with_timing(logs: list[LogArrays | None], timing: Timing | None) -> list[LogArrays | None]:
    """The logs with the command delay the data support (unchanged when timing is None)."""
    if timing is None:
        return logs
    return [None if log is None else replace(log, command_delay_ticks=timing.command_delay_ticks) for log in logs]


def resolve_structure(ident: LogArrays, fit_logs: list[LogArrays], timing: Timing | None, nominal,
                      cfg=None, cfg_name: str = "") -> tuple[Timing | None, Coupling, dict]:
    """The timing and coupling to diagnose with, and the report's `coupling` object.

    A configured or recorded rig keeps its kinematics' coupling (the estimate is reported beside it). A log of an
    unknown rig gets the coupling the data support (coupling_fit.estimate_matrix) under the uncoupled fits'
    timing; when that finds the legs coupled, the uncoupled fits were the wrong model to time it with, so the
    coupling is estimated under each convention and the coupled refit decides."""
    pattern = for_logs(ident, cfg, cfg_name)
    known = cfg is not None or isinstance((ident.metadata or {}).get("config"), dict)
    if not np.any(pattern.rho) or known:
        coupling, report = resolve_coupling(ident, fit_logs, cfg, cfg_name)
        if undecided(timing) and np.any(coupling.rho):
            timing = coupled_timing(timing, fit_logs, nominal, {0: coupling, 1: coupling})
        return timing, coupling, report
    first = timing.command_delay_ticks if timing else fit_logs[0].command_delay_ticks
    coupling, report, plain, hidden = structure_estimate(timed(fit_logs, timing, first), pattern)
    if not np.any(coupling.rho):
        return timing, coupling, report
    found = {first: (coupling, report, plain)}
    if timing is not None and not timing.insisted:
        other = 1 - first
        found[other] = coupling_estimate(timed(fit_logs, timing, other), pattern)
        timing = equation_error_timing(timing, {d: est for d, (_, _, est) in found.items()}, fit_logs[0].dt)
    delay = timing.command_delay_ticks if timing else first
    if hidden and delay == first:  # structure_estimate made this very estimate beside the effect shapes
        return timing, coupling, report
    coupling, report, _ = coupling_estimate(timed(fit_logs, timing, delay), pattern, own_effects=True)
    return timing, coupling, {**report, "note": report["note"] + hidden} if np.any(coupling.rho) else report


def structure_estimate(logs: list[LogArrays], pattern: Coupling) -> tuple[Coupling, dict, MatrixEstimate, str]:
    """coupling_estimate beside the legs' plain laws (what times the logs) and, where that finds the legs independent,
    beside their own effect shapes too: an effect on every leg (friction, the rule on a real rig) leaves each plain law
    a residual that the other legs' signals fit as well out of step as in step, which hides a platform (the coupled
    stand-in with 150 N of friction and a 50 N Stribeck bump on every leg: 15 % explained plainly, 77 % beside the
    effect shapes; independent legs stay at 0-2 % either way). (coupling, report, the plain estimate, and what to add
    to the coupling's note when the effect shapes found the platform: else "")."""
    coupling, report, plain = coupling_estimate(logs, pattern)
    if np.any(coupling.rho):
        return coupling, report, plain, ""
    seen, seen_report, _ = coupling_estimate(logs, pattern, own_effects=True)
    if not np.any(seen.rho) or seen_report["source"] != "inferred":
        # "assumed" is the effect shapes' own columns taking the motion's separable share below what tells the
        # coupling (legs moving alike: 0.21 plainly, 0.06 beside them): that is no platform found
        return coupling, report, plain, ""
    hidden = (f"; seen beside the legs' own effect shapes (beside their plain laws the others' motion explains "
              f"{100 * plain.explained_share:.0f} %, which reads as independent legs)")
    return seen, {**seen_report, "note": seen_report["note"] + hidden}, plain, hidden


def platform_structure(ident: LogArrays, timing: Timing | None) -> tuple[Timing | None, str, dict | None]:
    """The ident log's coupling, and its timing checked for a coupled platform (identify --from-log): when the legs of
    a log of an unknown rig are coupled, the coupled model's one-tick error decides the convention (unless the user
    insisted on one). (timing, a note, empty when the timing stands; the `coupling` object as diagnosis.json has it,
    None when fewer than six legs are logged: the others' motion is unknown)."""
    if tuple(sorted(ident.cylinders)) != (1, 2, 3, 4, 5, 6):
        return timing, "", None
    pattern = for_logs(ident)
    first = timing.command_delay_ticks if timing else ident.command_delay_ticks
    coupling, report, est, _ = structure_estimate(timed([ident], timing, first), pattern)
    if report["source"] != "inferred" or not np.any(coupling.rho) or timing is None or timing.insisted:
        return timing, "", report
    _, _, other = coupling_estimate(timed([ident], timing, 1 - first), pattern)
    decided = equation_error_timing(timing, {first: est, 1 - first: other}, ident.dt)
    if decided.command_delay_ticks != first:
        report = structure_estimate(timed([ident], timing, 1 - first), pattern)[1]
    return decided, (f"the legs are coupled through a platform ({report['note']}): the command timing is decided by "
                     "the coupled model's one-tick prediction error (fit_rms_m_by_delay holds it)"), report


def one_tick_rms_by_leg(est: MatrixEstimate, dt: float) -> np.ndarray:
    """The coupled model's one-tick position error per leg, m: its band-limited acceleration residual held over a
    tick."""
    per_leg = est.n_samples / max(len(est.rss_by_leg), 1)
    return 0.5 * dt * dt * np.sqrt(np.asarray(est.rss_by_leg) / max(per_leg, 1))


def paired_one_tick_rms(estimates: dict[int, MatrixEstimate], dt: float) -> dict[int, float]:
    """Each convention's one-tick error, compared leg by leg: the median leg's level (the geometric mean of its two
    errors), split between the conventions by the median over the legs of each leg's own ratio.

    A lag on some legs (a spool, an oil lag) reads as a tick there; with each convention's median taken on its own,
    those legs became the middle ones under one convention and not under the other (an oil lag on legs 3, 5: the
    four other legs fitted 0 ticks better by 12-21 %, the medians 1 tick better by 2.5 %). The ratio of the two
    values returned is the median leg's ratio, so it decides as a vote of the legs."""
    (d0, e0), (d1, e1) = sorted(estimates.items())
    rms0, rms1 = one_tick_rms_by_leg(e0, dt), one_tick_rms_by_leg(e1, dt)
    level = float(np.median(np.sqrt(rms0 * rms1)))
    ratio = float(np.median(rms1 / np.maximum(rms0, 1e-300)))
    return {d0: float(level / np.sqrt(ratio)), d1: float(level * np.sqrt(ratio))}


# the coupled regression's conventions within 5 % are a near tie: on the bench's coupled stand-ins (ident records) the
# wrong one leaves 1.23x the right one's one-tick error on the clean rig, 1.06-1.16x with a lag on one or two legs; 2-3 %
# came with sensor play on two legs, which corrupts every leg's regression (bench case 4016: 3 %, the wrong way)
COUPLED_BARELY_APART = 1.05


def equation_error_timing(timing: Timing, estimates: dict[int, MatrixEstimate], dt: float) -> Timing:
    """Decide the convention of a coupled platform by the coupled regression's fit under each (coupling_fit.estimate_matrix).

    The coupled model, each leg's own force law beside every other leg's acceleration, stroke and their products,
    is fitted tick by tick in the platform's band with the command 0 and 1 tick late; the wrong convention leaves a
    tick of every command's effect unexplained. The windows' output-error refit cannot tell (its error is that of
    0.4 s of drift, where a tick is a small part), nor can the uncoupled fits (they see the pull as a lag). The legs
    are compared one by one (paired_one_tick_rms)."""
    from identification.timing import decide

    rms = paired_one_tick_rms(estimates, dt)
    delay, source = decide(rms, min(rms, key=rms.get), timing.stated, timing.insisted)
    by_delay = {"0": rms[0], "1": rms[1]}  # the coupled model's one-tick error replaces the uncoupled fits
    return replace(timing, command_delay_ticks=delay, source=source, fit_rms_m_by_delay=by_delay, excess_delay_s=0.0,
                   near_tie_ratio=COUPLED_BARELY_APART)


def timed(logs: list[LogArrays], timing: Timing | None, delay: int) -> list[LogArrays]:
    """The logs with the command `delay` ticks late."""
    return [replace(log, command_delay_ticks=delay) for log in logs]


def estimated_coupling(logs: list[LogArrays], paper: Coupling) -> tuple[Coupling, dict]:
    """The coupling of an unknown rig from its logs: none, the estimated matrix, or (legs moving alike) the paper rig's."""
    coupling, report, _ = coupling_estimate(logs, paper)
    return coupling, report


def resolve_coupling(ident: LogArrays, fit_logs: list[LogArrays], cfg=None, cfg_name: str = "") -> tuple[Coupling, dict]:
    """The coupling to diagnose with and the report's `coupling` object (scale, payload_kg, source, measured_scale)."""
    pattern = for_logs(ident, cfg, cfg_name)
    known = cfg is not None or isinstance((ident.metadata or {}).get("config"), dict)
    measured = measure_scale(fit_logs, pattern)
    report = {"measured_scale": measured.scale, "separable_share": round(measured.separable_share, 3)}
    if not np.any(pattern.rho):  # fewer than six legs logged: the others' accelerations are unknown
        return pattern, {"scale": 0.0, "payload_kg": None, "source": "assumed", **report,
                         "note": "fewer than six cylinders logged: legs taken as independent"}
    if known:
        payload = float(cfg.payload.mass_kg) if cfg is not None else config_payload(ident)
        return pattern, {"scale": 1.0, "payload_kg": payload, "source": "config", **report, "note": pattern.source}
    if measured.scale is None:
        return pattern, {"scale": 1.0, "payload_kg": None, "source": "assumed", **report,
                         "note": f"the logs cannot tell the coupling (legs moving alike): {pattern.source}"}
    if measured.scale < INDEPENDENT_BELOW:
        note = f"independent legs: the data support a coupling scale of {measured.scale:.2f} of the paper rig's"
        return scaled(pattern, measured.scale, note), {"scale": 0.0, "payload_kg": None, "source": "inferred", **report,
                                                       "note": note}
    if abs(measured.scale - 1.0) <= PRIOR_AGREES:  # within what the regression can tell: keep the prior as it is
        note = f"the data agree with the paper rig's coupling (measured scale {measured.scale:.2f}): used as it is"
        return replace(pattern, source=note), {"scale": 1.0, "payload_kg": None, "source": "inferred", **report, "note": note}
    note = f"the paper rig's coupling pattern at the scale the data support ({measured.scale:.2f})"
    return scaled(pattern, measured.scale, note), {"scale": measured.scale, "payload_kg": None, "source": "inferred",
                                                   **report, "note": note}


def config_payload(ident: LogArrays) -> float:
    """The payload mass of the config recorded in the ident log (the schema's default when it gives none)."""
    from rig.config import PayloadSection

    payload = ((ident.metadata or {}).get("config") or {}).get("payload", {})
    mass = payload.get("mass_kg") if isinstance(payload, dict) else None
    return float(mass) if isinstance(mass, (int, float)) else float(PayloadSection().mass_kg)
