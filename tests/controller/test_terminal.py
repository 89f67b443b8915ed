"""A terminal that stays readable: log events never land on the status line, short loop.stats, --log-format json, the compile notice."""
import io
import json
import os
import pty
import re
import select
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
import structlog

from controller import cli
from controller.commands.common import LOG_FORMATS
from controller.job import LOG_FORMATS as JOB_LOG_FORMATS, configure_logging
from controller.loop import CLEAR_LINE, LoopStats, StatusLine
from controller.tick import ControlCore
from controller.trajectory import configured_reference
from rig.config import parse_config
from sim_backend import plant as plant_module

ROOT = Path(__file__).resolve().parents[2]
LINK = {f"board {b}": {"frames_sent": 1234, "frames_received": 1230, "crc_errors": 1, "misses": b, "late_replies": 0,
                       "rtt_us": {"p50": 812.0, "p99": 1530.0}} for b in (1, 2, 3)}
FIELDS = {"tick": 1234, "ticks": 1235, "overruns": 0, "state": "RUNNING",
          **{k: {"p50": 95.1, "p99": 217.3, "max": 1801.2} for k in ("wake_lateness_us", "compute_us", "exchange_us", "control_us")},
          "link": LINK}


class FakeTty(io.StringIO):
    def isatty(self):
        return True


@pytest.fixture
def runtime_dir():
    """A short private $XDG_RUNTIME_DIR for the job's endpoint (unix socket paths are limited to 107 bytes)."""
    path = tempfile.mkdtemp(prefix="pdt", dir="/tmp")
    yield path
    shutil.rmtree(path, ignore_errors=True)


@pytest.fixture
def restore_logging():
    yield
    configure_logging("info", "console")
    StatusLine.shown = None


def _visible_lines(text: str) -> list[str]:
    """What a terminal shows: per line, the text after the last erase (CLEAR_LINE) or carriage return."""
    out = []
    for line in text.split("\n"):
        out.append(re.split(r"\r(?:\x1b\[K)?", line)[-1])
    return out


def test_a_log_event_clears_the_status_line_and_the_line_comes_back(monkeypatch, restore_logging):
    cfg = parse_config("")
    core = ControlCore(cfg, configured_reference(cfg))  # first, so a first run's compile notice is not on this terminal
    tty = FakeTty()
    monkeypatch.setattr(sys, "stderr", tty)
    configure_logging("info", "console")
    status = StatusLine(True, stream=tty)
    stats = LoopStats(10)
    status.maybe(core, 5, stats, 0)
    structlog.get_logger("t").info("loop.stats", **FIELDS)
    status.last = 0.0
    status.maybe(core, 6, stats, 0)
    status.done()
    text = tty.getvalue()
    assert text.startswith(CLEAR_LINE + "t=") and (CLEAR_LINE + "20") in text  # the log line starts on an erased line
    shown = _visible_lines(text)
    log_lines = [line for line in shown if "loop.stats" in line]
    assert len(log_lines) == 1 and "t=" not in log_lines[0].split("loop.stats")[0]
    assert shown[-2].startswith("t=   0.06s")  # redrawn after the event, and left standing at the end


def test_loop_stats_is_one_short_line_in_console_format_and_whole_in_json(monkeypatch, restore_logging):
    for log_format in LOG_FORMATS:
        err = io.StringIO()
        monkeypatch.setattr(sys, "stderr", err)
        configure_logging("info", log_format)
        structlog.get_logger("t").info("loop.stats", **FIELDS)
        lines = err.getvalue().splitlines()
        assert len(lines) == 1
        if log_format == "console":
            line = lines[0]
            assert len(line) < 160, line
            for part in ("ticks=1235", "overruns=0", "state=RUNNING", "late_p99=217us", "compute_p99=217us", "misses=6", "crc=3"):
                assert part in line, (part, line)
        else:
            event = json.loads(lines[0])
            assert event["event"] == "loop.stats" and event["link"] == LINK and event["exchange_us"]["max"] == 1801.2


def test_the_two_lists_of_log_formats_agree():
    assert LOG_FORMATS == JOB_LOG_FORMATS


def test_every_verb_takes_log_format(capsys):
    for verb in [None, *cli.SUBCOMMANDS]:
        with pytest.raises(SystemExit) as exit_info:
            cli.main(([verb] if verb else []) + ["--log-format", "xml"])
        assert exit_info.value.code == 2
        assert "--log-format: invalid choice: 'xml'" in capsys.readouterr().err, verb


def _config(tmp: Path) -> Path:
    path = tmp / "sim.toml"
    text = (ROOT / "config" / "sim.toml").read_text()
    path.write_text(text + f"\n[logging]\ndir = '{tmp / 'runs'}'\n" if "[logging]" not in text else text)
    return path


def test_json_log_format_gives_json_lines_only(tmp_path, monkeypatch, capsys, restore_logging, runtime_dir):
    monkeypatch.setenv("XDG_RUNTIME_DIR", runtime_dir)
    code = cli.main(["--config", str(_config(tmp_path)), "--duration", "1.5", "--log-format", "json"])
    captured = capsys.readouterr()
    assert code == 0
    events = [json.loads(line) for line in captured.err.splitlines() if line.strip()]
    names = [e["event"] for e in events]
    assert "supervisor.transition" in names and "loop.stats" in names
    stats = next(e for e in events if e["event"] == "loop.stats")
    assert {"ticks", "overruns", "state", "wake_lateness_us", "exchange_us", "control_us", "link"} <= set(stats)


def test_on_a_pty_the_status_line_and_the_log_events_keep_apart(tmp_path, runtime_dir):
    """The real job on a pseudo-terminal: no visible line has a log event glued to the status text."""
    config = _config(tmp_path)
    master, slave = pty.openpty()
    env = {**os.environ, "XDG_RUNTIME_DIR": runtime_dir}
    proc = subprocess.Popen([sys.executable, "-m", "controller.cli", "--config", str(config), "--duration", "2.5"],
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=slave, cwd=tmp_path, env=env)
    os.close(slave)
    chunks = []
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        ready, _, _ = select.select([master], [], [], 1.0)
        if ready:
            try:
                data = os.read(master, 65536)
            except OSError:  # the child closed the terminal
                break
            if not data:
                break
            chunks.append(data)
        elif proc.poll() is not None:
            break
    proc.wait(30)
    os.close(master)
    text = b"".join(chunks).decode(errors="replace").replace("\r\n", "\n")
    assert proc.returncode == 0, text
    shown = [line for line in _visible_lines(text) if line.strip()]
    stats = [line for line in shown if "loop.stats" in line]
    assert stats and all(len(line) < 160 for line in stats), stats
    glued = [line for line in shown if re.search(r"\d{4}-\d\d-\d\d", line) and "|e|max=" in line]
    assert not glued, glued
    assert re.search(r"loop\.stats[^\n]*\n\r?\x1b\[Kt=", text)  # after an event the status line is drawn again


def test_kernel_compile_is_announced_only_without_a_cache(monkeypatch, restore_logging):
    cfg = parse_config("")
    for cached in (False, True):
        err = io.StringIO()
        monkeypatch.setattr(sys, "stderr", err)
        configure_logging("info", "console")
        monkeypatch.setattr(plant_module, "kernel_cached", lambda: cached)
        plant_module.Plant(cfg, seed=1).warm_up()
        text = err.getvalue()
        if cached:
            assert text == ""  # a warm-up from the cache is quick, so nothing is said after it either
        else:
            assert "compiling the sim kernel (first run only, cached afterwards) ..." in text
            assert re.search(r"compiled in \d+\.\d s", text)


def test_a_slow_warm_up_despite_an_index_says_it_compiled(monkeypatch, restore_logging):
    err = io.StringIO()
    monkeypatch.setattr(sys, "stderr", err)
    configure_logging("info", "console")
    monkeypatch.setattr(plant_module, "kernel_cached", lambda: True)
    monkeypatch.setattr(plant_module, "UNANNOUNCED_COMPILE_S", -1.0)  # every warm-up counts as slow
    plant_module.Plant(parse_config(""), seed=1).warm_up()
    assert re.search(r"compiled the sim kernel in \d+\.\d s \(numba's cache did not match", err.getvalue())


def test_kernel_cached_reads_numba_index_age(tmp_path):
    source, index = tmp_path / "kernel.py", tmp_path / "kernel.advance-1.py311.nbi"
    source.write_text("x")
    assert not plant_module.kernel_cached(index, source)  # absent
    index.write_text("i")
    os.utime(source, (time.time() - 10, time.time() - 10))
    assert plant_module.kernel_cached(index, source)
    os.utime(source, (time.time() + 10, time.time() + 10))  # kernel.py edited after the cache was written
    assert not plant_module.kernel_cached(index, source)
    index_path = plant_module.kernel_index_path()
    assert index_path is not None and index_path.name.startswith("kernel.") and index_path.suffix == ".nbi"
