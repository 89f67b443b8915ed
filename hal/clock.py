"""Clocks the HAL waits on, passed in by whoever builds a backend: the system's, or a virtual one for replays."""
from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    """What the serial and CAN backends ask of time: deadlines, short sleeps and wall-clock timestamps."""

    def perf_counter(self) -> float: ...

    def monotonic(self) -> float: ...

    def sleep(self, seconds: float) -> None: ...

    def time(self) -> float: ...


SYSTEM_CLOCK: Clock = time  # the time module itself: live runs pay no indirection beyond the attribute lookup


class VirtualClock:
    """Time that moves only when the HAL sleeps or when a recording has nothing left to give.

    The HAL waits for replies against perf_counter() deadlines. Live, the replies came in time or not at
    all; in a replay on a busy machine a pause could pass a deadline and turn a recorded reply into a
    miss. On this clock a replay is exact and fast: a stand-in port or bus calls nothing_left() when the
    recording holds no more for now, which jumps past any deadline (the reply was missing live too).
    """

    JUMP_S = 10.0

    def __init__(self):
        self.now = 0.0

    def perf_counter(self) -> float:
        self.now += 1e-7  # every wait loop terminates even if it never sleeps
        return self.now

    monotonic = perf_counter

    def time(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += max(0.0, seconds)

    def nothing_left(self) -> None:
        self.now += self.JUMP_S
