"""The tick loop: exchange -> ControlCore.step -> record, on a deadline clock (live) or free-running (offline)."""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field

import numpy as np
import structlog

from controller.tick import COL, SPAN, ControlCore
from controller.safety import State
from hal.backend import Backend, Command

log = structlog.get_logger("controller.loop")
TERMINAL = (State.SAFE, State.FAULT)


TIMINGS = ("lateness_us", "compute_us", "exchange_us", "control_us")
REPORTED = {"lateness_us": "wake_lateness_us", "compute_us": "compute_us", "exchange_us": "exchange_us", "control_us": "control_us"}


@dataclass
class LoopStats:
    """Per-tick timings kept in preallocated arrays (no allocation in the loop).

    compute_us = exchange_us (the link round trip, or the in-process sim's physics) + control_us
    (commands, supervisor, reference, law, clamp, record, telemetry).
    """

    capacity: int
    ticks: int = 0
    lateness_us: np.ndarray = field(init=False)
    compute_us: np.ndarray = field(init=False)
    exchange_us: np.ndarray = field(init=False)
    control_us: np.ndarray = field(init=False)

    def __post_init__(self):
        for name in TIMINGS:
            setattr(self, name, np.zeros(self.capacity))
        # numpy's first percentile call imports and sets up ~17 ms of machinery: paid here, before the
        # clock starts, not in tick 0's status line (which made the first live tick 20 ms late: ticks
        # 0 -> 2 in every HIL log, two thirds of the boards' 30 ms watchdog)
        np.percentile(self.lateness_us[:1], [50, 99])

    def add(self, lateness_us: float, exchange_us: float, control_us: float) -> None:
        i = self.ticks % self.capacity
        self.lateness_us[i] = lateness_us
        self.exchange_us[i] = exchange_us
        self.control_us[i] = control_us
        self.compute_us[i] = exchange_us + control_us
        self.ticks += 1

    def percentiles(self, which: str) -> dict:
        data = getattr(self, which)[: min(self.ticks, self.capacity)]
        if data.size == 0:
            return {"p50": 0.0, "p99": 0.0, "max": 0.0}
        p50, p99 = np.percentile(data, [50, 99])
        return {"p50": round(float(p50), 1), "p99": round(float(p99), 1), "max": round(float(data.max()), 1)}


CLEAR_LINE = "\r\x1b[K"  # back to column 0 and erase to the end of the line


class StatusLine:
    """One live status line, at most twice a second (redrawn in place on a terminal).

    A log event on the same terminal first calls StatusLine.clear_for_log(), so it starts on a clean
    line instead of after the status text; the next update draws the status line again below it.
    """

    shown: "StatusLine | None" = None  # the line on the terminal now, if any

    def __init__(self, enabled: bool, stream=None):
        self.enabled = enabled
        self.stream = stream if stream is not None else sys.stderr  # resolved now: a test may swap sys.stderr later
        self.tty = bool(enabled and self.stream is not None and self.stream.isatty())
        self.last = 0.0

    def maybe(self, core: ControlCore, tick: int, stats: LoopStats, skipped: int) -> None:
        now = time.monotonic()
        if not self.enabled or now - self.last < 0.5:
            return
        self.last = now
        err = 1000 * np.max(np.abs(core.row[SPAN['pos']] - core.row[SPAN['ref']]))
        text = (f"t={tick * core.dt:7.2f}s  {core.state.name:<8} seg={core.segment_name:<8} |e|max={err:6.2f}mm "
                f"late_p99={stats.percentiles('lateness_us')['p99']:7.0f}us overruns={skipped}")
        if self.tty:
            self.stream.write(CLEAR_LINE + text)
            StatusLine.shown = self
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    @classmethod
    def clear_for_log(cls) -> None:
        """Erase the status line now on the terminal (a log line is about to be written there)."""
        line, cls.shown = cls.shown, None
        if line is not None:
            line.stream.write(CLEAR_LINE)
            line.stream.flush()

    def done(self) -> None:
        if StatusLine.shown is self:
            self.stream.write("\n")
            self.stream.flush()
            StatusLine.shown = None


def link_summary(stats: dict) -> dict:
    """The few link counters worth a once-a-second event, per board."""
    keep = ("frames_sent", "frames_received", "crc_errors", "misses", "late_replies")
    return {board: {k: v[k] for k in keep if k in v} for board, v in stats.items() if isinstance(v, dict)}


def stats_fields(core: ControlCore, stats: LoopStats, clock, link: dict) -> dict:
    """What the once-a-second loop.stats event and the console's status share."""
    return {"tick": int(core.row[COL["tick"]]), "ticks": stats.ticks, "overruns": int(getattr(clock, "skipped", 0)),
            "state": core.state.name, **{REPORTED[name]: stats.percentiles(name) for name in TIMINGS}, "link": link}


def short_stats(fields: dict) -> str:
    """loop.stats in one short line for a terminal: counters, state, lateness and tick p99, link misses and CRC errors summed.

    The exchange/control split and the per-board counters are in the JSON format, the summary and the console.
    """
    def p99(name):
        return fields.get(name, {}).get("p99", 0.0)
    boards = [v for v in (fields.get("link") or {}).values() if isinstance(v, dict)]
    misses = sum(int(v.get("misses", 0)) for v in boards)
    crc = sum(int(v.get("crc_errors", 0)) for v in boards)
    return (f"ticks={fields.get('ticks')} overruns={fields.get('overruns')} state={fields.get('state')} "
            f"late_p99={p99('wake_lateness_us'):.0f}us compute_p99={p99('compute_us'):.0f}us misses={misses} crc={crc}")


def _take_commands(core: ControlCore, tick: int, stop_requested, endpoint, stop_sent: bool) -> bool:
    """A console command (polled once, never waited for) and the stop condition, both through the supervisor."""
    if endpoint is not None:
        command = endpoint.inbox.poll()
        if command == "stop_now":
            core.stop_now(tick, endpoint.cause(command))
        elif command == "stop":
            core.request_stop(tick, endpoint.cause(command))
            stop_sent = True
    if not stop_sent:
        cause = stop_requested()
        if cause:
            core.request_stop(tick, cause if isinstance(cause, str) else "signal")
            stop_sent = True
    return stop_sent


def run_ticks(backend: Backend, core: ControlCore, writer, clock, max_ticks: int, stop_requested=lambda: False,
              status: StatusLine | None = None, stats_period_s: float = 1.0, endpoint=None) -> LoopStats:
    """Run until SAFE/FAULT or max_ticks; the caller opened the backend and closes it.

    endpoint (a controller.telemetry.JobEndpoint, or None): each tick's row goes to the console, its
    commands are polled once per tick, and a status goes out once a second and at every transition.
    """
    stats = LoopStats(capacity=max(max_ticks, 1))
    status = status or StatusLine(False)
    pending = Command.safe()
    tick = 0
    stop_sent = False
    transitions = core.supervisor.transitions
    next_stats = time.monotonic() + stats_period_s
    while tick < max_ticks:
        lateness_ns = clock.wait(tick)
        start = time.perf_counter_ns()
        fb = backend.exchange(pending)
        exchanged = time.perf_counter_ns()
        was_fault = core.state == State.FAULT
        seen = len(transitions)
        stop_sent = _take_commands(core, tick, stop_requested, endpoint, stop_sent)
        pending = core.step(tick, fb)
        if core.state == State.FAULT and not was_fault:
            backend.stop_now()  # valves closed in this tick, not at the next exchange
        core.row[COL["wake_lateness_us"]] = lateness_ns / 1000
        core.row[COL["compute_us"]] = (time.perf_counter_ns() - start) / 1000
        if writer is not None:
            writer.append(core.row)
        if endpoint is not None:
            endpoint.tap.send_row(core.row)
        stats.add(lateness_ns / 1000, (exchanged - start) / 1000, (time.perf_counter_ns() - exchanged) / 1000)
        if endpoint is not None and len(transitions) != seen:  # a few times per run: the console hears of it at once
            endpoint.publish_transition(core, tick)  # (out of band like the once-a-second status, after the tick's timing)
        if time.monotonic() >= next_stats:  # once a second of wall time, live or offline
            next_stats += stats_period_s
            _once_a_second(core, stats, clock, backend, endpoint)
        status.maybe(core, tick, stats, clock.skipped)
        if core.state in TERMINAL:
            break
        tick = clock.next_tick(tick)
    backend.exchange(Command.safe())
    if endpoint is not None:  # the final state and causes, whatever the once-a-second timer said last
        endpoint.publish_status(core, stats_fields(core, stats, clock, backend.link_stats()))
    status.done()
    return stats


def _once_a_second(core: ControlCore, stats: LoopStats, clock, backend: Backend, endpoint) -> None:
    link = backend.link_stats()
    fields = stats_fields(core, stats, clock, link)
    log.info("loop.stats", **{**fields, "link": link_summary(link)})
    if endpoint is not None:
        endpoint.publish_status(core, fields)
