"""Replay on the wire: the loop and the log's own serial or CAN HAL re-run on a run's raw traffic, every frame and command compared.

The HAL's ports (or bus) are replaced by stand-ins playing the recording (hal.playback) and it waits on a
VirtualClock, so the replay is exact whatever this machine's load. The loop runs ControlCore through
controller.loop.run_ticks on the recorded tick numbers, so the HAL (framing, CRC, sequence numbers,
feedback decoding, calibration) and the controller are both checked against the recording.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hal.clock import VirtualClock
from hal.playback import SHOWN, FrameTally
from hal.transports import WIRE_TRANSPORTS
from runlog.reader import LogError, RunLog
from runlog.schema import COLUMN_INDEX, SEGMENTS


@dataclass
class WireResult(FrameTally):
    """The frames the HAL wrote against the recorded ones, and the commands the loop computed against the logged ones."""

    ticks: int = 0
    command_mismatches: int = 0  # logged u vs the u the replayed loop computed

    @property
    def mismatches(self) -> int:
        return self.frame_mismatches + self.command_mismatches


class ReplayClock:
    """The recorded tick numbers (gaps where the live loop skipped ticks), without waiting."""

    def __init__(self, ticks: np.ndarray):
        self.following = {int(a): int(b) for a, b in zip(ticks[:-1], ticks[1:])}
        self.last = int(ticks[-1]) if len(ticks) else 0
        self.skipped = 0

    def wait(self, tick: int) -> int:
        return 0

    def next_tick(self, tick: int) -> int:
        return self.following.get(tick, self.last + 1)


class RowCollector:
    """Stands in for the run-log writer: keeps a copy of every row."""

    def __init__(self):
        self.rows: list[np.ndarray] = []

    def append(self, row: np.ndarray) -> None:
        self.rows.append(row.copy())


def config_of(log: RunLog, overrides: dict | None = None):
    """The config the run was recorded with (from the log's metadata), with `overrides` merged in."""
    from rig.config import config_from_dict, merge_tables

    raw = log.metadata.get("config")
    if not isinstance(raw, dict):
        raise LogError(log.path, "the log's metadata has no config: cannot rebuild the controller")
    if overrides:
        raw = merge_tables(raw, overrides)
    return config_from_dict(raw, log.metadata.get("config_source", f"{log.path} (metadata)"))


def main_reference(cfg, log: RunLog):
    """The reference the run followed: regenerated from the config when it was a pose trajectory, else the logged rows."""
    from controller.trajectory import Reference, configured_reference
    from rig.errors import UserError

    segment = log.column("segment") if log.has("segment") else None
    main = np.flatnonzero(segment == SEGMENTS["main"]) if segment is not None else np.zeros(0, int)
    pose_given = main.size == 0 or np.isfinite(log.column("pose_d_u")[main]).any()
    if pose_given:
        try:
            return configured_reference(cfg), "regenerated from the config's trajectory"
        except UserError as exc:
            if main.size == 0:
                raise LogError(log.path, f"cannot rebuild the reference: {exc}") from None
    if main.size == 0:
        raise LogError(log.path, "the log has no rows of the main reference (segment column) to replay against")
    columns = {p: np.column_stack([log.column(f"{p}_{c}")[main] for c in range(1, 7)]) for p in ("ref", "ref_vel", "ref_acc")}
    pose = np.column_stack([log.column(f"pose_d_{d}")[main] for d in ("u", "v", "w", "alpha", "beta", "gamma")])
    t = np.arange(main.size) * cfg.period_s
    return Reference(t, columns["ref"], columns["ref_vel"], columns["ref_acc"], pose), "the logged main-segment rows"


def replay_on_wire(log: RunLog, raw_path: str | Path, overrides: dict | None = None,
                   stop_requested_at: int | None = None) -> WireResult:
    """Run the loop with the HAL of the log's transport on the run's raw traffic; compare frames and commands."""
    from controller.loop import StatusLine, run_ticks
    from controller.tick import ControlCore

    cfg = config_of(log, overrides)
    result = WireResult()
    backend = capture_backend(log, cfg, Path(raw_path), result, VirtualClock())
    core = ControlCore(cfg, main_reference(cfg, log)[0], log.controller)
    collector = RowCollector()
    ticks = log.column("tick").astype(np.int64)
    stop = (lambda: False) if stop_requested_at is None else (lambda: core.row[COLUMN_INDEX["tick"]] >= stop_requested_at - 1)
    backend.open()
    try:
        run_ticks(backend, core, collector, ReplayClock(ticks), int(ticks[-1]) + 1 if len(ticks) else 0, stop,
                  StatusLine(False, stream=sys.stderr))
    finally:
        backend.close()
    _compare_commands(result, log, collector.rows)
    return result


def capture_backend(log: RunLog, cfg, raw_path: Path, tally: FrameTally, clock: VirtualClock):
    """The log's own HAL backend class on `clock`, its port or bus replaced by the recording."""
    wire = WIRE_TRANSPORTS.get(cfg.boards.transport)
    if wire is None:
        raise LogError(log.path, f"replay on the wire needs a serial or CAN run; this log's transport is {cfg.boards.transport!r}")
    return wire.on_recording(cfg, raw_path, tally, clock)


def _compare_commands(result: WireResult, log: RunLog, rows: list[np.ndarray]) -> None:
    result.ticks = len(rows)
    u_cols = [COLUMN_INDEX[f"u_{c}"] for c in range(1, 7)]
    logged = np.column_stack([log.u(c) for c in range(1, 7)])
    n = min(len(rows), len(logged))
    got = np.array([r[u_cols] for r in rows[:n]]).reshape(n, 6)
    differ = np.argwhere(got != logged[:n])
    result.command_mismatches = len(differ) + 6 * abs(len(rows) - len(logged))
    for k, c in differ[: max(0, SHOWN - len(result.first))]:
        result.first.append({"tick": int(log.column("tick")[k]), "cylinder": int(c) + 1,
                             "expected": float(logged[k, c]), "got": float(got[k, c])})
