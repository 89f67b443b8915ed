"""Command timing of a log inferred from its data: the loop's convention (0 or 1 tick) and any delay beyond it.

The convention is the whole number of ticks the logging loop puts between a sample and the command
computed from it taking effect (docs/timing.md): 0 for a loop that applies the command in the same
sample, 1 for this project's loop. The nominal model is fitted (output error, every cylinder, the
median RMS over cylinders so that a delay on some legs only does not move it) with the command
applied 0, 1, 2 and 3 ticks late, then at fractional delays around the best (the logged command
blended between neighbouring ticks). The convention is the whole tick at or just below the best
delay (0 or 1); what lies beyond it is a delay of the rig, the `delay` effect, not timing.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from identification.parallel import map_fits

CONVENTIONS = (0, 1)
PROBED_DELAYS = (0, 1, 2, 3)
CLEARLY_BETTER = 0.8  # the other convention fits with less than 80 % of the stated one's RMS: the data contradict the log
BARELY_APART = 1.02  # the two conventions' fits within 2 % of each other: the data can hardly tell them apart
CONVENTION_SLACK_TICKS = 0.15  # a best delay within 0.15 tick below a convention is that convention (fit noise)
EXCESS_MIN_TICKS = 0.15  # a best delay this far beyond the convention is a delay of the rig (1.5 ms at 100 Hz)
STATED, INFERRED, CONTRADICTED = "stated", "inferred", "stated, contradicted by the data"


@dataclass(frozen=True)
class Timing:
    """The command timing used for a log, where it came from, and what the data say."""

    command_delay_ticks: int
    source: str
    fit_rms_m_by_delay: dict[str, float]
    excess_delay_s: float
    stated: int | None = None
    insisted: bool = False
    near_tie_ratio: float | None = None  # the conventions' fits closer than this are a near tie (None: BARELY_APART;
    # not in as_dict); set where the coupled model's one-tick error decided (diagnosis/structure.py)

    def as_dict(self) -> dict:
        """The `timing` object of identification.json and diagnosis.json (keys fixed by issue 15)."""
        return {"command_delay_ticks": self.command_delay_ticks, "source": self.source,
                "fit_rms_m_by_delay": {k: v for k, v in self.fit_rms_m_by_delay.items() if k in ("0", "1")},
                "excess_delay_s": self.excess_delay_s}

    @property
    def contradicted(self) -> bool:
        return self.source == CONTRADICTED

    def conventions_within(self, ratio: float) -> bool:
        """The fits of the two conventions lie within `ratio` of each other (False when either is missing)."""
        rms = self.fit_rms_m_by_delay
        if "0" not in rms or "1" not in rms:
            return False
        return max(rms["0"], rms["1"]) < ratio * min(rms["0"], rms["1"])

    @property
    def barely_apart(self) -> bool:
        return self.conventions_within(self.tie_ratio)

    @property
    def tie_ratio(self) -> float:
        return self.near_tie_ratio or BARELY_APART

    def describe(self) -> str:
        """One line for stderr and the report."""
        rms = fits_text(self.fit_rms_m_by_delay)
        measure = "the coupled model's one-tick error" if self.near_tie_ratio is not None else "nominal fit RMS"
        line = f"command delay {self.command_delay_ticks} tick(s), {self.source} ({measure} {rms})"
        if self.contradicted:
            other = 1 - self.command_delay_ticks if not self.insisted else 1 - self.stated
            line += (f"; the log states {self.stated}, the data fit {other} clearly better"
                     + (": kept as you insisted" if self.insisted else f": using {self.command_delay_ticks}"))
        if self.source == "inferred" and self.barely_apart:
            line += (f"; the two conventions fit within {100 * (self.tie_ratio - 1):.0f} % of each other, so the data "
                     "can hardly tell them apart: state the logging loop's convention (--command-delay-ticks) if you know it")
        if self.excess_delay_s > 0:
            line += (f"; the nominal model fits best with {1e3 * self.excess_delay_s:.1f} ms more (a delay of the rig, or a "
                     "lag the second-order model lacks: spool, oil; `platformd diagnose` tells which)")
        return line


def fits_text(fit_rms_m_by_delay: dict[str, float]) -> str:
    """Each convention's fit RMS as the timing line and the report say it: 'd = 0: 29.9 um, d = 1: 144 um'."""
    return ", ".join(f"d = {k}: {1e6 * v:.3g} um" for k, v in fit_rms_m_by_delay.items())


@dataclass
class TimingSearch:
    """The timing inference in two steps: the fits at whole ticks, then the fractional delay around the best of them.

    fit_rms_m(delay): the nominal fit's RMS (m) with the command applied `delay` ticks late. stated: what the log says
    (None: nothing). insisted: the user's --command-delay-ticks, used as given (still checked against the data and
    reported). fractional: the function takes fractional delays (a log with commands); else only whole ticks.
    The whole ticks are all a coupled platform needs: there the coupled model's one-tick error decides the convention
    and the uncoupled fits' excess delay is not reported (diagnosis/structure.py), so the fractional search, most of
    the inference's fits, waits until the legs are found independent (or their coupling known): settle."""

    fit_rms_m: Callable[[float], float]
    dt_s: float
    stated: int | None = None
    insisted: int | None = None
    fractional: bool = True
    _whole: dict[int, float] | None = None

    def whole_rms(self) -> dict[int, float]:
        if self._whole is None:
            self._whole = {d: float(r) for d, r in map_fits(self.fit_rms_m, list(PROBED_DELAYS)).items()}
        return self._whole

    def whole_ticks(self) -> Timing:
        """The timing from the whole-tick fits alone (any excess in whole ticks)."""
        rms = self.whole_rms()
        return self.timing(rms, float(min(rms, key=rms.get)))

    def full(self) -> Timing:
        """The timing with the fractional delay searched (when the fit function takes fractions)."""
        if not self.fractional:
            return self.whole_ticks()
        rms = self.whole_rms()
        return self.timing(rms, best_delay_ticks(self.fit_rms_m, rms))

    def settle(self, check: Callable[[Timing], tuple]) -> tuple[tuple, bool]:
        """check(timing) -> (timing, ...): the structure's look at a timing, which may replace it (a coupled model
        deciding). Run on the whole-tick timing first; where it stands, the fractional search runs, and the check
        again in the rare case that the search moves the convention. (check's result, True when check replaced it)."""
        quick = self.whole_ticks()
        looked = check(quick)
        if looked[0] is not quick:
            return looked, True
        full = self.full()
        if full.command_delay_ticks == quick.command_delay_ticks:
            return (full, *looked[1:]), False
        looked = check(full)
        return looked, looked[0] is not full

    def timing(self, rms: dict[int, float], best_ticks: float) -> Timing:
        data_says = min(1, int(np.floor(best_ticks + CONVENTION_SLACK_TICKS)))
        claimed = self.insisted if self.insisted is not None else self.stated
        delay, source = decide(rms, data_says, claimed, self.insisted is not None)
        excess_ticks = best_ticks - delay
        excess = excess_ticks * self.dt_s if excess_ticks >= EXCESS_MIN_TICKS else 0.0
        return Timing(delay, source, {str(d): rms[d] for d in PROBED_DELAYS}, float(excess),
                      claimed, self.insisted is not None)


def decide(rms: dict[int, float], data_says: int, claimed: int | None, insisted: bool) -> tuple[int, str]:
    """(delay, source) from the conventions' fit RMS and what the log or the user claims."""
    if claimed is None:
        return data_says, INFERRED
    if claimed in CONVENTIONS and rms[1 - claimed] < CLEARLY_BETTER * rms[claimed]:
        return (claimed if insisted else 1 - claimed), CONTRADICTED
    return claimed, STATED


FRACTION_STEP_TICKS = 0.25  # the fractional delays tried around the best whole tick, side by side


def best_delay_ticks(fit_rms_m: Callable[[float], float], whole: dict[int, float]) -> float:
    """The delay (ticks, fractional) of the best fit: a grid of quarter ticks within a tick of the best whole tick, then
    eighth ticks either side of the best of them, each round fitted side by side (map_fits), then the vertex of a
    parabola through the best point and its neighbours, kept when it fits better still.

    The parabola is laid through the squared RMS: a delay error e adds an error signal proportional to e to the
    fit's floor, so the mean square is floor^2 + k (d - d*)^2, a parabola in d even where the RMS itself is V-shaped.
    The median over cylinders and the fits' own minima make the curve kinked in places (a coupled platform's uncoupled
    fits: best 0.93 tick between quarter-tick points 0.75 and 1.0, where 1.0 fits worse than both); the eighth ticks
    bracket such a minimum before the parabola. (A bounded Brent search took 11 fits one after the other; this takes
    6 and 2 side by side, and one more.)"""
    best = min(whole, key=whole.get)
    lo, hi = max(min(whole), best - 1), min(max(whole), best + 1)
    tried = {float(d): float(r) for d, r in whole.items() if lo <= d <= hi}
    try_side_by_side(fit_rms_m, tried, [best + k * FRACTION_STEP_TICKS for k in (-3, -2, -1, 1, 2, 3)], lo, hi)
    centre = min(tried, key=tried.get)
    half = FRACTION_STEP_TICKS / 2
    try_side_by_side(fit_rms_m, tried, [centre - half, centre + half], lo, hi)
    at = sorted(tried)
    i = min(range(len(at)), key=lambda k: tried[at[k]])
    middle = min(max(i, 1), len(at) - 2)  # three neighbouring points, the best among them
    vertex = parabola_vertex(at[middle - 1:middle + 2], [tried[d] ** 2 for d in at[middle - 1:middle + 2]])
    if vertex is None or not at[max(i - 1, 0)] <= vertex <= at[min(i + 1, len(at) - 1)] or vertex in tried:
        return at[i]
    return vertex if fit_rms_m(vertex) < tried[at[i]] else at[i]


def try_side_by_side(fit_rms_m: Callable[[float], float], tried: dict[float, float], delays: list[float],
                     lo: float, hi: float) -> None:
    """Add the fits of the delays within [lo, hi] not yet tried to `tried`, side by side."""
    new = [float(d) for d in delays if lo <= d <= hi and float(d) not in tried]
    tried.update({d: float(r) for d, r in map_fits(fit_rms_m, new).items()})


def parabola_vertex(x: list[float], y: list[float]) -> float | None:
    """The vertex of the parabola through three points, None when they bend the wrong way (no minimum)."""
    curvature, slope, _ = np.polyfit(x, y, 2)
    return float(-slope / (2 * curvature)) if curvature > 0 else None
