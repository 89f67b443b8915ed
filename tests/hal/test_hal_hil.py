"""Hardware-in-the-loop: `platformd sim-boards` in its own process, the host over the real serial / CAN code path.

Uses the shipped config/hil-serial.toml and config/hil-can.toml unchanged (both processes run in a
temporary working directory, where the ports file and run logs land).
"""
import json
import os
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from hal.backend import Command, DioOut
from controller.backends import make_backend
from rig.config import load_config

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = {"serial": ROOT / "config" / "hil-serial.toml", "can": ROOT / "config" / "hil-can.toml"}


def platformd(*args, cwd):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen(
        [sys.executable, "-m", "controller.cli", *args], cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def start_boards(config, tmp_path, *extra):
    """sim-boards on `config`, returned once its ports file exists."""
    boards = platformd("sim-boards", "--config", str(config), "--duration", "60", *extra, cwd=tmp_path)
    ports_file = tmp_path / load_config(config).boards.ports_file
    deadline = time.monotonic() + 60
    while not ports_file.exists():
        assert boards.poll() is None, boards.communicate()[1]
        assert time.monotonic() < deadline, "sim-boards did not write its ports file"
        time.sleep(0.05)
    return boards, ports_file


@pytest.fixture(params=["serial", "can"])
def hil_integrator(request, tmp_path, monkeypatch):
    """(config, sim-boards process) with the simple integrator plant: the transport under test, not the physics."""
    config = CONFIGS[request.param]
    boards, ports_file = start_boards(config, tmp_path, "--plant", "integrator")
    monkeypatch.chdir(tmp_path)
    yield config, boards
    err = stop(boards)
    assert boards.returncode == 0, err
    assert not ports_file.exists()  # removed on exit


def stop(boards) -> str:
    """Terminate sim-boards (once) and return its stderr."""
    if not hasattr(boards, "stderr_text"):
        boards.terminate()
        boards.stderr_text = boards.communicate(timeout=10)[1]
    return boards.stderr_text


def sine_through_backend(cfg, ticks: int = 300, kp: float = 500.0):
    """A small P loop through make_backend: (worst tracking error mm, link stats, longest gap between exchanges s)."""
    backend = make_backend(cfg)
    backend.open()
    # integrator plant, 0.015-0.02 m/s per V: a 7.5-10 rad/s loop, so about 2 mm of lag on this sine
    period = cfg.period_s
    cmd = Command(dio_out=np.full(3, int(DioOut.VALVE_ENABLE | DioOut.PUMP_ENABLE), dtype=np.uint8))
    errors, gaps = [], []
    start_m = None
    t0 = last = time.perf_counter()
    for k in range(ticks):
        fb = backend.exchange(cmd)
        now = time.perf_counter()
        gaps.append(now - last)
        last = now
        if start_m is None and fb.all_ok:
            start_m = fb.position_m.copy()
        if start_m is None:
            continue
        ref = start_m + 0.005 * np.sin(2 * np.pi * 0.5 * k * period) * min(1.0, k / 50)
        cmd.valve_v = np.clip(kp * (ref - fb.position_m), -cfg.cylinders.valve_limit_v, cfg.cylinders.valve_limit_v)
        if k >= 50:
            errors.append(ref - fb.position_m)
        time.sleep(max(0.0, t0 + (k + 1) * period - time.perf_counter()))
    stats = backend.link_stats()
    backend.close()
    return 1e3 * np.max(np.abs(errors)), stats, max(gaps[1:])


def test_own_loop_tracks_a_sine_with_no_frame_lost(hil_integrator):
    """Bounded tracking, every reply arrives, none damaged. This unprivileged test loop can be descheduled
    past the boards' 30 ms watchdog on a busy machine (the board then rightly latches): only then, and
    only once, the run is repeated, with a warning naming the stall."""
    config, _boards = hil_integrator
    cfg = load_config(config)
    worst_mm, stats, longest_gap_s = sine_through_backend(cfg)
    tripped = any(s["faults_reported"] for s in stats.values())
    if (worst_mm >= 4.0 or tripped) and longest_gap_s > cfg.safety.watchdog_timeout_s:
        warnings.warn(f"HIL own loop: test loop stalled {1e3 * longest_gap_s:.0f} ms (board watchdog "
                      f"{1e3 * cfg.safety.watchdog_timeout_s:.0f} ms); run repeated")
        worst_mm, stats, longest_gap_s = sine_through_backend(cfg)
    ticks = 300
    assert worst_mm < 4.0, f"tracking error {worst_mm:.2f} mm (longest gap {1e3 * longest_gap_s:.0f} ms)"
    for name, s in stats.items():
        assert s["crc_errors"] == 0, name
        assert s["faults_reported"] == 0, (name, s)
        assert s["frames_received"] >= s["frames_sent"] - 1, (name, s)  # late perhaps, lost never
        assert s["misses"] <= ticks // 10, (name, s)  # late replies happen when this unprivileged test loop is descheduled
        assert s["rtt_us"]["p50"] < 4000, (name, s)


def run_main_job(config, workdir: Path) -> tuple[int, str, str]:
    """sim-boards, then `platformd --config C --duration 3 --summary-json s.json`: (exit code, host stderr, boards stderr)."""
    workdir.mkdir()
    boards, _ports_file = start_boards(config, workdir)
    host = platformd("--config", str(config), "--duration", "3", "--summary-json", "s.json", cwd=workdir)
    _out, err = host.communicate(timeout=120)
    return host.returncode, err, stop(boards)


def machine_stall(transport: str, rc: int, err: str, boards_err: str, workdir: Path) -> str:
    """A stall of this machine that may have decided the run (tests/reliability/hil_runs.machine_stall)."""
    sys.path.insert(0, str(ROOT / "tests" / "reliability"))
    from hil_runs import HilRun, machine_stall as stall_of

    summary_path = workdir / "s.json"
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    return stall_of(HilRun(rc, summary, err, boards_err, workdir), transport)


@pytest.mark.parametrize("transport", ["serial", "can"])
def test_unchanged_main_job_runs_over_hil(transport, tmp_path):
    """The lead's unchanged loop over the real serial / CAN code path against sim-boards (physical plant).

    On a shared CI machine the emulator process itself can be starved of CPU for longer than the
    comms window, or the host stalled beyond the board watchdog; the run then ends in a (correct)
    fault. Such a run is repeated once, with a warning; a fault without a stall, or twice in a row,
    fails the test.
    """
    config = CONFIGS[transport]
    rc, err, boards_err = run_main_job(config, tmp_path / "run1")
    workdir = tmp_path / "run1"
    stall = machine_stall(transport, rc, err, boards_err, workdir) if rc != 0 else ""
    if stall:
        warnings.warn(f"HIL {transport}: {stall}; run repeated")
        rc, err, boards_err = run_main_job(config, tmp_path / "run2")
        workdir = tmp_path / "run2"
    assert rc == 0, err[-2000:] + "\n--- sim-boards:\n" + boards_err[-2000:]
    summary = json.loads((workdir / "s.json").read_text())
    assert summary["final_state"] != "FAULT" and summary["faults"] == []  # --duration stops it mid-trajectory
    assert summary["ticks"] >= 250
    assert set(summary["link"]) == {"board1", "board2", "board3"}
    for s in summary["link"].values():
        assert s["crc_errors"] == 0 and s["frames_received"] >= s["frames_sent"] - 1
    assert max(summary["tracking_error_mm"]["max"]) < 20
    from runlog.reader import read_log

    (log_path,) = (workdir / "runs").glob("*.arrows")
    ticks = read_log(log_path).column("tick")[:5]
    # tick 0 used to take ~20 ms (numpy's first percentile in the status line): ticks 0, 2, 3, ...
    assert ticks.tolist() == [0, 1, 2, 3, 4], f"the first live ticks were late: {ticks.tolist()}"
