"""A whole run, live or offline: pre-flight check, backend, log writer, the tick loop, signals, and the summary (JSON and table)."""
from __future__ import annotations

import json
import logging
import math
import signal
import sys
from dataclasses import dataclass

import numpy as np
import structlog

from controller.backends import make_backend, tick_clock
from controller.loop import LoopStats, StatusLine, run_ticks, short_stats
from controller.realtime import FrozenGc, enter_realtime, leave_realtime
from controller.safety import State
from controller.tick import ControlCore
from controller.trajectory import Reference, configured_reference, move_between, preflight, reference_from_strokes
from rig.config import RigConfig

log = structlog.get_logger("controller.job")


LOG_FORMATS = ("console", "json")  # the --log-format choices (controller/commands/common.py)
_log_format = "console"  # as configure_logging set it last


class _CurrentStderr:
    """Writes to whatever sys.stderr is at the time (test capture, redirection), not the one at setup.

    A live status line on the terminal is erased first, so a log event starts on a line of its own.
    """

    def write(self, text: str) -> int:
        StatusLine.clear_for_log()
        return sys.stderr.write(text)

    def flush(self) -> None:
        sys.stderr.flush()


def _short_loop_stats(logger, method, event_dict: dict) -> dict:
    """Console format: loop.stats as one short line (the whole dict only in JSON)."""
    if event_dict.get("event") != "loop.stats":
        return event_dict
    keep = {k: event_dict[k] for k in ("timestamp", "level") if k in event_dict}
    return {**keep, "event": "loop.stats " + short_stats(event_dict)}


def configure_logging(level: str = "info", log_format: str | None = None) -> None:
    """structlog to stderr: 'console' (one readable line per event) or 'json' (one JSON object per line).

    log_format None keeps the format set last (the CLI sets it from --log-format before a verb runs).
    """
    global _log_format
    log_format = log_format or _log_format
    if log_format not in LOG_FORMATS:
        raise ValueError(f"log format {log_format!r}: one of {', '.join(LOG_FORMATS)}")
    _log_format = log_format
    processors = [structlog.processors.add_log_level, structlog.processors.TimeStamper(fmt="iso")]
    if log_format == "json":
        processors.append(structlog.processors.JSONRenderer())
    else:
        processors += [_short_loop_stats, structlog.dev.ConsoleRenderer(colors=False)]
    structlog.configure(
        wrapper_class=structlog.make_filtering_bound_logger(getattr(logging, level.upper())),
        logger_factory=structlog.PrintLoggerFactory(_CurrentStderr()),
        processors=processors,
    )


def _status_line_fits() -> bool:
    """The human status line: always on a terminal; off one, not in the middle of JSON lines."""
    return _log_format == "console" or sys.stderr.isatty()


@dataclass
class RunResult:
    summary: dict
    log_path: str | None
    exit_code: int


class StopFlag:
    """SIGINT/SIGTERM -> a smooth stop; a second signal is passed on (KeyboardInterrupt)."""

    def __init__(self):
        self.count = 0
        self.previous = {}

    def __call__(self) -> bool:
        return self.count > 0

    def _handle(self, signum, frame):
        self.count += 1
        if self.count > 1:
            raise KeyboardInterrupt
        log.info("signal.stop_requested", signal=signal.Signals(signum).name)

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self.previous[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread
                pass
        return self

    def __exit__(self, *exc):
        for sig, handler in self.previous.items():
            signal.signal(sig, handler)
        return False


def execute(cfg: RigConfig, reference: Reference, *, law: str | None = None, realtime: bool = True,
            duration_s: float | None = None, summary_path: str | None = None, metadata: dict | None = None,
            status: bool = True, write_log: bool = True, backend_options: dict | None = None,
            publish: bool = False) -> RunResult:
    """Pre-flight check, then run `reference` through the normal loop on the configured backend.

    publish: open the console endpoint (controller.telemetry) for the config file: rows and status out,
    stop / stop_now commands in. The main job publishes; offline runs (identify, replay, tests) do not.
    """
    preflight(cfg, reference)
    law_name = law or cfg.controller.law
    core = ControlCore(cfg, reference, law_name)
    rate = cfg.controller.rate_hz
    move_margin_s = 3.0 * cfg.cylinders.stroke_m / cfg.safety.home_speed_m_per_s + 2.0  # approach or home move
    limit_s = (duration_s if duration_s is not None else reference.t[-1] + move_margin_s) + move_margin_s
    max_ticks = int(math.ceil(limit_s * rate)) + 1
    stop_tick = int(math.ceil(duration_s * rate)) if duration_s is not None else None
    backend = make_backend(cfg, **(backend_options or {}))
    writer = None
    if write_log:
        from runlog.writer import open_run_log, raw_traffic_path

        writer = open_run_log(cfg, controller=law_name, **(metadata or {}))
        print(f"log: {writer.path}", flush=True)
        raw_path = raw_traffic_path(writer.path, cfg.boards.transport) if cfg.logging.raw_traffic else None
        if raw_path is not None and backend.record_raw_traffic_to(str(raw_path)):  # [logging] raw_traffic = true
            print(f"raw traffic: {raw_path}", flush=True)
    achieved = {}
    stats = LoopStats(1)
    clock = None
    endpoint = None
    try:
        boards = backend.open()
        log.info("backend.open", transport=cfg.boards.transport, boards=boards)
        endpoint = _open_endpoint(cfg, boards) if publish else None
        with StopFlag() as stop:
            if realtime and cfg.controller.realtime:
                achieved = enter_realtime(cfg.controller.cpu)
            try:
                with FrozenGc():  # the clock starts after the collection, so tick 0 is on time
                    clock = tick_clock(backend, cfg.period_s, realtime)
                    stats = run_ticks(backend, core, writer, clock, max_ticks, _stop_condition(stop, core, stop_tick),
                                      StatusLine(status and _status_line_fits()), endpoint=endpoint)
            finally:
                if realtime and cfg.controller.realtime:
                    leave_realtime()
            if core.state not in (State.SAFE, State.FAULT):
                log.warning("run.tick_limit_reached", ticks=max_ticks, state=core.state.name)
    finally:
        if endpoint is not None:
            endpoint.close()
        backend.close()
        log_path = str(writer.close()) if writer is not None else None
    summary = build_summary(core, stats, clock, backend, log_path, achieved)
    if endpoint is not None:
        summary["telemetry"] = endpoint.counters()
    if summary_path:
        write_summary(summary, summary_path)
    return RunResult(summary, log_path, 1 if core.state == State.FAULT else 0)


def _open_endpoint(cfg: RigConfig, boards: list):
    """The console endpoint of the config file (None for a config without a file, or when it cannot be had)."""
    from pathlib import Path

    from controller.telemetry import JobEndpoint

    if cfg.source == "<defaults>" or not Path(cfg.source).is_file():
        return None
    return JobEndpoint.open(cfg.source, cfg.period_s, boards)


def write_summary(summary: dict, path: str) -> None:
    """The summary JSON, whole or not at all; a path that fails now (checked before the run) still leaves it on stdout."""
    from controller.outputs import write_text_atomic

    text = json.dumps(summary, indent=2) + "\n"
    try:
        write_text_atomic(path, text)
    except OSError as exc:
        log.error("summary.not_written", path=path, error=exc.strerror or str(exc))
        sys.stdout.write(f"summary (not written to {path}: {exc.strerror or exc}):\n{text}")


def _stop_condition(signal_flag, core: ControlCore, stop_tick: int | None):
    """Stop cause for run_ticks: a signal, or --duration reached (then the move home still runs)."""
    from controller.tick import COL

    def cause():
        if signal_flag():
            return "signal"
        if stop_tick is not None and core.row[COL["tick"]] + 1 >= stop_tick:
            return f"--duration {stop_tick * core.dt:g} s reached"
        return ""

    return cause


def build_summary(core: ControlCore, stats: LoopStats, clock, backend, log_path, achieved) -> dict:
    sup = core.supervisor
    return {
        "ticks": stats.ticks,
        "duration_s": round(stats.ticks * core.dt, 4),
        "overruns": int(getattr(clock, "skipped", 0)),
        "jitter_us": stats.percentiles("lateness_us"),
        "tick_compute_us": stats.percentiles("compute_us"),
        "exchange_us": stats.percentiles("exchange_us"),
        "control_us": stats.percentiles("control_us"),
        "tracking_error_mm": core.tracking_error_mm(),
        "final_state": core.state.name,
        "faults": [f.as_dict() for f in sup.faults],
        "stroke_violations": sup.stroke_violations,
        "link": backend.link_stats(),
        "log_path": log_path,
        "law": core.law.name,
        "transitions": [{"tick": t, "from": a.name, "to": b.name, "cause": c} for t, a, b, c in sup.transitions],
        "realtime": achieved,
    }


def print_summary_table(summary: dict, stream=None) -> None:
    stream = stream or sys.stdout  # looked up per call: a default bound at import outlives a redirected stdout
    w = stream.write
    w("\n== run summary ==\n")
    w(f"final state        {summary['final_state']}   law {summary['law']}   ticks {summary['ticks']}   duration {summary['duration_s']} s\n")
    w(f"overruns           {summary['overruns']}   stroke violations {summary['stroke_violations']}\n")
    for key in ("jitter_us", "tick_compute_us", "exchange_us", "control_us"):
        v = summary.get(key)
        if v is None:
            continue
        w(f"{key:<18} p50 {v['p50']:>8.1f}   p99 {v['p99']:>8.1f}   max {v['max']:>8.1f}\n")
    err = summary["tracking_error_mm"]
    w("tracking error mm  " + "  ".join(f"c{i + 1}" .rjust(7) for i in range(6)) + "\n")
    w("  rms              " + "  ".join(f"{x:7.3f}" for x in err["rms"]) + "\n")
    w("  max              " + "  ".join(f"{x:7.3f}" for x in err["max"]) + "\n")
    for fault in summary["faults"]:
        w(f"FAULT at tick {fault['tick']}: {fault['fault']}: {fault['cause']}\n")
    for board, link in (summary.get("link") or {}).items():
        w(f"link {board}: {link}\n")
    if summary.get("log_path"):
        w(f"log                {summary['log_path']}\n")
    stream.flush()


def run_main_job(cfg: RigConfig, duration_s: float | None = None, summary_path: str | None = None,
                 log_format: str | None = None) -> int:
    """`platformd --config FILE`: the configured trajectory on the configured backend, in real time, published to the console."""
    configure_logging(cfg.logging.level, log_format)
    reference = configured_reference(cfg)
    result = execute(cfg, reference, duration_s=duration_s, summary_path=summary_path, publish=True)
    print_summary_table(result.summary)
    return result.exit_code

def run_offline(cfg: RigConfig, stroke_reference: np.ndarray | None = None, law: str | None = None, *,
                log_dir: str | None = None, metadata: dict | None = None, realtime: bool = False,
                status: bool = False, duration_s: float | None = None, backend_options: dict | None = None,
                publish: bool = False) -> RunResult:
    """Run the configured trajectory, or a per-cylinder stroke reference (N, 6) in m at the control rate.

    Returns RunResult(summary, log_path, exit_code). With log_dir the run log goes there instead of
    the config's logging.dir. It does not publish to the console unless publish=True.
    """
    if log_dir is not None:
        from rig.config import config_from_dict, merge_tables

        raw = merge_tables(cfg.raw, {"logging": {"dir": str(log_dir)}})
        cfg = _with_raw(cfg, config_from_dict(raw, cfg.source))
    if stroke_reference is None:
        reference = configured_reference(cfg)
    else:
        reference = reference_from_strokes(cfg, stroke_reference)
    return execute(cfg, reference, law=law, realtime=realtime, metadata=metadata, status=status,
                   duration_s=duration_s, backend_options=backend_options, publish=publish)


def _with_raw(original: RigConfig, new: RigConfig) -> RigConfig:
    new._source = original.source
    return new


def mid_stroke_hold(cfg: RigConfig, seconds: float) -> np.ndarray:
    """A stroke reference holding every cylinder at mid-stroke (a building block for identification signals)."""
    n = int(round(seconds * cfg.controller.rate_hz))
    return np.full((n, 6), 0.5 * cfg.cylinders.stroke_m)
