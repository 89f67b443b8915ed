"""The Backend interface every transport implements: physical units in and out, errors as values."""
from __future__ import annotations

import enum
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

from rig.errors import RuntimeFault, UserError

N_CYLINDERS = 6
N_BOARDS = 3


class BackendError(UserError):
    """A backend could not be opened as configured (port missing, wrong board id, firmware or resolution)."""


class BoardNotAnswering(RuntimeFault):
    """A board never answered IDENTIFY during open(): a fault of the rig (power, wiring), not of the config."""


class LinkError(enum.IntEnum):
    """Per board result of one exchange; the loop acts on these, nothing is raised."""

    OK = 0
    MISS = 1  # no reply within the tick
    CRC = 2  # a reply arrived but failed its CRC / decoding
    STALE = 3  # a reply echoed an old sequence number
    FAULT = 4  # the board reports a latched fault (watchdog, e-stop, ...)
    DISCONNECTED = 5  # the port or bus is gone


class DioOut(enum.IntFlag):
    VALVE_ENABLE = 1
    PUMP_ENABLE = 2


class DioIn(enum.IntFlag):
    ESTOP = 1  # set while the e-stop is pressed
    LIMIT_SWITCH = 2  # set while an end-of-stroke switch is hit
    VALVE_POWER_OK = 4  # set while the valve amplifier supply is good


class BoardStatus(enum.IntFlag):
    WATCHDOG_TRIPPED = 1
    FAULT_LATCHED = 2
    ESTOP_LATCHED = 4
    ADC_RAIL = 8


@dataclass
class Command:
    """What the host asks for in one tick."""

    valve_v: np.ndarray = field(default_factory=lambda: np.zeros(N_CYLINDERS))  # (6,) V, cylinder order 1..6
    dio_out: np.ndarray = field(default_factory=lambda: np.zeros(N_BOARDS, dtype=np.uint8))  # (3,) DioOut bits per board

    @classmethod
    def safe(cls) -> "Command":
        return cls()


@dataclass
class Feedback:
    """What the boards reported in one tick (positions are stroke positions from full retraction)."""

    position_m: np.ndarray  # (6,) m
    adc_counts: np.ndarray  # (6,) raw LVDT counts
    dac_counts: np.ndarray  # (6,) counts that were sent for the command of this exchange
    dio_in: np.ndarray  # (3,) DioIn bits
    status: np.ndarray  # (3,) BoardStatus bits
    seq_echo: np.ndarray  # (3,) echoed sequence numbers
    board_time_us: np.ndarray  # (3,) board clocks
    link: np.ndarray  # (3,) LinkError per board

    @property
    def all_ok(self) -> bool:
        return bool(np.all(self.link == LinkError.OK))


class Backend(ABC):
    """One interface for sim, serial, CAN and replay: the loop cannot tell them apart.

    exchange(cmd) sends this tick's command (applied by the boards on receipt and held until
    the next one) and returns the feedback the boards sampled as they applied it. The loop
    therefore computes tick k's command from tick k's feedback and sends it in tick k+1's
    exchange: one tick of computational delay, the same on every transport.
    """

    @abstractmethod
    def open(self) -> list[dict]:
        """Identify each board, check firmware and channels, configure the watchdog; info per board."""

    @abstractmethod
    def exchange(self, cmd: Command) -> Feedback:
        """One tick's round trip. Never raises for link trouble: see Feedback.link."""

    @abstractmethod
    def close(self) -> None:
        """Valves to zero, enables off, ports released. Safe to call twice."""

    def stop_now(self) -> None:
        """Zero every valve immediately (within this tick), without waiting for replies.

        Used by the supervisor on FAULT so valves close in the same tick; transports override it.
        """

    def link_stats(self) -> dict:
        """Per board counters: frames_sent, frames_received, crc_errors, misses, late_replies, rtt_us p50/p99."""
        return {}

    def clear_faults(self) -> None:
        """Ask every board to clear its latched fault (explicit recovery)."""

    def record_raw_traffic_to(self, path: str) -> bool:
        """Record every frame that crosses the wire into `path` from open() on; whether this call started a recording.

        False where there is no wire (sim, replay) or a recording was already asked for when the backend was built.
        """
        return False

    def tick_clock(self):
        """The tick clock the loop must follow instead of real time (a replay: the recorded ticks), or None."""
        return None

    def __enter__(self):
        self.open()
        return self

    def __exit__(self, *exc):
        self.close()
        return False
