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


@dataclass
class LoopStats:
    """Per-tick timings kept in preallocated arrays (no allocation in the loop)."""

    capacity: int
    ticks: int = 0
    lateness_us: np.ndarray = field(init=False)
    compute_us: np.ndarray = field(init=False)

    def __post_init__(self):
        self.lateness_us = np.zeros(self.capacity)
        self.compute_us = np.zeros(self.capacity)

    def add(self, lateness_us: float, compute_us: float) -> None:
        i = self.ticks % self.capacity
        self.lateness_us[i] = lateness_us
        self.compute_us[i] = compute_us
        self.ticks += 1

    def percentiles(self, which: str) -> dict:
        data = getattr(self, which)[: min(self.ticks, self.capacity)]
        if data.size == 0:
            return {"p50": 0.0, "p99": 0.0, "max": 0.0}
        p50, p99 = np.percentile(data, [50, 99])
        return {"p50": round(float(p50), 1), "p99": round(float(p99), 1), "max": round(float(data.max()), 1)}


class StatusLine:
    """One live status line, at most twice a second (overwritten in place on a terminal)."""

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
        self.stream.write(("\r" + text) if self.tty else text + "\n")
        self.stream.flush()

    def done(self) -> None:
        if self.enabled and self.tty:
            self.stream.write("\n")


def link_summary(stats: dict) -> dict:
    """The few link counters worth a once-a-second event, per board."""
    keep = ("frames_sent", "frames_received", "crc_errors", "misses", "late_replies")
    return {board: {k: v[k] for k in keep if k in v} for board, v in stats.items() if isinstance(v, dict)}


def run_ticks(backend: Backend, core: ControlCore, writer, clock, max_ticks: int, stop_requested=lambda: False,
              status: StatusLine | None = None, stats_period_s: float = 1.0) -> LoopStats:
    """Run until SAFE/FAULT or max_ticks; the caller opened the backend and closes it."""
    stats = LoopStats(capacity=max(max_ticks, 1))
    status = status or StatusLine(False)
    pending = Command.safe()
    tick = 0
    stop_sent = False
    next_stats = time.monotonic() + stats_period_s
    while tick < max_ticks:
        lateness_ns = clock.wait(tick)
        start = time.perf_counter_ns()
        fb = backend.exchange(pending)
        if not stop_sent:
            cause = stop_requested()
            if cause:
                core.request_stop(tick, cause if isinstance(cause, str) else "signal")
                stop_sent = True
        was_fault = core.state == State.FAULT
        pending = core.step(tick, fb)
        if core.state == State.FAULT and not was_fault:
            backend.stop_now()  # valves closed in this tick, not at the next exchange
        compute_us = (time.perf_counter_ns() - start) / 1000
        core.row[COL["wake_lateness_us"]] = lateness_ns / 1000
        core.row[COL["compute_us"]] = compute_us
        if writer is not None:
            writer.append(core.row)
        stats.add(lateness_ns / 1000, compute_us)
        if time.monotonic() >= next_stats:  # once a second of wall time, live or offline
            next_stats += stats_period_s
            log.info("loop.stats", ticks=stats.ticks, overruns=clock.skipped, state=core.state.name,
                     wake_lateness_us=stats.percentiles("lateness_us"), compute_us=stats.percentiles("compute_us"),
                     link=link_summary(backend.link_stats()))
        status.maybe(core, tick, stats, clock.skipped)
        if core.state in TERMINAL:
            break
        tick = clock.next_tick(tick)
    backend.exchange(Command.safe())
    status.done()
    return stats
