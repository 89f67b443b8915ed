"""Config schema of the [boards] section: three dual-cylinder boards and their transport (owned by hal)."""
from typing import Literal

from pydantic import Field, model_validator

from rig.base import Section


class BoardEntry(Section):
    """One microcontroller board driving two cylinders."""

    id: int = Field(ge=1, le=15, description="board id on the wire")
    cylinders: tuple[int, int] = Field(description="the two cylinders (1-6) this board drives: DAC/ADC channel 0, 1")
    port: str = Field("", description="serial device for transport 'serial' (e.g. /dev/ttyUSB0, loop://)")


class CanBus(Section):
    """python-can bus shared by the three boards for transport 'can'."""

    interface: str = Field("virtual", description="python-can interface name (socketcan, pcan, kvaser, slcan, virtual, ...)")
    channel: str = Field("platformd", description="python-can channel")
    bitrate: int = Field(1_000_000, gt=0, description="bit/s")


class BoardsSection(Section):
    """Transport and board table."""

    transport: Literal["sim", "serial", "can"] = "sim"
    baud: int = Field(115200, gt=0, description="serial baud rate, bit/s")
    reply_timeout_s: float = Field(0.004, gt=0, lt=0.01, description="wait for a board reply within the tick, s")
    can: CanBus = CanBus()
    board: tuple[BoardEntry, ...] = (
        BoardEntry(id=1, cylinders=(1, 2)),
        BoardEntry(id=2, cylinders=(3, 4)),
        BoardEntry(id=3, cylinders=(5, 6)),
    )

    @model_validator(mode="after")
    def _each_cylinder_once(self):
        used = sorted(c for b in self.board for c in b.cylinders)
        if used != [1, 2, 3, 4, 5, 6]:
            raise ValueError(f"boards must drive cylinders 1-6 exactly once each, got {used}")
        ids = [b.id for b in self.board]
        if len(set(ids)) != len(ids):
            raise ValueError(f"board ids must be unique, got {ids}")
        return self
