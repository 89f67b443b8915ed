"""Outputs never lose data: no verb writes over an input, over an earlier output without --force, or half a file."""
import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from controller.cli import main

ROOT = Path(__file__).resolve().parents[2]
LOGS = ROOT / "tests" / "logs"
SIM = ROOT / "config" / "sim.toml"
SHORT_IDENTIFY = ('name = "sim"\n[boards]\ntransport = "sim"\n[identification]\nlength_samples = 512\nperiods = 2\n'
                  "lead_in_s = 0.5\n[logging]\nlevel = \"warning\"\n")


def cli(argv, capsys) -> tuple[int, str, str]:
    try:
        code = main([str(a) for a in argv])
    except SystemExit as done:
        code = done.code
    out, err = capsys.readouterr()
    assert "Traceback" not in err
    return code, out, err


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def no_temporaries(directory: Path) -> list[str]:
    return [p.name for p in directory.iterdir() if ".partial" in p.name or p.name.startswith(".platformd-probe")]


@pytest.fixture
def run_log(tmp_path) -> Path:
    path = tmp_path / "run.arrows"
    path.write_bytes((LOGS / "sim-demo.arrows").read_bytes())
    return path


@pytest.mark.parametrize("target", ["log", "directory-of-log"])
def test_export_never_writes_over_its_input(run_log, target, capsys):
    before = digest(run_log)
    source = run_log if target == "log" else run_log.parent
    for option in ("--csv", "--parquet"):
        for force in ([], ["--force"]):
            code, _, err = cli(["export", source, option, run_log, *force], capsys)
            assert code == 2 and "is also an input" in err and str(run_log) in err
    assert digest(run_log) == before


def test_export_refuses_an_existing_output_unless_force(run_log, tmp_path, capsys):
    out = tmp_path / "out.csv"
    out.write_text("keep me\n")
    code, _, err = cli(["export", run_log, "--csv", out], capsys)
    assert code == 2 and "exists" in err and "--force" in err and out.read_text() == "keep me\n"
    code, _, err = cli(["export", run_log, "--csv", out, "--force"], capsys)
    assert code == 0 and out.read_text().startswith("# format: platform-log-csv/1")
    assert no_temporaries(tmp_path) == []


def test_export_failing_midway_leaves_no_half_file(run_log, tmp_path, capsys, monkeypatch):
    import runlog.csvlog
    from runlog.reader import LogError

    def fail_after_a_line(log, path):  # as write_csv reports a full disk, after the first lines went out
        Path(path).write_text("# format: platform-log-csv/1\n")
        raise LogError(path, "cannot write it (No space left on device)")

    monkeypatch.setattr(runlog.csvlog, "write_csv", fail_after_a_line)
    out = tmp_path / "out.csv"
    code, _, err = cli(["export", run_log, "--csv", out], capsys)
    assert code == 2 and "No space left" in err and not out.exists() and no_temporaries(tmp_path) == []


@pytest.mark.parametrize("make_bad, message", [
    (lambda d: d / "missing-dir" / "s.json", "does not exist"),
    (lambda d: d, "is a directory"),
    (lambda d: Path("/proc/summary.json"), "cannot write"),
])
def test_summary_json_is_checked_before_the_run(make_bad, message, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, out, err = cli(["--config", SIM, "--duration", "1", "--summary-json", make_bad(tmp_path)], capsys)
    assert code == 2 and "--summary-json" in err and message in err
    assert "log:" not in out and not (tmp_path / "runs").exists(), "the run must not start"


def test_summary_json_over_the_config_or_an_old_summary(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    config = tmp_path / "rig.toml"
    config.write_text(SIM.read_text())
    code, _, err = cli(["--config", config, "--duration", "1", "--summary-json", config], capsys)
    assert code == 2 and "is also an input" in err and config.read_text() == SIM.read_text()
    old = tmp_path / "s.json"
    old.write_text("{}\n")
    code, _, err = cli(["--config", config, "--duration", "1", "--summary-json", old], capsys)
    assert code == 2 and "--force" in err and old.read_text() == "{}\n"


def test_summary_json_written_whole_after_the_run(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _, err = cli(["--config", SIM, "--duration", "0.5", "--summary-json", "s.json"], capsys)
    assert code == 0, err
    assert json.loads((tmp_path / "s.json").read_text())["ticks"] > 0 and no_temporaries(tmp_path) == []


@pytest.mark.parametrize("name, message", [("fig.xyz", "unknown file type"), ("fig", "unknown file type")])
def test_plot_suffix_is_checked_before_drawing(run_log, tmp_path, name, message, capsys):
    code, _, err = cli(["plot", run_log, "--out", tmp_path / name], capsys)
    assert code == 2 and message in err and ".png" in err and not (tmp_path / name).exists()


def test_plot_over_its_log_or_an_old_figure(run_log, tmp_path, capsys):
    before = digest(run_log)
    code, _, err = cli(["plot", run_log, "--out", run_log.with_suffix(".svg")], capsys)
    assert code == 0, err
    code, _, err = cli(["plot", run_log, "--out", run_log.with_suffix(".svg")], capsys)
    assert code == 2 and "--force" in err
    code, _, err = cli(["plot", run_log, "--out", run_log.with_suffix(".svg"), "--force"], capsys)
    assert code == 0 and digest(run_log) == before and no_temporaries(tmp_path) == []


def test_diagnose_out_is_checked_before_the_diagnosis(tmp_path, capsys):
    ident, real = LOGS / "identify-tsp.arrows", LOGS / "sim-demo.arrows"
    code, _, err = cli(["diagnose", "--ident", ident, "--real", real, "--out", "/proc/diagnosis"], capsys)
    assert code == 2 and "--out" in err and "cannot write" in err and "fitting" not in err
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "diagnosis.json").write_text("{}\n")
    code, _, err = cli(["diagnose", "--ident", ident, "--real", real, "--out", tmp_path / "old"], capsys)
    assert code == 2 and "not empty" in err and "--force" in err and "fitting" not in err
    assert (tmp_path / "old" / "diagnosis.json").read_text() == "{}\n"


def test_identify_from_log_refuses_a_non_empty_out_and_replaces_a_whole_set_with_force(tmp_path, capsys):
    # one cylinder: the output set is written the same way for one as for six, in a sixth of the fitting
    out = tmp_path / "ident"
    source = LOGS / "identify-tsp.arrows"
    code, _, err = cli(["identify", "--from-log", source, "--cylinders", "1", "--out", out], capsys)
    assert code == 0, err
    first = digest(out / "identification.json")
    code, _, err = cli(["identify", "--from-log", source, "--cylinders", "1", "--out", out, "--method", "paper"], capsys)
    assert code == 2 and "not empty" in err and "--force" in err and digest(out / "identification.json") == first
    code, _, err = cli(["identify", "--from-log", source, "--cylinders", "1", "--out", out, "--method", "paper", "--force"], capsys)
    assert code == 0, err
    assert json.loads((out / "identification.json").read_text())["method"] == "paper"
    assert "Method reported: <b>paper</b>" in (out / "report.html").read_text()
    assert no_temporaries(tmp_path) == []


def test_identify_failing_in_the_report_keeps_the_old_set_whole(tmp_path, capsys, monkeypatch):
    out = tmp_path / "ident"
    source = LOGS / "identify-tsp.arrows"
    assert cli(["identify", "--from-log", source, "--cylinders", "1", "--out", out], capsys)[0] == 0
    before = {p.name: digest(p) for p in out.iterdir()}
    import identification.report

    def broken_report(directory, *args, **kwargs):
        (Path(directory) / "report.html").write_text("<html>half")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(identification.report, "write_report", broken_report)
    with pytest.raises(OSError):
        main(["identify", "--from-log", str(source), "--cylinders", "1", "--out", str(out), "--method", "paper", "--force"])
    assert {p.name: digest(p) for p in out.iterdir()} == before and no_temporaries(tmp_path) == []


def interrupt_at_exchange(monkeypatch, number: int) -> None:
    """Deliver SIGINT to this process at the backend's `number`-th exchange (a user pressing Ctrl-C then)."""
    import controller.job

    real_make = controller.job.make_backend

    def make(cfg, **kwargs):
        backend = real_make(cfg, **kwargs)
        real_exchange, count = backend.exchange, [0]

        def exchange(command):
            count[0] += 1
            if count[0] == number:
                os.kill(os.getpid(), signal.SIGINT)
            return real_exchange(command)

        backend.exchange = exchange
        return backend

    monkeypatch.setattr(controller.job, "make_backend", make)


def identify_ticks(config: Path) -> int:
    from identification.rig_signal import build_reference
    from rig.config import load_config

    return len(build_reference(load_config(config), (1, 2, 3, 4, 5, 6)).stroke_m)


@pytest.mark.parametrize("moment", ["early", "late"])
def test_interrupted_identify_exits_130_and_writes_no_result(moment, tmp_path, capsys, monkeypatch):
    config = tmp_path / "short.toml"
    config.write_text(SHORT_IDENTIFY + f'dir = "{tmp_path}/runs"\n')
    tick = 3 if moment == "early" else int(0.9 * identify_ticks(config))
    interrupt_at_exchange(monkeypatch, tick)
    out = tmp_path / "ident"
    code, _, err = cli(["identify", "--config", config, "--out", out], capsys)
    assert code == 130 and "interrupted" in err
    assert not (out / "identification.json").exists() and not (out / "report.html").exists()
    assert no_temporaries(tmp_path) == []


def test_sigint_to_an_identify_process(tmp_path):
    """A real Ctrl-C (SIGINT to the process) while the test signal plays: exit 130, said so, no result."""
    config = tmp_path / "short.toml"
    config.write_text(SHORT_IDENTIFY.replace("periods = 2", "periods = 8") + f'dir = "{tmp_path}/runs"\n')
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-m", "controller.cli", "identify", "--config", str(config), "--out", "ident"],
                            cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        seen = []
        while not any("backend.open" in line for line in seen):  # the boards are open: the loop starts now
            seen.append(proc.stdout.readline())
            assert seen[-1], "".join(seen)
        time.sleep(0.3)
        assert proc.poll() is None, "the run ended before it could be interrupted"
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:
        proc.kill() if proc.poll() is None else None
    assert proc.returncode == 130, err[-2000:]
    assert "signal.stop_requested" in out + err, "the signal must reach the running loop (a smooth stop)"
    assert "interrupted" in err and "Traceback" not in err
    assert not (tmp_path / "ident" / "identification.json").exists()
    assert no_temporaries(tmp_path) == []


def test_force_never_replaces_an_input_kept_in_out(tmp_path, capsys):
    out = tmp_path / "ident"
    out.mkdir()
    (out / "identification.json").write_text("{}\n")
    code, _, err = cli(["diagnose", "--ident", LOGS / "identify-tsp.arrows", "--real", LOGS / "sim-demo.arrows",
                        "--model", out / "identification.json", "--out", out, "--force"], capsys)
    assert code == 2 and "holds the input" in err and (out / "identification.json").read_text() == "{}\n"
