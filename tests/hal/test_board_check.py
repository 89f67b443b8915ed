"""`platformd board-check`: all clauses pass on the emulated boards, each injected firmware defect fails its clause."""
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from controller.cli import main
from hal.backend import DioIn
from hal.conformance import FAIL, NOT_CHECKED, PASS, CanLink, CheckOptions, SerialLink, check_board
from hal.protocol import MsgType

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = {"serial": ROOT / "config" / "hil-serial.toml", "can": ROOT / "config" / "hil-can.toml"}


def options(cfg, **overrides) -> CheckOptions:
    base = dict(watchdog_ms=round(cfg.safety.watchdog_timeout_s * 1000), reply_timeout_s=cfg.boards.reply_timeout_s,
                command_ticks=30, slack_s=0.01)
    return CheckOptions(**(base | overrides))


def results(clauses) -> dict[int, str]:
    return {c.number: c.result for c in clauses}


def failing(clauses) -> set[int]:
    return {c.number for c in clauses if c.result == FAIL}


def recorded_commands(emulator, board_id):
    """Wrap one emulated board's handler to record every COMMAND it receives."""
    fw = emulator.boards[board_id]
    seen = []
    handle = fw.handle

    def recording(msg, now):
        if msg.type == MsgType.COMMAND:
            seen.append(dict(msg.values))
        return handle(msg, now)

    fw.handle = recording
    return seen


def serial_check(pty_boards, emulator_extra=None, **opts):
    cfg, emulator = pty_boards(emulator_extra=emulator_extra)
    commands = recorded_commands(emulator, 2)
    link = SerialLink(cfg.boards.board[1].port, 2, cfg.boards.baud)
    try:
        clauses = check_board(link, 2, options(cfg, **opts))
    finally:
        link.close()
    return clauses, commands, emulator


# --- in process: defects of the emulated firmware, one clause each ------------------------------------
DEFECTS = [
    ({"faults": {"seq_echo_7bit": True}}, 9),
    ({"faults": {"no_watchdog": True}}, 5),
    ({"faults": {"latch_self_clears": True}}, 5),
    ({"faults": {"accept_bad_crc": True}}, 8),
    ({"reply_delay_s": 0.004}, 10),
]


@pytest.mark.parametrize("emulator_section, clause", DEFECTS, ids=[f"{c}-{next(iter(e['faults'] if 'faults' in e else e))}" for e, c in DEFECTS])
def test_each_firmware_defect_fails_its_clause_and_only_it(pty_boards, emulator_section, clause):
    clauses, commands, emulator = serial_check(pty_boards, {"boards": {"emulator": emulator_section}})
    assert failing(clauses) == {clause}, [c.as_dict() for c in clauses if c.result == FAIL]
    assert all(c["dio_out"] == 0 and c["dac0"] == c["dac1"] == 2048 for c in commands)


def test_correct_firmware_passes_every_checkable_clause_and_leaves_the_valves_at_zero(pty_boards):
    clauses, commands, emulator = serial_check(pty_boards)
    table = results(clauses)
    assert failing(clauses) == set(), [c.as_dict() for c in clauses if c.result == FAIL]
    assert table[1] == NOT_CHECKED and table[6] == NOT_CHECKED  # power cycle and e-stop need a person
    assert all(table[n] == PASS for n in (2, 3, 4, 5, 7, 8, 9, 10, 11, 12))
    assert commands and all(c["dio_out"] == 0 and c["dac0"] == c["dac1"] == 2048 for c in commands)
    assert np.all(emulator.rig.dac_counts == 2048)
    watchdog = next(c for c in clauses if c.number == 5)
    assert watchdog.figures and watchdog.figures[0].startswith("trip ")


def test_estop_pressed_and_released_on_request_passes_clause_6(pty_boards):
    cfg, emulator = pty_boards()
    prompts = []

    def operator(text):
        prompts.append(text)
        if text.startswith("press"):
            emulator.rig.extra_dio_in |= DioIn.ESTOP
        else:
            emulator.rig.extra_dio_in &= ~DioIn.ESTOP

    link = SerialLink(cfg.boards.board[0].port, 1, cfg.boards.baud)
    try:
        clauses = check_board(link, 1, options(cfg, estop_wait_s=1.0), prompt=operator)
    finally:
        link.close()
    estop = next(c for c in clauses if c.number == 6)
    assert estop.result == PASS, estop.as_dict()
    assert "cleared after release" in estop.figures and len(prompts) == 2
    assert failing(clauses) == set()


def test_a_board_that_never_answers_fails_identify_and_checks_nothing_else(tmp_path):
    master, slave = os.openpty()
    try:
        link = SerialLink(os.ttyname(slave), 1, 115200)
        clauses = check_board(link, 1, CheckOptions(identify_attempts=2, ack_timeout_s=0.02))
        link.close()
    finally:
        os.close(master)
        os.close(slave)
    assert failing(clauses) == {2}
    assert all(c.result == NOT_CHECKED for c in clauses if c.number != 2)


def test_virtual_can_board_passes(can_boards):
    cfg, emulator = can_boards()
    link = CanLink("virtual", cfg.boards.can.channel, cfg.boards.can.bitrate, {}, 3)
    try:
        clauses = check_board(link, 3, options(cfg))
    finally:
        link.close()
    assert failing(clauses) == set(), [c.as_dict() for c in clauses if c.result == FAIL]
    assert results(clauses)[8] == PASS


# --- the command against `platformd sim-boards` -----------------------------------------------------
def start_sim_boards(config: Path, tmp_path: Path):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-m", "controller.cli", "sim-boards", "--config", str(config), "--plant", "integrator",
                             "--no-realtime", "--duration", "60"], cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    ports = tmp_path / json_key(config)
    deadline = time.monotonic() + 60
    while not ports.exists():
        assert proc.poll() is None, proc.communicate()[1]
        assert time.monotonic() < deadline, "sim-boards did not write its ports file"
        time.sleep(0.05)
    return proc


def json_key(config: Path) -> str:
    from rig.config import load_config

    return load_config(config).boards.ports_file


@pytest.mark.parametrize("transport", ["serial", "can"])
def test_board_check_command_passes_on_sim_boards_and_writes_json(transport, tmp_path, monkeypatch, capsys):
    # the shipped HIL config with the widest reply deadline: the emulator is not real-time on a shared test machine
    config = tmp_path / "rig.toml"
    config.write_text(CONFIGS[transport].read_text().replace("reply_timeout_s = 0.004", "reply_timeout_s = 0.009"))
    proc = start_sim_boards(config, tmp_path)
    monkeypatch.chdir(tmp_path)
    try:
        rc = main(["board-check", "--config", str(config), "--board", "2", "--ticks", "30", "--json", "table.json"])
    finally:
        proc.terminate()
        proc.communicate(timeout=30)
    out = capsys.readouterr().out
    assert rc == 0, out
    table = json.loads((tmp_path / "table.json").read_text())
    assert table["board"] == 2 and [c["clause"] for c in table["clauses"]] == list(range(1, 13))
    assert {c["result"] for c in table["clauses"]} == {PASS, NOT_CHECKED}
    assert "5.6    e-stop latch              not checked" in out and "needs the e-stop pressed" in out
    assert "rtt p50" in out and "trip " in out


def test_bad_usage_is_exit_2_naming_what(tmp_path, capsys):
    assert main(["board-check", "--config", str(CONFIGS["serial"]), "--board", "7"]) == 2
    assert "--board 7:" in capsys.readouterr().err
    assert main(["board-check", "--config", str(ROOT / "config" / "sim.toml")]) == 2
    assert "board-check speaks to 'serial' or 'can' boards" in capsys.readouterr().err
    assert main(["board-check", "--config", str(CONFIGS["serial"]), "--json", str(tmp_path / "missing" / "t.json")]) == 2
    assert "--json" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["board-check", "--config", str(CONFIGS["serial"]), "--ticks", "nan"])
    assert exc.value.code == 2
