"""Transport faults over HIL CAN: slcan sim-boards + host CLI (noise, reset, unplugged node), virtual bus (error frames, bus-off)."""
import itertools
import json
import sys
import warnings
from pathlib import Path

import can
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from fault_checks import (  # noqa: E402
    assert_envelope,
    assert_valves_zero_from,
    first_link_loss_tick,
    first_tick_where,
    link_totals,
    with_settings,
)
from hil_runs import CFG, CONFIGS, HilRun, check_fault_run, check_noise_run, hil_run_with_retry, log_of  # noqa: E402

from controller.cli import main  # noqa: E402
from hal.backend import BoardStatus, LinkError  # noqa: E402
from rig.config import load_config  # noqa: E402
from sim_backend.emulator import BoardEmulator, EmulatorThread, make_plant  # noqa: E402
from sim_backend.emulator_transport import CanBusTransport  # noqa: E402

_channels = itertools.count()


def test_can_noise_is_ridden_through_and_counted(tmp_path):
    run = hil_run_with_retry("can", tmp_path, {"corrupt_rate": 0.01, "drop_rate": 0.005, "delay_rate": 0.01, "seed": 5},
                             expect_faults=[])
    check_noise_run(run, "can")
    if run.exit_code == 0:
        assert link_totals(run.summary, "crc_errors") > 0  # damaged (short) frames, counted as decode errors
        assert link_totals(run.summary, "late_replies") > 0


def test_can_board_reset_mid_run_latches_board_fault(tmp_path):
    run = hil_run_with_retry("can", tmp_path, {"reset_board": 1, "reset_at_s": 1.0}, expect_faults=["BOARD_FAULT"])
    log = log_of(run)
    status = log.column("status_1").astype(int)
    onset = first_tick_where(log, (log.column("link_1") == LinkError.FAULT) | ((status & BoardStatus.FAULT_LATCHED) != 0))
    check_fault_run(run, "BOARD_FAULT", onset, 0)
    # the board's own report of why it latched (once the host has stopped, its watchdog may report after it)
    assert run.summary["link"]["board1"]["first_fault"]["cause"] == "board_reset"
    assert_valves_zero_from(log, run.summary["faults"][0]["tick"])
    assert_envelope(log, CFG["can"])


def test_can_node_unplugged_latches_comms_within_the_miss_limit(tmp_path):
    run = hil_run_with_retry("can", tmp_path, {"disconnect_board": 2, "disconnect_at_s": 1.0}, expect_faults=["COMMS"])
    log = log_of(run)
    onset = first_link_loss_tick(log, 2)
    check_fault_run(run, "COMMS", onset, 2)
    assert "board 2" in run.summary["faults"][0]["cause"]
    assert_valves_zero_from(log, run.summary["faults"][0]["tick"])
    assert_envelope(log, CFG["can"])


# --- a python-can virtual bus in this process: error frames and bus-off (an slcan adapter reports neither) ---------

@pytest.fixture
def virtual_can(tmp_path):
    """start(faults) -> config path: emulated boards (physical plant) on a private virtual bus, host config beside it."""
    threads = []
    before = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)  # emulator thread and host loop share the GIL: hand it over often

    def start(faults: dict) -> Path:
        channel = f"rel-can-{next(_channels)}"
        settings = {
            "boards": {"ports_file": "", "reply_timeout_s": 0.006},  # the emulator shares this process (and its GIL)
            "boards.can": {"interface": "virtual", "channel": channel},
            "controller": {"realtime": False},  # no SCHED_FIFO / mlockall for the pytest process
            # a lab's boards do not share the host's process; these do, so their watchdog gets a stall's margin
            "safety": {"watchdog_timeout_s": 0.1},
            "logging": {"dir": str(tmp_path)},
        }
        text = with_settings(CONFIGS["can"].read_text(), settings)
        host_cfg = tmp_path / "host.toml"
        host_cfg.write_text(text)
        emu_cfg = tmp_path / "boards.toml"
        emu_cfg.write_text(with_settings(text, {"boards.emulator.faults": faults}))
        cfg = load_config(emu_cfg)
        emulator = BoardEmulator(cfg, make_plant(cfg), CanBusTransport(can.Bus(interface="virtual", channel=channel), [1, 2, 3]))
        emulator.warm_up()
        thread = EmulatorThread(emulator)
        thread.thread.start()
        threads.append(thread)
        return host_cfg

    yield start
    for thread in threads:
        thread.stop()
    sys.setswitchinterval(before)


def run_cli(config: Path, tmp_path: Path, capsys, duration_s: float = 3.0) -> HilRun:
    summary = tmp_path / "s.json"
    code = main(["--config", str(config), "--duration", str(duration_s), "--summary-json", str(summary)])
    err = capsys.readouterr().err
    return HilRun(code, json.loads(summary.read_text()) if summary.exists() else {}, err, "", tmp_path)


def test_can_error_frames_are_ridden_through_and_counted(virtual_can, tmp_path, capsys):
    run = run_cli(virtual_can({"corrupt_rate": 0.01, "seed": 7}), tmp_path, capsys)
    check_noise_run(run, "can")
    if run.exit_code == 0:
        frames = run.summary["link"]["board1"]["bus_error_frames"]  # one bus: every board entry shows the bus total
        assert frames > 0 and link_totals(run.summary, "misses") >= frames


def test_can_bus_off_latches_comms_within_the_miss_limit(virtual_can, tmp_path, capsys):
    run = run_cli(virtual_can({"bus_off_at_s": 1.0, "bus_off_s": 0.5}), tmp_path, capsys)
    log = log_of(run)
    onset = min(first_link_loss_tick(log, b) for b in (1, 2, 3))
    if run.fault_names == ["COMMS"] and "DISCONNECTED" not in run.summary["faults"][0]["cause"]:
        warnings.warn(f"COMMS fault before the bus-off: {run.summary['faults']}")
    check_fault_run(run, "COMMS", onset, 2)
    assert "DISCONNECTED" in run.summary["faults"][0]["cause"], run.summary["faults"]
    assert run.summary["link"]["board1"]["bus_off_events"] == 1
    assert np.all(log.column("link_1")[-1:] == LinkError.DISCONNECTED)
    assert_valves_zero_from(log, run.summary["faults"][0]["tick"])
    assert_envelope(log, CFG["can"])
