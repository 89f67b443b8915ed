"""The composition root: which Backend class each boards.transport names, and which tick clock the loop follows."""
from __future__ import annotations

from controller.realtime import DeadlineClock, FreeRunClock
from hal.backend import Backend, BackendError
from hal.transports import WIRE_TRANSPORTS, import_class
from rig.config import RigConfig

# boards.transport -> "module:Class", imported when chosen (a sim run never loads pyserial or python-can)
BACKENDS: dict[str, str] = {
    "sim": "sim_backend.backend:SimBackend",
    **{name: wire.backend for name, wire in WIRE_TRANSPORTS.items()},
    "replay": "controller.replay_backend:ReplayBackend",
}


def backend_class(transport: str) -> type[Backend]:
    if transport not in BACKENDS:
        raise BackendError(f"boards.transport = {transport!r}: unknown transport")
    return import_class(BACKENDS[transport])


def make_backend(cfg: RigConfig, **options) -> Backend:
    """The Backend the config names, on the system clock (a replay builds its own on virtual time)."""
    return backend_class(cfg.boards.transport)(cfg, **options)


def tick_clock(backend: Backend, period_s: float, realtime: bool):
    """The backend's own tick clock if it has one (a replay: the recorded ticks), else deadlines (live) or free-running."""
    clock = backend.tick_clock()
    if clock is not None:
        return clock
    return DeadlineClock(period_s) if realtime else FreeRunClock()
