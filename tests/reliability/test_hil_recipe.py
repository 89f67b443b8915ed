"""The README's HIL recipe for CAN, run as written (sim-boards in the background, the host at once, no sleep), ends SAFE 3 times in a row."""
from __future__ import annotations

import json
import os
import select
import subprocess
import sys
import time
import warnings

import pytest
from pathlib import Path

from hal.backend import BoardStatus
from rig.config import load_config
from sim_backend.emulator import BoardEmulator
from sim_backend.emulator_plant import IntegratorPlant
from sim_backend.emulator_transport import pty_transport_for

sys.path.insert(0, str(Path(__file__).parent))
from hil_runs import CFG, HilRun, describe, machine_stall  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
STARTUP_S = 1.0  # a fault this early is the start-up race the self-check closes: never excused by a stall


def readme_recipe(config: str) -> list[str]:
    """The README's lines for `config`: from `platformd sim-boards --config CONFIG &` through its `kill %1`."""
    lines = [line.split("#")[0].strip() for line in (ROOT / "README.md").read_text(encoding="utf-8").splitlines()]
    start = lines.index(f"platformd sim-boards --config {config} &")
    end = lines.index("kill %1", start)
    return lines[start : end + 1]


def run_recipe(workdir: Path, recipe: list[str]) -> HilRun:
    """The recipe's lines in a bash of their own in workdir (config/ linked there), sim-boards' stderr kept."""
    workdir.mkdir(parents=True)
    (workdir / "config").symlink_to(ROOT / "config")
    boards_line, *rest = recipe
    script = "\n".join([f"{boards_line[:-1].strip()} 2> boards.err &", *rest, "wait"])
    env = dict(os.environ, PATH=f"{ROOT / '.venv' / 'bin'}{os.pathsep}{os.environ['PATH']}")
    done = subprocess.run(["bash", "-c", script], cwd=workdir, env=env, capture_output=True, text=True, timeout=90)
    summary_path = workdir / "s-can.json"
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    boards_err = (workdir / "boards.err").read_text() if (workdir / "boards.err").exists() else ""
    return HilRun(0 if summary.get("final_state") == "SAFE" else 1, summary, done.stderr, boards_err, workdir)


def early_fault(run: HilRun) -> bool:
    rate = CFG["can"].controller.rate_hz
    return any(f["tick"] < STARTUP_S * rate for f in run.summary.get("faults", []))


def test_recipe_lines_are_the_ones_the_readme_shows():
    assert readme_recipe("config/hil-can.toml") == [
        "platformd sim-boards --config config/hil-can.toml &",
        "platformd --config config/hil-can.toml --duration 10 --summary-json s-can.json",
        "kill %1",
    ]


def test_can_recipe_as_written_ends_safe_three_times_in_a_row(tmp_path):
    recipe = readme_recipe("config/hil-can.toml")
    for attempt in range(1, 4):
        run = run_recipe(tmp_path / f"run{attempt}", recipe)
        assert "self-check passed" in run.boards_err, describe(run)
        if run.summary.get("final_state") != "SAFE" and not early_fault(run) and (stall := machine_stall(run, "can")):
            warnings.warn(f"HIL recipe run {attempt}: {stall}; run repeated")  # two busy cores, not the start-up
            run = run_recipe(tmp_path / f"run{attempt}-again", recipe)
        assert run.summary.get("final_state") == "SAFE" and run.summary["faults"] == [], describe(run)


class SlowPlant(IntegratorPlant):
    """Every plant advance takes 3 ms: more than half the 4 ms reply timeout with the tick's other work."""

    def advance(self, seconds: float) -> None:
        time.sleep(0.003)
        super().advance(seconds)


def emulator(plant_class):
    cfg = load_config(ROOT / "config" / "hil-serial.toml")
    transport = pty_transport_for(cfg)
    return BoardEmulator(cfg, plant_class(cfg), transport), transport


def test_self_check_passes_unnoticed_by_the_host_side_state():
    emu, transport = emulator(IntegratorPlant)
    try:
        check = emu.self_check(100.0, 0.002, 20, 5.0)
        assert check.ready and check.streak == 20 and check.worst_s <= 0.002 and check.probes >= 20
        assert emu.commands_received == 0 and emu.faults.t_start is None  # the fault injector's clock has not started
        for fw in emu.boards.values():  # power-on state again: BOARD_RESET latched, watchdog off, outputs off
            assert fw.status == BoardStatus.FAULT_LATCHED and not fw.armed and fw.dio_out == 0
        host_ends = [pty.slave for pty in transport.ptys.values()]
        assert select.select(host_ends, [], [], 0.05)[0] == [], "the probes put nothing on the wire"
    finally:
        transport.close()


def test_self_check_fails_when_the_boards_cannot_answer_in_time():
    emu, transport = emulator(SlowPlant)
    try:
        check = emu.self_check(100.0, 0.002, 20, 0.5)
        assert not check.ready and check.streak < 20
    finally:
        transport.close()


def test_a_self_check_refusal_of_sim_boards_counts_as_a_machine_stall(tmp_path):
    """sim-boards' own refusal (the machine too busy for the loop rate, no ports announced) is the machine's stall,
    read from the message the command really prints; the host's error alone is not."""
    from types import SimpleNamespace

    from controller.commands.sim_boards import _check_ready
    from rig.errors import RuntimeFault
    from sim_backend.emulator import SelfCheck

    busy = SimpleNamespace(cfg=CFG["serial"], self_check=lambda *_: SelfCheck(False, 3, 900, 0.0, 10.0))
    with pytest.raises(RuntimeFault) as refusal:
        _check_ready(busy)
    boards_err = f"platformd: fault: {refusal.value}\n"
    host_err = "platformd: error: boards.ports_file = 'hil-serial.ports.json': does not exist after 30 s\n"
    refused = HilRun(2, {}, host_err, boards_err, tmp_path)
    assert machine_stall(refused, "serial").startswith("sim-boards refused to start (sim-boards: not ready after")
    assert machine_stall(HilRun(2, {}, host_err, "", tmp_path), "serial") == ""
