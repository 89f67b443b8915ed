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
from identification.diagnosis.coupling_fit import INDEPENDENT_BELOW, measure_scale, scaled
from identification.diagnosis.data import LogArrays
from identification.from_log import p_gain_of, record_timing
from identification.timing import Timing


def ident_timing(ident: LogArrays, insisted: int | None = None) -> Timing | None:
    """The timing the ident log's data support, or None when its commands follow no P law (then as stated)."""
    kp = ident.kp_v_per_m
    if not kp:
        return None
    stated = ident.metadata.get("command_delay_ticks")
    t = np.arange(ident.n) * ident.dt
    return record_timing(t, ident.ref.T, ident.pos.T, ident.u.T, kp, list(ident.cylinders),
                         None if stated is None else int(stated), insisted)


PRIOR_AGREES = 0.2  # a measured scale within 20 % of 1 is the prior pattern itself (the regression's spread)
UNDECIDED_RATIO = 1.1  # oe fits of both conventions within 10 %: the uncoupled model cannot tell (a coupled platform)


def undecided(timing: Timing | None) -> bool:
    rms = timing.fit_rms_m_by_delay if timing is not None else {}
    return timing is not None and max(rms["0"], rms["1"]) < UNDECIDED_RATIO * min(rms["0"], rms["1"])


def coupled_timing(timing: Timing, logs: list[LogArrays], nominal, coupling: Coupling) -> Timing:
    """Decide the convention with the coupled model when the uncoupled fits cannot (the refit of both, the better)."""
    from identification.diagnosis.engine import nominal_refit_rms
    from identification.timing import decide

    rms = {d: nominal_refit_rms(with_timing(logs, replace(timing, command_delay_ticks=d)), nominal, coupling) for d in (0, 1)}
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
