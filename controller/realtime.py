"""Best-effort real-time process setup (SCHED_FIFO, mlockall, CPU affinity, frozen GC) and the absolute-deadline clock."""
from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import time

import structlog

log = structlog.get_logger("controller.realtime")
MCL_CURRENT, MCL_FUTURE = 1, 2


def enter_realtime(cpu: int = -1, priority: int = 50) -> dict:
    """Try each real-time measure; log the ones not permitted. Returns what was achieved."""
    achieved = {}
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        achieved["sched_fifo"] = True
    except (PermissionError, OSError, AttributeError) as exc:
        achieved["sched_fifo"] = False
        log.warning("realtime.sched_fifo_not_permitted", reason=str(exc))
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        ok = libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0
        achieved["mlockall"] = ok
        if not ok:
            log.warning("realtime.mlockall_not_permitted", errno=ctypes.get_errno())
    except OSError as exc:
        achieved["mlockall"] = False
        log.warning("realtime.mlockall_not_permitted", reason=str(exc))
    try:
        cpus = sorted(os.sched_getaffinity(0))
        target = cpus[-1] if cpu < 0 else cpu
        os.sched_setaffinity(0, {target})
        achieved["cpu"] = target
    except (OSError, AttributeError, ValueError) as exc:
        achieved["cpu"] = None
        log.warning("realtime.affinity_not_permitted", reason=str(exc))
    return achieved


def leave_realtime() -> None:
    """Undo enter_realtime: normal scheduling, all CPUs, memory no longer locked (MCL_FUTURE would lock
    every later allocation of this process, e.g. reading logs after an in-process run)."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (PermissionError, OSError, AttributeError):
        pass
    try:
        ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").munlockall()
    except (OSError, AttributeError):
        pass
    try:
        os.sched_setaffinity(0, set(range(os.cpu_count() or 1)))
    except (OSError, AttributeError):
        pass


class FrozenGc:
    """No garbage collection inside the loop: freeze what exists, disable the collector, restore after."""

    def __enter__(self):
        gc.collect()
        gc.freeze()
        self.was_enabled = gc.isenabled()
        gc.disable()
        return self

    def __exit__(self, *exc):
        if self.was_enabled:
            gc.enable()
        gc.unfreeze()
        return False


class DeadlineClock:
    """Absolute deadline grid t0 + k * period (perf_counter_ns); never bursts to catch up.

    wait(k) sleeps until tick k's deadline and returns the wake lateness in ns. next_tick(k)
    returns the next tick whose deadline is still ahead, so missed ticks are skipped, counted,
    and the grid is kept.
    """

    def __init__(self, period_s: float):
        self.period_ns = int(round(period_s * 1e9))
        self.t0 = time.perf_counter_ns()
        self.skipped = 0

    def deadline(self, tick: int) -> int:
        return self.t0 + tick * self.period_ns

    def wait(self, tick: int) -> int:
        target = self.deadline(tick)
        remaining = target - time.perf_counter_ns()
        if remaining > 0:
            time.sleep(remaining / 1e9)
        return time.perf_counter_ns() - target

    def next_tick(self, tick: int) -> int:
        now = time.perf_counter_ns()
        nxt = tick + 1
        if now >= self.deadline(nxt):
            behind = (now - self.t0) // self.period_ns + 1
            self.skipped += int(behind - nxt)
            nxt = int(behind)
        return nxt


class FreeRunClock:
    """As fast as possible (offline / CI runs): no waiting, no skipped ticks."""

    skipped = 0

    def wait(self, tick: int) -> int:
        return 0

    def next_tick(self, tick: int) -> int:
        return tick + 1
