"""The descriptor of each wire transport, by config name: backend class, raw capture suffix and decoder, replay
stand-in, and the emulated boards' end of the wire.

The config accepts the names of rig.cfg_hal.TRANSPORT_NAMES; the composition root (controller.backends)
and `platformd sim-boards` take their parts from here. Classes and functions of other layers are named as
"module:attribute" strings, imported on first use (hal itself never imports the sim).
tests/hal/test_transport_tables.py checks that every part resolves and that the names agree.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from hal import playback, raw_capture


@dataclass(frozen=True)
class WireTransport:
    """One transport over a wire to the three boards."""

    name: str  # boards.transport
    backend: str  # "module:Class", imported on first use (python-can and pyserial load only when needed)
    raw_suffix: str  # what a live run with [logging] raw_traffic = true records beside its log
    capture_suffixes: tuple[str, ...]  # file suffixes read as this transport's raw traffic
    recorded_feedback: Callable[[Path], dict[int, list[dict]]]  # board id -> its FEEDBACK frames in the capture
    on_recording: Callable  # (cfg, raw_path, FrameTally, VirtualClock) -> the backend with the capture as its wire
    emulator: str  # "module:function": cfg -> the emulated boards' end of the wire (`platformd sim-boards`)

    def backend_class(self) -> type:
        return import_class(self.backend)

    def emulator_factory(self) -> Callable:
        return import_class(self.emulator)


WIRE_TRANSPORTS = {t.name: t for t in (
    WireTransport("serial", "hal.serial_backend:SerialBackend", ".capture", (".capture",),
                  raw_capture.serial_feedback, playback.serial_on_recording, "sim_backend.emulator_transport:pty_transport_for"),
    WireTransport("can", "hal.can_backend:CanBackend", ".blf", (".blf", ".asc", ".log", ".trc"),
                  raw_capture.can_feedback, playback.can_on_recording, "sim_backend.emulator_transport:can_transport_for"),
)}
TEXT_CAPTURE = WIRE_TRANSPORTS["serial"]  # a capture whose suffix names no transport is read as the serial text format


def import_class(path: str):
    """The class (or function) named "package.module:Name"."""
    module, _, name = path.partition(":")
    return getattr(importlib.import_module(module), name)


def raw_traffic_suffix(transport: str) -> str | None:
    """The suffix of the raw traffic a run on `transport` records (None where there is no wire: sim, replay)."""
    wire = WIRE_TRANSPORTS.get(transport)
    return None if wire is None else wire.raw_suffix


def capture_transport(path: str | Path) -> WireTransport:
    """The transport whose raw traffic the file at `path` is, by its suffix."""
    suffix = Path(path).suffix.lower()
    return next((t for t in WIRE_TRANSPORTS.values() if suffix in t.capture_suffixes), TEXT_CAPTURE)
