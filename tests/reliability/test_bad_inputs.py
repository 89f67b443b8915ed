"""Bad user input through the real `platformd` CLI: exit 2, a message naming what was wrong, no traceback, nothing run."""
import json
import os
import shutil
from pathlib import Path

import pytest

from controller.cli import main

ROOT = Path(__file__).resolve().parents[2]
LOGS = ROOT / "tests" / "logs"
SIM = str(ROOT / "config" / "sim.toml")


def cli(argv, capsys) -> tuple[int, str, str]:
    """(exit code, stdout, stderr) of platformd argv in-process; argparse's own errors end in SystemExit."""
    try:
        code = main(argv)
    except SystemExit as done:
        code = done.code
    out, err = capsys.readouterr()
    assert "Traceback" not in err
    return code, out, err


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "1e12", "-1", "0", "1e5", "soon"])
def test_duration_must_be_positive_finite_and_at_most_a_day(value, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _, err = cli(["--config", SIM, f"--duration={value}"], capsys)
    assert code == 2 and "--duration" in err and ("86400" in err or "number of seconds" in err)
    assert not (tmp_path / "runs").exists(), "a rejected --duration must not start a run"


def test_duration_bound_is_in_the_help(capsys):
    code, out, _ = cli(["--help"], capsys)
    assert code == 0 and "86400" in " ".join(out.split())


@pytest.mark.parametrize("content, expected", [
    (bytes(range(256)) * 4, "binary"),
    ("name = 'caf\u00e9'\n".encode("latin-1"), "not UTF-8"),
    (b"", "empty"),
    (b"  \n\n", "empty"),
])
def test_config_that_is_not_toml_text(content, expected, tmp_path, capsys):
    config = tmp_path / "rig.toml"
    config.write_bytes(content)
    code, _, err = cli(["ik", "--config", str(config), "--pose", "0,0,0,0,0,0"], capsys)
    assert code == 2 and str(config) in err and expected in err


def test_config_that_is_a_directory(tmp_path, capsys):
    code, _, err = cli(["ik", "--config", str(tmp_path), "--pose", "0,0,0,0,0,0"], capsys)
    assert code == 2 and str(tmp_path) in err and "directory" in err


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads a file whatever its mode")
def test_config_that_is_unreadable(tmp_path, capsys):
    config = tmp_path / "rig.toml"
    shutil.copy(SIM, config)
    config.chmod(0)
    code, _, err = cli(["ik", "--config", str(config), "--pose", "0,0,0,0,0,0"], capsys)
    assert code == 2 and str(config) in err and "cannot read" in err


def test_garbage_config_on_the_main_job_starts_nothing(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    config = tmp_path / "rig.toml"
    config.write_bytes(os.urandom(64) + b"\xff\x00")
    code, _, err = cli(["--config", str(config), "--duration", "1"], capsys)
    assert code == 2 and str(config) in err and not (tmp_path / "runs").exists()


def test_fk_of_impossible_lengths_says_unreachable(capsys):
    code, out, _ = cli(["fk", "--config", SIM, "--lengths", "5,5,5,5,5,5"], capsys)
    doc = json.loads(out)
    assert code == 0 and {"pose", "iterations", "residual_m", "jacobian_condition"} <= set(doc)
    assert doc["reachable"] is False and len(doc["violations"]) == 6 and "leg 1" in doc["violations"][0]


def test_fk_of_reachable_lengths_says_reachable(capsys):
    code, out, _ = cli(["fk", "--config", SIM, "--lengths", "1.25,1.25,1.25,1.25,1.25,1.25"], capsys)
    doc = json.loads(out)
    assert code == 0 and doc["reachable"] is True and doc["violations"] == []


def test_negative_leading_values_are_values_not_options(capsys):
    code, out, err = cli(["ik", "--config", SIM, "--pose", "-0.05,0,0.01,0,0,0"], capsys)
    assert code == 0, err
    lengths = json.loads(out)["lengths_m"]
    pose = ",".join(["-0.05", "0", "0.01", "0", "0", "0"])
    code, out, err = cli(["fk", "--config", SIM, "--lengths", ",".join(map(repr, lengths)), "--guess", pose], capsys)
    assert code == 0, err
    assert abs(json.loads(out)["pose"][0] + 0.05) < 1e-8
    code, _, err = cli(["ik", "--config", SIM, "--pose", "-0.05,0,x,0,0,0"], capsys)
    assert code == 2 and "--pose" in err  # still a number list, still checked


def test_diagnose_on_the_committed_short_logs(tmp_path, capsys):
    """The project's own logs: the run log is short (2 s, its held-out part 0.6 s): diagnosed, saying what was skipped."""
    out = tmp_path / "diag"
    code, _, err = cli(["diagnose", "--ident", str(LOGS / "identify-tsp.arrows"), "--real", str(LOGS / "sim-demo.arrows"),
                        "--out", str(out)], capsys)
    assert code == 0, err[-2000:]
    assert "skipped: the backlash candidate's 0.8 s burn-in on the held-out data" in err
    assert "burn-in" in (out / "report.html").read_text()
    assert any("skipped:" in note for note in json.loads((out / "diagnosis_details.json").read_text())["notes"])


def test_diagnose_refuses_a_run_log_as_ident(tmp_path, capsys):
    out = tmp_path / "diag"
    code, _, err = cli(["diagnose", "--ident", str(LOGS / "sim-demo.arrows"), "--real", str(LOGS / "sim-demo.arrows"),
                        "--out", str(out)], capsys)
    assert code == 2 and "--ident" in err and "not an identification run" in err and "sim-demo.arrows" in err
    assert not out.exists()
