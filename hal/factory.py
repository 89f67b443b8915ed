"""Pick the Backend implementation named by the config (sim, serial, can, replay)."""
from __future__ import annotations

from hal.backend import Backend, BackendError
from rig.config import RigConfig


def make_backend(cfg: RigConfig, **options) -> Backend:
    transport = cfg.boards.transport
    if transport == "sim":
        from sim_backend.backend import SimBackend

        return SimBackend(cfg, **options)
    if transport == "serial":
        from hal.serial_backend import SerialBackend

        return SerialBackend(cfg, **options)
    if transport == "can":
        from hal.can_backend import CanBackend

        return CanBackend(cfg, **options)
    if transport == "replay":
        from hal.replay_backend import ReplayBackend

        return ReplayBackend(cfg, **options)
    raise BackendError(f"boards.transport = {transport!r}: unknown transport")
