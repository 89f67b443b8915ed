"""Per-log arrays the diagnosis works on (all cylinders at once), and their construction from run logs."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rig.errors import UserError


class DiagnosisInputError(UserError):
    """A log given to `platformd diagnose` cannot be used: the message names the file and the problem."""


@dataclass
class LogArrays:
    """One recorded run: positions, references and valve commands of C cylinders over N ticks (SI units)."""

    name: str
    rate_hz: float
    ref: np.ndarray  # (C, N) m
    pos: np.ndarray  # (C, N) m
    u: np.ndarray  # (C, N) V, u[k] computed at tick k
    command_delay_ticks: int = 1
    controller: str = "unknown"
    kp_v_per_m: float | None = None
    cylinders: tuple[int, ...] = (1, 2, 3, 4, 5, 6)
    metadata: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        return self.pos.shape[1]

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def duration_s(self) -> float:
        return self.n * self.dt

    def applied_u(self) -> np.ndarray:
        """Command acting over [t_k, t_k+1): u[k - d] (docs/timing.md); before the first command, 0 V."""
        d = self.command_delay_ticks
        out = np.zeros_like(self.u)
        out[:, d:] = self.u[:, : self.n - d] if d else self.u
        return out

    def split(self, fraction: float) -> tuple["LogArrays", "LogArrays"]:
        """Time split: the first `fraction` of the ticks and the rest (the rest names itself as a split)."""
        cut = int(round(self.n * fraction))
        head = self._slice(0, cut, f"{self.name}[0:{cut}]")
        tail = self._slice(cut, self.n, f"{self.name}[{cut}:{self.n}]")
        return head, tail

    def _slice(self, lo: int, hi: int, name: str) -> "LogArrays":
        return LogArrays(name, self.rate_hz, self.ref[:, lo:hi], self.pos[:, lo:hi], self.u[:, lo:hi],
                         self.command_delay_ticks, self.controller, self.kp_v_per_m, self.cylinders, self.metadata)


def from_runlog(log, name: str) -> LogArrays:
    """Build arrays from a runlog.reader.RunLog (run-log or CSV interchange file)."""
    cylinders = tuple(int(c) for c in getattr(log, "cylinders", range(1, 7)))
    ref = np.vstack([np.asarray(log.ref(c), float) for c in cylinders])
    pos = np.vstack([np.asarray(log.pos(c), float) for c in cylinders])
    u = dac_volts(log, cylinders)
    if u is None:
        u = np.vstack([np.asarray(log.u(c), float) for c in cylinders])
    kp = getattr(log, "kp_v_per_m", None)
    delay = getattr(log, "command_delay_ticks", 1)
    arrays = LogArrays(name=name, rate_hz=float(log.rate_hz), ref=ref, pos=pos, u=u,
                       command_delay_ticks=int(1 if delay is None else delay),
                       controller=str(getattr(log, "controller", "unknown") or "unknown"),
                       kp_v_per_m=float(kp) if kp else None, cylinders=cylinders,
                       metadata=dict(getattr(log, "metadata", {}) or {}))
    if getattr(log, "has", lambda name: False)("segment"):
        arrays.metadata["main_rows"] = np.flatnonzero(np.asarray(log.column("segment")) == 2)
    check_usable(arrays)
    return arrays


def dac_volts(log, cylinders) -> np.ndarray | None:
    """Commands as the DAC put them out (quantised), when the log has DAC counts and its config's calibration.

    Near a hold the commands are a few DAC steps, so the rounding matters to a model driven by them.
    """
    has = getattr(log, "has", lambda name: False)
    config = (getattr(log, "metadata", {}) or {}).get("config")
    if not config or not all(has(f"dac_{c}") for c in cylinders):
        return None
    try:
        from rig.calibration import Calibration
        from rig.config import CylindersSection

        calibration = Calibration(CylindersSection.model_validate(config.get("cylinders", {})))
    except Exception:  # a log whose config no longer validates still has its float commands
        return None
    return np.vstack([calibration.counts_to_volts(np.asarray(log.column(f"dac_{c}"), float)) for c in cylinders])


def read_arrays(path: str | Path) -> LogArrays:
    """Read a run log or CSV interchange file through the project's reader."""
    path = Path(path)
    if not path.exists():
        raise DiagnosisInputError(f"{path}: no such log file")
    try:
        from runlog.reader import read_log
    except ImportError as exc:  # the reader belongs to the logs package
        raise DiagnosisInputError(f"{path}: cannot read logs, runlog.reader is missing ({exc})") from None
    return from_runlog(read_log(path), path.name)


def check_usable(arrays: LogArrays) -> None:
    """Refuse logs the diagnosis cannot judge, saying why."""
    if arrays.n < 200:
        raise DiagnosisInputError(f"{arrays.name}: only {arrays.n} ticks; the diagnosis needs at least 200 (2 s at 100 Hz)")
    for label, values in (("pos", arrays.pos), ("u", arrays.u)):
        bad = ~np.isfinite(values)
        if bad.any():
            c, k = np.argwhere(bad)[0]
            raise DiagnosisInputError(f"{arrays.name}: {label}_{arrays.cylinders[c]} is not a number at row {k}")
    if arrays.command_delay_ticks < 0 or arrays.command_delay_ticks > 10:
        raise DiagnosisInputError(f"{arrays.name}: command_delay_ticks = {arrays.command_delay_ticks} is outside 0..10")
    held = held_at_range_end(arrays.pos, arrays.ref, arrays.rate_hz)
    if np.max(held) > HELD_AT_END_MAX_SHARE:
        legs = [arrays.cylinders[c] for c in np.flatnonzero(held > HELD_AT_END_MAX_SHARE)]
        raise DiagnosisInputError(
            f"{arrays.name}: cylinder(s) {legs} sit still at the end of their reading's range for "
            f"{100 * np.max(held):.0f} % of the log (stretches of {HELD_AT_END_S:g} s and more): a rod on its end stop or "
            "a sensor at full scale is outside the model (the rig ran away or hit its stroke); give logs of runs "
            "that stay inside the stroke")


HELD_AT_END_S = 0.5  # a reading held this long at its log's extreme is a rod on an end stop or a sensor at full scale
HELD_AT_END_MAX_SHARE = 0.1  # more of a log than this held so on a leg: refused (friction's stops at an extreme: < 1 %)
HELD_AT_END_TOLERANCE = 5e-4  # of the reading's range: the extreme within it (a quantised sensor sits on one code)
HELD_AWAY_M = 0.005  # and the reference this far away at least (a quarter of the range where that is more): the loop
# asks for the leg elsewhere (an idle leg, or one held at its reference, sits at its extreme with no error)


def held_at_range_end(pos: np.ndarray, ref: np.ndarray, rate_hz: float) -> np.ndarray:
    """Per leg (C, N positions and references), the share of ticks its reading sits at the log's lowest or highest
    value, away from its reference, in stretches of HELD_AT_END_S at least."""
    span = np.ptp(pos, axis=1, keepdims=True)
    tolerance = HELD_AT_END_TOLERANCE * span
    at_end = (pos <= pos.min(axis=1, keepdims=True) + tolerance) | (pos >= pos.max(axis=1, keepdims=True) - tolerance)
    at_end &= np.abs(ref - pos) > np.maximum(HELD_AWAY_M, 0.25 * span)
    return np.array([long_runs(leg, max(2, int(round(HELD_AT_END_S * rate_hz)))).mean() for leg in at_end])


def long_runs(flags: np.ndarray, min_length: int) -> np.ndarray:
    """The True ticks of `flags` (N,) in runs of min_length or more."""
    edges = np.diff(np.r_[0, flags.astype(np.int8), 0])
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    out = np.zeros(flags.size, bool)
    for start, end in zip(starts, ends):
        if end - start >= min_length:
            out[start:end] = True
    return out
