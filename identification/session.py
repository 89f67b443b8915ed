"""Identify mode end to end: play the test signal through the normal loop, or take a recorded log, estimate, write DIR.

Outputs in DIR: identification.json (format of issue #7, read by `platformd gains` and the sim's
nominal model) and report.html with its PNGs. Progress goes to stderr.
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
from identification.signals import IdentifyReference, SignalSpec, identify_reference
from rig.config import RigConfig
from rig.errors import RuntimeFault, UserError

SEGMENT_MAIN = 2
RESULT_FILE = "identification.json"
events = structlog.get_logger("identification")


class IdentifyError(UserError):
    """The log or the options cannot give an identification."""


class IdentifyInterrupted(Exception):
    """The test signal was stopped by a signal (SIGINT/SIGTERM) before it was played out: nothing was estimated."""

    exit_code = 130


def progress(message: str) -> None:
    print(f"identify: {message}", file=sys.stderr, flush=True)


def signal_spec(cfg: RigConfig) -> SignalSpec:
    ident = cfg.identification
    return SignalSpec(rate_hz=cfg.controller.rate_hz, length_samples=ident.length_samples, sweep_samples=ident.sweep_length,
                      band_hz=tuple(ident.band_hz), amplitude_m=ident.amplitude_m,
                      velocity_limit_m_per_s=cfg.safety.velocity_limit_m_per_s,
                      acceleration_limit_m_per_s2=cfg.safety.acceleration_limit_m_per_s2,
                      limit_margin=ident.limit_margin, kind=ident.signal, seed=ident.seed)


def build_reference(cfg: RigConfig, cylinders: tuple[int, ...]) -> IdentifyReference:
    """Mid-stroke hold, the periods on the selected cylinders (others held), a final hold; the loop's approach move gets there."""
    mid = 0.5 * cfg.cylinders.stroke_m
    spec = signal_spec(cfg)
    room = min(mid - cfg.safety.stroke_margin_m, cfg.cylinders.stroke_m - cfg.safety.stroke_margin_m - mid)
    if cfg.identification.amplitude_m >= room:
        raise IdentifyError(f"identification.amplitude_m = {cfg.identification.amplitude_m} m does not fit the stroke about "
                            f"mid-stroke inside the safety margins (at most {room:.4f} m)")
    return identify_reference(spec, np.full(6, mid), mid, cylinders, cfg.identification.periods,
                              cfg.identification.lead_in_s, cfg.safety.home_speed_m_per_s)


def run_identify(cfg: RigConfig, cylinders: tuple[int, ...], out: Path, method: str, results_dir: Path | None = None) -> dict:
    """Play the test signal under P control on the configured backend (run log in out/log), then estimate from
    the run log into results_dir (default out; the command stages the results there and moves them in whole)."""
    reference = build_reference(cfg, cylinders)
    realtime = cfg.boards.transport != "sim"
    seconds = len(reference.stroke_m) / cfg.controller.rate_hz
    progress(f"playing the test signal on cylinders {','.join(map(str, cylinders))}: {reference.periods} periods of "
             f"{reference.period_samples} samples, {seconds:.0f} s of reference ({'real time' if realtime else 'as fast as the sim runs'})")
    from controller.job import run_offline

    metadata = {"signal": cfg.identification.signal, "scm_period_samples": reference.period_samples,
                "scm_main_lead_in_samples": reference.lead_in_samples, "identify_cylinders": list(cylinders)}
    started = time.perf_counter()
    result = run_offline(cfg, stroke_reference=reference.stroke_m, law="p", log_dir=str(out / "log"), metadata=metadata,
                         realtime=realtime, status=realtime)
    progress(f"run finished in {time.perf_counter() - started:.1f} s, log {result.log_path}")
    stopped = [t for t in result.summary.get("transitions", []) if t["cause"] == "signal"]
    if stopped:
        played = stopped[0]["tick"] / cfg.controller.rate_hz
        raise IdentifyInterrupted(f"identify interrupted by a signal after {played:.1f} s of the run (test signal "
                                  f"{seconds:.0f} s): nothing estimated, no identification.json written to {out}; "
                                  f"the interrupted run's log is kept: {result.log_path}")
    if result.exit_code != 0:
        faults = "; ".join(str(f) for f in result.summary.get("faults", [])) or result.summary.get("final_state", "?")
        raise RuntimeFault(f"identify run ended in FAULT ({faults}); log: {result.log_path}")
    return identify_from_log(result.log_path, results_dir or out, cfg, method, cylinders)


@dataclass
class LogArrays:
    """What the estimators need from a log, cut to the identification part."""

    t: np.ndarray
    ref: np.ndarray  # (n, c)
    pos: np.ndarray
    u: np.ndarray | None
    cylinders: list[int]
    kp: float
    delay: int
    period: int | None
    lead_in: int | None
    source: str
    valid: np.ndarray | None = None  # (n, c) fresh samples


def arrays_from_log(path, cfg: RigConfig | None, cylinders: tuple[int, ...] | None) -> LogArrays:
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
    kp = log.kp_v_per_m if log.controller == "p" else None
    if kp is None:
        if cfg is None:
            raise IdentifyError(f"{log.path}: the log does not state kp_v_per_m; give --config with controller.kp_v_per_m")
        kp = cfg.controller.kp_v_per_m
        progress(f"the log does not state Kp; using controller.kp_v_per_m = {kp} from the config")
    rows = main_rows(log)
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
    return LogArrays(t, ref, pos, u, chosen, float(kp), log.command_delay_ticks,
                     None if period is None else int(period), None if lead_in is None else int(lead_in), str(log.path),
                     fresh_samples(log, chosen, rows, cfg))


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


def identify_from_log(path, out: Path, cfg: RigConfig | None, method: str, cylinders: tuple[int, ...] | None = None) -> dict:
    """Estimate every excited cylinder of a log, write identification.json and report.html into out."""
    from rig.config import parse_config

    arrays = arrays_from_log(path, cfg, cylinders)
    cfg = cfg or parse_config("", "<defaults>")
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
                          cfg.cylinders.k_ksv_retraction_n_per_v, command_delay_ticks=arrays.delay, log=arrays.source)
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
