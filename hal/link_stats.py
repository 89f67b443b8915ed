"""Per board link counters and round-trip times, reported as the run summary's `link` object."""
from __future__ import annotations

import numpy as np

RTT_WINDOW = 1 << 16  # newest round trips kept for the percentiles (~11 min at 100 Hz)


class BoardLinkStats:
    """Counters of one board's link; rtt samples in a fixed ring buffer (no allocation per tick)."""

    def __init__(self):
        self.frames_sent = 0
        self.frames_received = 0
        self.crc_errors = 0
        self.misses = 0
        self.late_replies = 0
        self.stale = 0
        self.faults_reported = 0
        self.disconnects = 0
        self.send_errors = 0
        self._rtt_us = np.zeros(RTT_WINDOW)
        self._rtt_count = 0

    def add_rtt(self, seconds: float) -> None:
        self._rtt_us[self._rtt_count % RTT_WINDOW] = seconds * 1e6
        self._rtt_count += 1

    def rtt_samples_us(self) -> np.ndarray:
        return self._rtt_us[: min(self._rtt_count, RTT_WINDOW)].copy()

    def as_dict(self) -> dict:
        rtt = self.rtt_samples_us()
        p50, p99 = (float(v) for v in np.percentile(rtt, [50, 99])) if rtt.size else (None, None)
        return {
            "frames_sent": self.frames_sent,
            "frames_received": self.frames_received,
            "crc_errors": self.crc_errors,
            "misses": self.misses,
            "late_replies": self.late_replies,
            "stale": self.stale,
            "faults_reported": self.faults_reported,
            "disconnects": self.disconnects,
            "send_errors": self.send_errors,
            "rtt_us": {"p50": _round(p50), "p99": _round(p99), "samples": int(rtt.size)},
        }


def _round(value):
    return None if value is None else round(value, 1)
