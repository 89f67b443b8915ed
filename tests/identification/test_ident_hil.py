"""Identify mode over HIL serial: `platformd sim-boards` in its own process, identify in real time through the serial HAL."""
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "reliability"))
from hil_runs import HilRun, platformd, retry_once_on_stall  # noqa: E402

from rig.config import load_config  # noqa: E402


def tolerant_config(workdir: Path) -> Path:
    config = workdir / "hil-ident.toml"
    shipped = (ROOT / "config" / "hil-serial.toml").read_text()
    assert "watchdog_timeout_s = 0.03" in shipped
    # this shared test machine may stall either process for tens of ms: tolerate it (the point here is the data path)
    tolerant = shipped.replace("watchdog_timeout_s = 0.03", "watchdog_timeout_s = 0.25\ncomms_miss_limit = 25")
    config.write_text(tolerant + "\n[identification]\nlength_samples = 512\nperiods = 2\nlead_in_s = 0.5\n")
    return config


def identify_over_hil(workdir: Path) -> HilRun:
    """sim-boards, then `platformd identify --out ident`, both in workdir (its own config and ports file)."""
    workdir.mkdir(parents=True)
    config = tolerant_config(workdir)
    boards = platformd(["sim-boards", "--config", str(config), "--duration", "90"], workdir)
    try:
        deadline = time.monotonic() + 60
        while not (workdir / "hil-serial.ports.json").exists():
            assert boards.poll() is None, boards.communicate()[1]
            assert time.monotonic() < deadline, "sim-boards did not write its ports file"
            time.sleep(0.05)
        host = platformd(["identify", "--config", str(config), "--out", "ident"], workdir)
        _out, err = host.communicate(timeout=180)
    finally:
        boards.terminate()
        boards_err = boards.communicate(timeout=10)[1]
    logs = sorted((workdir / "ident" / "log").glob("*.arrows"))
    return HilRun(host.returncode, {"log_path": str(logs[-1])} if logs else {}, err, boards_err, workdir)


def test_identify_over_hil_serial(tmp_path):
    # a host stall beyond the board watchdog (logged in the run) or a starved sim-boards: repeated once, with a warning
    cfg = load_config(tolerant_config(tmp_path))
    run = retry_once_on_stall(identify_over_hil, lambda r: r.exit_code == 0, "serial", tmp_path, cfg)
    assert run.exit_code == 0, run.host_err[-3000:] + "\n--- sim-boards:\n" + run.boards_err[-1500:]
    err = run.host_err
    assert "real time" in err and "wrote" in err
    doc = json.loads((run.workdir / "ident" / "identification.json").read_text())
    assert [c["cylinder"] for c in doc["cylinders"]] == [1, 2, 3, 4, 5, 6]
    for entry in doc["cylinders"]:  # the emulated boards run the full platform sim: near Table 3
        assert entry["fit_rms_m"] < 5e-4
        assert 13 < entry["expansion"]["wn"] < 19 and 11 < entry["retraction"]["wn"] < 17
        assert entry["expansion"]["wn"] > entry["retraction"]["wn"]
    assert (run.workdir / "ident" / "report.html").exists()
