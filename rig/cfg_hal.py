"""Config schema of the [boards] section: three dual-cylinder boards and their transport (owned by hal)."""
from typing import Literal, get_args

from pydantic import Field, model_validator

from rig.base import Section

TransportName = Literal["sim", "serial", "can", "replay"]
# the one list of boards.transport names: hal.transports, sim_backend.emulator_transport and
# controller.backends register their parts under these (tests/hal/test_transport_tables.py)
TRANSPORT_NAMES: tuple[str, ...] = get_args(TransportName)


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
    options: dict[str, str | int | float | bool] = Field(
        default_factory=dict, description="extra keyword arguments for can.Bus (e.g. sleep_after_open = 0 for slcan)"
    )


class EmulatorFaults(Section):
    """Faults the board emulator injects on its side of the wire (issue 9); all off by default."""

    seed: int = Field(0, description="random seed of the rate-based faults")
    corrupt_rate: float = Field(0.0, ge=0, le=1, description="fraction of replies with one byte flipped (serial) / sent as a CAN error frame")
    drop_rate: float = Field(0.0, ge=0, le=1, description="fraction of replies never sent")
    delay_rate: float = Field(0.0, ge=0, le=1, description="fraction of replies sent late")
    delay_s: float = Field(0.008, ge=0, le=1, description="how late a delayed reply is sent, s")
    garbage_rate: float = Field(0.0, ge=0, le=1, description="fraction of replies preceded by random garbage bytes")
    reset_board: int = Field(0, ge=0, le=15, description="board id that reboots at reset_at_s (0 = none)")
    reset_at_s: float = Field(0.0, ge=0, description="emulator time of the board reset, s")
    disconnect_board: int = Field(0, ge=0, le=15, description="board id whose port closes at disconnect_at_s (0 = none)")
    disconnect_at_s: float = Field(0.0, ge=0, description="emulator time of the disconnect, s")
    estop_at_s: float = Field(0.0, ge=0, description="emulator time the e-stop input goes active (0 = never), s")
    silent_board: int = Field(0, ge=0, le=15, description="board id that stops replying at silent_at_s (0 = none)")
    silent_at_s: float = Field(0.0, ge=0, description="emulator time that board stops replying, s")
    bus_off_at_s: float = Field(0.0, ge=0, description="CAN: emulator time the bus goes bus-off (error frame, then silence; 0 = never), s")
    bus_off_s: float = Field(0.5, gt=0, le=60, description="CAN: how long the bus stays off before it recovers, s")
    # firmware defects, for `platformd board-check` (each breaks one clause of docs/protocol.md section 5)
    seq_echo_7bit: bool = Field(False, description="defect: FEEDBACK echoes the COMMAND's seq modulo 128 (breaks clause 9, sequence numbers)")
    no_watchdog: bool = Field(False, description="defect: the watchdog never trips (breaks clause 5)")
    latch_self_clears: bool = Field(False, description="defect: a watchdog latch clears itself when commands resume (breaks clause 5)")
    accept_bad_crc: bool = Field(False, description="defect, serial: frames with a wrong CRC are accepted (breaks clause 8)")


class EmulatorSection(Section):
    """The board firmware emulator of `platformd sim-boards` (HIL runs and tests)."""

    plant: Literal["sim", "integrator"] = Field("sim", description="'sim': sim_backend.plant.Plant; 'integrator': a simple test plant")
    fw_version: tuple[int, int] = Field((1, 0), description="firmware version the emulated boards report (major, minor)")
    reply_delay_s: float = Field(0.0, ge=0, le=0.01, description="firmware processing time before a reply, s (above 0.0002 s it breaks clause 10, turnaround)")
    line_baud: int = Field(0, ge=0, description="serial: hold each reply back by the 8N1 wire time of request and reply at this baud (0 = pty speed)")
    faults: EmulatorFaults = EmulatorFaults()


class BoardsSection(Section):
    """Transport and board table."""

    transport: TransportName = "sim"
    baud: int = Field(115200, gt=0, description="serial baud rate, bit/s")
    reply_timeout_s: float = Field(0.004, gt=0, lt=0.01, description="wait for a board reply within the tick, s")
    ports_file: str = Field("", description="JSON file written by `platformd sim-boards` naming the devices to open (relative to the working directory); overrides port / can.channel")
    open_timeout_s: float = Field(5.0, gt=0, le=120, description="how long open() waits for the ports file and the boards, s")
    config_retries: int = Field(5, ge=1, le=100, description="attempts for each acknowledged message (identify, configure, clear-fault)")
    config_reply_timeout_s: float = Field(0.05, gt=0, le=5, description="wait for an acknowledgement, s")
    low_latency: bool = Field(True, description="ask the serial driver for low-latency mode where the adapter supports it")
    replay_log: str = Field("", description="transport 'replay': a run log recorded with [logging] raw_traffic = true; the daemon runs on its recorded traffic")
    clear_faults_on_open: bool = Field(True, description="open() clears faults latched before this session (e.g. the watchdog trip after the last run)")
    can: CanBus = CanBus()
    emulator: EmulatorSection = EmulatorSection()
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
