"""Identification from a recorded log: cut the played test signal out of a run log or CSV, estimate, write DIR.

Outputs in DIR: identification.json (format of issue #7, read by `platformd gains` and the sim's
nominal model) and report.html with its PNGs. Progress goes to stderr. Playing the test signal
(identify-as-a-job) is the controller's: controller/identify_job.py.
"""
from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import structlog

from identification.estimate import identify_record, law_mismatch_v, result_document
from identification.timing import Timing, TimingSearch
from rig.config import RigConfig
from rig.errors import UserError

SEGMENT_MAIN = 2
RESULT_FILE = "identification.json"
events = structlog.get_logger("identification")


class IdentifyError(UserError):
    """The log or the options cannot give an identification."""


def progress(message: str) -> None:
    """One `identify: ...` progress line on stderr."""
    print(f"identify: {message}", file=sys.stderr, flush=True)


@dataclass
class ExcitedSegment:
    """The played test signal's rows (main segment) of the chosen cylinders, (n, c) layout, with Kp and timing from the log."""

    t: np.ndarray
    ref: np.ndarray  # (n, c)
    pos: np.ndarray
    u: np.ndarray | None
    cylinders: list[int]
    kp: float
    delay: int  # the log's command_delay_ticks (1 when it states none)
    period: int | None
    lead_in: int | None
    source: str
    valid: np.ndarray | None = None  # (n, c) fresh samples
    delay_stated: int | None = None  # command_delay_ticks as the log states it, None when it states nothing
    kp_note: str = ""  # where Kp came from when the log does not state it


def arrays_from_log(path, cfg: RigConfig | None, cylinders: tuple[int, ...] | None) -> ExcitedSegment:
    """Read a run log or CSV log; pick the excited cylinders; take Kp and timing from the log (config as fallback)."""
    from runlog.reader import read_log

    log = read_log(path)
    available = log.cylinders or [c for c in range(1, 7) if log.has(f"ref_{c}") and log.has(f"pos_{c}")]
    if cylinders:
        missing = [c for c in cylinders if c not in available]
        if missing:
            raise IdentifyError(f"{log.path}: no ref/pos columns for cylinder(s) {missing} (log has {available})")
        chosen = list(cylinders)
    else:
        rows = main_rows(log)
        stated = log.metadata.get("identify_cylinders")
        moving = [c for c in available if np.ptp(log.ref(c)[rows]) > 1e-4]
        chosen = [c for c in stated if c in available] if isinstance(stated, list) and stated else moving
        if not chosen:
            raise IdentifyError(f"{log.path}: no cylinder's reference moves: not an identification run")
    if log.controller not in ("p", "unknown"):
        raise IdentifyError(f"{log.path}: controller is {log.controller!r}; identification needs a run under P control (controller: p)")
    rows = main_rows(log)
    kp = log.kp_v_per_m if log.controller == "p" else None
    kp_note = ""
    if kp is None:
        kp, kp_note = kp_from_data(log, chosen, rows, cfg)
        progress(kp_note)
    period = log.metadata.get("scm_period_samples")
    lead_in = log.metadata.get("scm_lead_in_samples")  # counted from the log's first row
    if lead_in is not None:
        lead_in = int(lead_in) - rows.start if int(lead_in) >= rows.start else None
    if lead_in is None and "scm_main_lead_in_samples" in log.metadata and log.has("segment"):
        lead_in = int(log.metadata["scm_main_lead_in_samples"])  # counted from the main segment's first row
    t = log.t[rows]
    ref = np.column_stack([log.ref(c)[rows] for c in chosen])
    pos = np.column_stack([log.pos(c)[rows] for c in chosen])
    u = np.column_stack([log.u(c)[rows] for c in chosen]) if all(log.has(f"u_{c}") for c in chosen) else None
    stated = log.metadata.get("command_delay_ticks")
    return ExcitedSegment(t, ref, pos, u, chosen, float(kp), log.command_delay_ticks,
                          None if period is None else int(period), None if lead_in is None else int(lead_in), str(log.path),
                          fresh_samples(log, chosen, rows, cfg), None if stated is None else int(stated), kp_note)


KP_FIT_QUALITY = 0.98  # share of the commands' variance a P law must explain to be taken from the data
KP_CONFIG_TOLERANCE = 0.02


def kp_from_data(log, cylinders: list[int], rows: slice, cfg: RigConfig | None) -> tuple[float, str]:
    """Kp of a log that does not state it: from the logged commands (u = Kp (ref - pos) by least squares), else the config."""
    fitted = p_law_gain(log, cylinders, rows)
    configured = None if cfg is None else float(cfg.controller.kp_v_per_m)
    if fitted is None:
        if configured is None:
            raise IdentifyError(f"{log.path}: the log states no kp_v_per_m and its commands do not follow a P law "
                                "u = Kp (ref - pos); give --config with controller.kp_v_per_m")
        return configured, f"the log states no Kp and its commands show no P law; using controller.kp_v_per_m = {configured:g} from the config"
    note = f"the log states no Kp; inferred Kp = {fitted:.4g} V/m from its commands (u = Kp (ref - pos))"
    if configured is not None and abs(fitted - configured) > KP_CONFIG_TOLERANCE * configured:
        note += f", not the config's {configured:g} V/m: using the data's"
    return fitted, note


def p_law_gain(log, cylinders: list[int], rows: slice) -> float | None:
    """The P gain the logged commands follow (unsaturated samples), or None when they follow no P law."""
    if not all(log.has(f"u_{c}") for c in cylinders):
        return None
    return p_gain_of(np.column_stack([log.ref(c)[rows] for c in cylinders]), np.column_stack([log.pos(c)[rows] for c in cylinders]),
                     np.column_stack([log.u(c)[rows] for c in cylinders]))


def p_gain_of(ref: np.ndarray, pos: np.ndarray, u: np.ndarray) -> float | None:
    """Kp of u = Kp (ref - pos) by least squares over the unsaturated samples; None when that law explains too little."""
    error, u = np.ravel(ref - pos), np.ravel(u)
    free = np.abs(u) < 0.98 * np.max(np.abs(u)) if np.any(u) else np.zeros(len(u), bool)
    if np.count_nonzero(free) < 100 or not np.any(error[free]):
        return None
    gain = float(np.dot(u[free], error[free]) / np.dot(error[free], error[free]))
    explained = 1.0 - np.sum((u[free] - gain * error[free]) ** 2) / np.sum(u[free] ** 2)
    return gain if gain > 0 and explained >= KP_FIT_QUALITY else None


def segment_timing(arrays: ExcitedSegment, cfg: RigConfig, insisted: int | None = None) -> TimingSearch:
    """The search for the command timing the segment's data support (docs/identification.md, 'Command timing')."""
    return timing_search(arrays.t, arrays.ref, arrays.pos, arrays.u, arrays.kp, arrays.cylinders, arrays.delay_stated,
                         insisted, arrays.period, arrays.lead_in, cfg.identification.window_s, arrays.valid)


def timing_search(t, ref, pos, u, kp: float, cylinders: list[int], stated: int | None, insisted: int | None = None,
                  period: int | None = None, lead_in: int | None = None, window_s: float = 7.0, valid=None) -> TimingSearch:
    """The timing search of a test-signal record (n, c): oe fits with the command applied late by whole ticks, then by
    fractions around the best when asked (TimingSearch)."""
    dt = float(np.median(np.diff(t)))

    def median_fit_rms(delay_ticks: float) -> float:
        whole, part = int(np.floor(delay_ticks)), float(delay_ticks - np.floor(delay_ticks))
        late = None if u is None else delayed_commands(u, part)
        estimates = identify_record(t, ref, pos, late, kp, whole, "oe", cylinders, period, lead_in, window_s, valid)
        return float(np.median([e.fit_rms_m for e in estimates]))

    return TimingSearch(median_fit_rms, dt, stated, insisted, fractional=u is not None)


def delayed_commands(u: np.ndarray, part_ticks: float) -> np.ndarray:
    """The logged commands (n, c) late by a fraction of a tick: each tick's hold blends it with the one before."""
    if part_ticks <= 0:
        return u
    before = np.vstack([u[:1], u[:-1]])
    return (1.0 - part_ticks) * u + part_ticks * before


def fresh_samples(log, cylinders: list[int], rows: slice, cfg: RigConfig | None) -> np.ndarray | None:
    """(n, c) True where the cylinder's board replied in that tick (link OK); None when the log has no link columns."""
    from rig.config import parse_config

    boards = (cfg or parse_config("", "<defaults>")).boards.board
    board_of = {c: i + 1 for i, b in enumerate(boards) for c in b.cylinders}
    if not all(log.has(f"link_{board_of[c]}") for c in cylinders):
        return None
    return np.column_stack([log.column(f"link_{board_of[c]}")[rows] == 0 for c in cylinders])


def main_rows(log) -> slice:
    """The rows of the main segment (the played reference) when the log marks segments, else every row."""
    if not log.has("segment"):
        return slice(0, log.n_ticks)
    main = np.flatnonzero(log.column("segment") == SEGMENT_MAIN)
    if len(main) == 0:
        return slice(0, log.n_ticks)
    return slice(int(main[0]), int(main[-1]) + 1)


def identify_from_log(path, out: Path, cfg: RigConfig | None, method: str, cylinders: tuple[int, ...] | None = None,
                      command_delay_ticks: int | None = None, check_timing=None) -> dict:
    """Estimate every excited cylinder of a log, write identification.json and report.html into out.

    command_delay_ticks: the user's timing, used as given (still checked); None: the log's, checked
    against the data, or inferred from the data when the log states none. check_timing(arrays, timing) ->
    (timing, note, coupling): a second look at the timing from above, with the coupling the legs show (the command
    passes the coupled-platform check).
    """
    from dataclasses import replace

    from rig.config import parse_config

    arrays = arrays_from_log(path, cfg, cylinders)
    cfg = cfg or parse_config("", "<defaults>")
    progress("checking the command timing against the data (nominal fits with the command 0-3 ticks late)")
    search = segment_timing(arrays, cfg, command_delay_ticks)
    if check_timing is None:
        timing, coupling = search.full(), None
    else:
        (timing, note, coupling), _ = search.settle(lambda timing: check_timing(arrays, timing))
        if note:
            progress(note)
    report_timing(timing)
    arrays = replace(arrays, delay=timing.command_delay_ticks)
    progress(f"estimating cylinders {','.join(map(str, arrays.cylinders))} from {arrays.source} "
             f"(method {method}, Kp {arrays.kp:g} V/m, command delay {arrays.delay} tick(s))")
    started = time.perf_counter()
    estimates = identify_record(arrays.t, arrays.ref, arrays.pos, arrays.u, arrays.kp, arrays.delay, method,
                                arrays.cylinders, arrays.period, arrays.lead_in, cfg.identification.window_s, arrays.valid)
    progress(f"estimated in {time.perf_counter() - started:.2f} s")
    mismatch = law_mismatch_v(arrays.ref, arrays.pos, arrays.u, arrays.kp)
    if mismatch is not None and np.max(mismatch) > 1e-3:
        progress(f"logged commands differ from Kp (ref - pos) by up to {np.max(mismatch) * 1e3:.1f} mV RMS (filtered position, "
                 "clamping or quantisation in the controller): the model is driven by the logged commands")
    doc = result_document(estimates, arrays.kp, method, cfg.cylinders.k_ksv_expansion_n_per_v,
                          cfg.cylinders.k_ksv_retraction_n_per_v, command_delay_ticks=arrays.delay, log=arrays.source,
                          timing=timing.as_dict(), **coupling_entry(estimates, coupling, timing.as_dict()))
    out.mkdir(parents=True, exist_ok=True)
    (out / RESULT_FILE).write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    progress("estimates ready; drawing the report")
    from identification.report import write_report

    dt = float(np.median(np.diff(arrays.t)))
    ref = {c: arrays.ref[:, i] for i, c in enumerate(arrays.cylinders)}
    pos = {c: arrays.pos[:, i] for i, c in enumerate(arrays.cylinders)}
    write_report(out, doc, estimates, arrays.t, ref, pos, arrays.kp, dt, arrays.delay, arrays.source)
    events.info("identify.result", method=method, cylinders=arrays.cylinders, source=arrays.source, out=str(out),
             wn=[[round(e.expansion.wn, 3), round(e.retraction.wn, 3)] for e in estimates],
             fit_rms_mm=[round(e.fit_rms_m * 1e3, 4) for e in estimates])
    return doc


def coupling_entry(estimates, coupling: dict | None, timing: dict) -> dict:
    """identification.json's `coupling` object (as diagnosis.json's, with what it means for the estimates), said on
    stderr when it matters; nothing when the coupling was not looked at (a config's rig, fewer than six legs)."""
    from identification.coupling_caveat import caveat, is_platform, timing_doubt

    if coupling is None:
        return {}
    note = caveat(estimates, coupling, timing)
    if note:
        prefix = "WARNING: " if is_platform(coupling) or timing_doubt(timing) else ""
        print(f"identify: {prefix}{note}", file=sys.stderr, flush=True)
    return {"coupling": {**coupling, "estimates_note": note}}


def report_timing(timing: Timing) -> None:
    """The timing line on stderr; loud when the data contradict what the log states."""
    if timing.contradicted:
        print(f"identify: WARNING: {timing.describe()}", file=sys.stderr, flush=True)
    else:
        progress(timing.describe())

