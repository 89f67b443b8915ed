"""`platformd sim-boards`: bad input is exit 2 with the key path; a short run writes and removes its ports file."""
import json
import threading
import time
from pathlib import Path

from controller.cli import main

ROOT = Path(__file__).resolve().parents[2]
HIL_SERIAL = str(ROOT / "config" / "hil-serial.toml")


def test_bad_override_names_the_key(capsys):
    assert main(["sim-boards", "--config", HIL_SERIAL, "--set", "boards.emulator.faults.drop_rat=0.1"]) == 2
    assert "boards.emulator.faults.drop_rat: unknown key; did you mean 'drop_rate'?" in capsys.readouterr().err


def test_override_without_value_is_refused(capsys):
    assert main(["sim-boards", "--config", HIL_SERIAL, "--set", "drop_rate"]) == 2
    assert "expected KEY=VALUE" in capsys.readouterr().err


def test_sim_transport_is_refused(capsys):
    assert main(["sim-boards", "--config", str(ROOT / "config" / "sim.toml")]) == 2
    assert "sim-boards emulates 'serial' or 'can' boards" in capsys.readouterr().err


def test_short_run_announces_ports_and_cleans_up(tmp_path, capsys):
    ports = tmp_path / "ports.json"
    seen = {}

    def watch():
        deadline = time.monotonic() + 30
        while not ports.exists() and time.monotonic() < deadline:
            time.sleep(0.01)
        if ports.exists():
            seen.update(json.loads(ports.read_text()))

    watcher = threading.Thread(target=watch)
    watcher.start()
    rc = main(["sim-boards", "--config", HIL_SERIAL, "--plant", "integrator", "--no-realtime", "--duration", "1.0", "--ports-file", str(ports)])
    watcher.join()
    out = capsys.readouterr().out
    assert rc == 0
    assert seen["transport"] == "serial" and set(seen["ports"]) == {"1", "2", "3"}
    assert all(f"board {b} on {seen['ports'][b]}" in out for b in ("1", "2", "3"))
    assert not ports.exists()
