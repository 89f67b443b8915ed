"""What identify --from-log says about its per-leg estimates when the log's legs turn out coupled through a platform.

The estimators fit one second-order model per leg. On a platform whose legs a run moves differently, each leg
also carries the pull of the others (their accelerations through the platform's inertia, its weight as it
tilts), which no per-leg model holds: the fit leaves millimetres where an independent leg fits to its noise, and
some parameters drift to where nothing bounds them. The numbers are still written (they are what this run shows
per leg), with the coupling found beside them, and this says plainly what they are not.
"""
from __future__ import annotations

import numpy as np

UNUSABLE_RELATIVE_STD = 0.5  # an estimate whose standard deviation is half its value or more says nothing


def unusable_cylinders(estimates) -> list[int]:
    """Cylinders with a wn or zeta of unbounded or very wide uncertainty (either direction)."""
    bad = []
    for e in estimates:
        for d in (e.expansion, e.retraction):
            spreads = [(d.wn_std, d.wn), (d.zeta_std, d.zeta)]
            if any(std is None or not np.isfinite(std) or std >= UNUSABLE_RELATIVE_STD * abs(value)
                   for std, value in spreads):
                bad.append(e.cylinder)
                break
    return bad


def is_platform(coupling: dict | None) -> bool:
    """The `coupling` object says the legs pull on each other, as the data show (not assumed)."""
    return bool(coupling) and coupling.get("source") == "inferred" and float(coupling.get("scale", 0.0)) != 0.0


def caveat(estimates, coupling: dict | None, timing: dict | None = None) -> str:
    """One warning for stderr and the report; empty when the legs are independent. timing: identification.json's."""
    if not is_platform(coupling):
        if coupling and coupling.get("source") == "assumed":
            return ("the legs moved alike, so this run cannot show whether a platform couples them: the estimates are "
                    "what each leg shows in this motion (on a platform, with its share of the load)") + timing_doubt(timing)
        return ""
    rms_mm = [1e3 * e.fit_rms_m for e in estimates]
    text = (f"the legs are coupled through a platform ({strength(coupling)}), and this run "
            f"moves them differently, so each leg's second-order fit also carries the other legs' pull (fit RMS "
            f"{min(rms_mm):.2f}-{max(rms_mm):.2f} mm): the wn and zeta are this run's per-leg apparent values, not the "
            "legs' own dynamics")
    bad = unusable_cylinders(estimates)
    if bad:
        text += f"; cylinder(s) {', '.join(map(str, bad))}: no usable estimate (unbounded or very wide uncertainty)"
    return text + (". A run that moves all legs alike (heave) gives values that include each leg's share of the platform; "
                   "`platformd diagnose` models the coupling")


def timing_doubt(timing: dict | None) -> str:
    """On legs that moved alike, an inferred convention whose whole-tick fit loses to the other's: the best delay lies
    between them, and the pull of a platform (a lag or a lead to the per-leg model) can move it that far."""
    if not timing or timing.get("source") != "inferred":
        return ""
    rms = timing.get("fit_rms_m_by_delay", {})
    chosen, other = str(timing["command_delay_ticks"]), str(1 - timing["command_delay_ticks"])
    if chosen not in rms or other not in rms or rms[other] >= rms[chosen]:
        return ""
    return (f"; nor can it be sure of the timing: the command {other} tick(s) late fits better as a whole tick "
            f"({1e6 * rms[other]:.3g} vs {1e6 * rms[chosen]:.3g} um) and the best fit lies between the conventions, "
            "where a platform's pull can put it: state the convention (--command-delay-ticks) if you know it")


def strength(coupling: dict) -> str:
    """How strongly the legs pull on each other, in a few words."""
    matrix = coupling.get("matrix")
    if not matrix:
        return f"the paper rig's pattern at scale {float(coupling['scale']):.2f}"
    rho = np.abs(np.asarray(matrix["rho"], float))
    heave = np.asarray(matrix["heave_factor"], float)
    return f"estimated from the log: rho up to {rho.max():.2f}, heave factors {heave.min():.2f}-{heave.max():.2f}"
