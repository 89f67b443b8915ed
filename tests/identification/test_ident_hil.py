"""Identify mode over HIL serial: `platformd sim-boards` in its own process, identify in real time through the serial HAL."""
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def platformd(*args, cwd):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen([sys.executable, "-m", "controller.cli", *args], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_identify_over_hil_serial(tmp_path):
    config = tmp_path / "hil-ident.toml"
    shipped = (ROOT / "config" / "hil-serial.toml").read_text()
    assert "watchdog_timeout_s = 0.03" in shipped
    # this shared test machine may stall either process for tens of ms: tolerate it (the point here is the data path)
    tolerant = shipped.replace("watchdog_timeout_s = 0.03", "watchdog_timeout_s = 0.25\ncomms_miss_limit = 25")
    config.write_text(tolerant + "\n[identification]\nlength_samples = 512\nperiods = 2\nlead_in_s = 0.5\n")
    boards = platformd("sim-boards", "--config", str(config), "--duration", "90", cwd=tmp_path)
    try:
        deadline = time.monotonic() + 60
        while not (tmp_path / "hil-serial.ports.json").exists():
            assert boards.poll() is None, boards.communicate()[1]
            assert time.monotonic() < deadline, "sim-boards did not write its ports file"
            time.sleep(0.05)
        host = platformd("identify", "--config", str(config), "--out", "ident", cwd=tmp_path)
        out, err = host.communicate(timeout=180)
        assert host.returncode == 0, err[-3000:]
        assert "real time" in err and "wrote" in err
        doc = json.loads((tmp_path / "ident" / "identification.json").read_text())
        assert [c["cylinder"] for c in doc["cylinders"]] == [1, 2, 3, 4, 5, 6]
        for entry in doc["cylinders"]:  # the emulated boards run the full platform sim: near Table 3
            assert entry["fit_rms_m"] < 5e-4
            assert 13 < entry["expansion"]["wn"] < 19 and 11 < entry["retraction"]["wn"] < 17
            assert entry["expansion"]["wn"] > entry["retraction"]["wn"]
        assert (tmp_path / "ident" / "report.html").exists()
    finally:
        boards.terminate()
        boards.communicate(timeout=10)
