"""HIL runs for the fault tests: `platformd sim-boards` (faults via --set) and the unchanged host CLI, two processes.

Both start at once in a fresh working directory (the host waits for the ports file, as it does in a
lab); the host's exit code, summary, run log and stderr, and sim-boards' stderr come back together.
"""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import warnings
from dataclasses import dataclass
from pathlib import Path

from fault_checks import assert_complete_log, assert_envelope, assert_valves_zero_from, longest_loss_runs, loss_ticks
import numpy as np

from rig.config import load_config
from runlog.reader import read_log

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = {"serial": ROOT / "config" / "hil-serial.toml", "can": ROOT / "config" / "hil-can.toml"}
CFG = {name: load_config(path) for name, path in CONFIGS.items()}


@dataclass
class HilRun:
    exit_code: int
    summary: dict
    host_err: str
    boards_err: str
    workdir: Path

    @property
    def fault_names(self) -> list[str]:
        return [f["fault"] for f in self.summary.get("faults", [])]


def platformd(args, cwd: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen([sys.executable, "-m", "controller.cli", *args], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def fault_sets(faults: dict) -> list[str]:
    out = []
    for key, value in faults.items():
        out += ["--set", f"boards.emulator.faults.{key}={json.dumps(value)}"]
    return out


def hil_run(transport: str, workdir: Path, faults: dict, duration_s: float = 3.0, timeout_s: float = 120) -> HilRun:
    """One host run of `duration_s` against sim-boards with `faults` ([boards.emulator.faults] keys)."""
    config = CONFIGS[transport]
    workdir.mkdir(parents=True, exist_ok=True)
    boards = platformd(["sim-boards", "--config", str(config), "--duration", "90", *fault_sets(faults)], workdir)
    try:
        host = platformd(["--config", str(config), "--duration", str(duration_s), "--summary-json", "s.json"], workdir)
        _out, host_err = host.communicate(timeout=timeout_s)
    finally:
        boards.terminate()
        boards_err = boards.communicate(timeout=20)[1]
    summary_path = workdir / "s.json"
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    return HilRun(host.returncode, summary, host_err, boards_err, workdir)


def emulator_starved(run: HilRun, transport: str, cfg=None) -> bool:
    """sim-boards itself stalled longer than the supervisor's comms window (the machine, not the link)."""
    cfg = cfg or CFG[transport]
    window_ms = 1e3 * cfg.safety.comms_miss_limit * cfg.period_s
    gap = re.search(r"longest loop gap ([0-9.]+) ms", run.boards_err)
    return bool(gap) and float(gap.group(1)) >= window_ms


def emulator_refused(run: HilRun) -> str:
    """sim-boards' own self-check found the machine too busy for the loop rate and announced no ports
    (controller/commands/sim_boards._check_ready): the host then waited for a ports file that never came."""
    refusal = re.search(r"sim-boards: not ready after .*", run.boards_err)
    return f"sim-boards refused to start ({refusal.group(0)[:160]})" if refusal else ""


def hil_run_with_retry(transport: str, tmp_path: Path, faults: dict, expect_faults: list[str], **kwargs) -> HilRun:
    """hil_run, repeated once (with a warning) only when it ended otherwise AND the machine stalled a process.

    A real lab runs the boards on their own hardware; here they share two busy cores with everything
    else. A wrong outcome without an emulator stall, or twice in a row, is returned as it is.
    """
    return retry_once_on_stall(lambda workdir: hil_run(transport, workdir, faults, **kwargs),
                               lambda run: run.fault_names == expect_faults, transport, tmp_path)


def retry_once_on_stall(attempt, succeeded, transport: str, tmp_path: Path, cfg=None) -> HilRun:
    """attempt(workdir) -> HilRun in tmp_path/run1; repeated once in tmp_path/run2 (with a warning naming the
    stall) only when succeeded(run) is false AND machine_stall found this machine stalling a process.

    cfg: the config both processes ran with (default the shipped one of the transport): its board watchdog
    and comms window decide what counts as a stall.
    """
    run = attempt(tmp_path / "run1")
    if not succeeded(run):
        stall = machine_stall(run, transport, cfg)
        if stall:
            warnings.warn(f"HIL {transport}: {stall}; run repeated")
            run = attempt(tmp_path / "run2")
    return run


def machine_stall(run: HilRun, transport: str, cfg=None) -> str:
    """Why this machine, not the code under test, may have decided the run: sim-boards' own stall, or the host's."""
    cfg = cfg or CFG[transport]
    if emulator_starved(run, transport, cfg):
        return f"sim-boards starved ({run.boards_err.strip().splitlines()[-1]})"
    if refusal := emulator_refused(run):
        return refusal
    path = Path(run.summary.get("log_path") or "")
    if not run.summary or not path.name:
        return ""
    log = read_log(path if path.is_absolute() else run.workdir / path)
    starts = log.column("t") + log.column("wake_lateness_us") / 1e6
    longest = float(np.max(np.diff(starts))) if len(starts) > 1 else 0.0
    watchdog = cfg.safety.watchdog_timeout_s
    return f"host loop stalled {1e3 * longest:.0f} ms between exchanges (board watchdog {1e3 * watchdog:.0f} ms)" if longest >= watchdog else ""


def describe(run: HilRun) -> str:
    return (f"exit {run.exit_code}, faults {run.summary.get('faults')}\n--- host stderr (tail):\n{run.host_err[-2500:]}"
            f"\n--- sim-boards stderr (tail):\n{run.boards_err[-1200:]}")


def check_noise_run(run, transport: str) -> None:
    """Noise below the miss limit: no fault and every loss counted; a run of losses at the limit: COMMS, as specified."""
    cfg = CFG[transport]
    log = log_of(run)
    assert_envelope(log, cfg)
    limit = cfg.safety.comms_miss_limit
    runs = longest_loss_runs(log)
    if max(runs) >= limit:  # the noise itself reached the miss limit (chance or machine load): that is a FAULT by design
        warnings.warn(f"{transport}: {max(runs)} consecutive losses on one board: the COMMS fault path was checked instead")
        assert run.exit_code == 1 and run.fault_names == ["COMMS"], describe(run)
        assert_valves_zero_from(log, run.summary["faults"][0]["tick"])
        return
    assert run.exit_code == 0 and run.summary["faults"] == [], describe(run)
    for board in (1, 2, 3):
        stats = run.summary["link"][f"board{board}"]
        logged = loss_ticks(log, board)
        assert logged <= stats["misses"] + stats["stale"] <= logged + 2, (board, logged, stats)  # + close()'s exchanges


def check_fault_run(run, flag: str, onset: int, max_ticks_to_fault: int) -> None:
    """FAULT `flag` at most max_ticks_to_fault loop ticks after the onset (exit 1, the structlog event, no traceback).

    Counted in ticks the loop ran: a tick the deadline clock skipped (an overrun, counted in the
    summary) has no exchange, so it cannot count as a miss; it may only add to the elapsed tick numbers.
    """
    assert run.exit_code == 1 and run.fault_names == [flag], describe(run)
    tick = run.summary["faults"][0]["tick"]
    ticks = log_of(run).column("tick")
    ran = int(np.sum((ticks > onset) & (ticks <= tick)))
    assert tick >= onset and ran <= max_ticks_to_fault, (onset, tick, ran)
    assert tick - onset <= max_ticks_to_fault + run.summary["overruns"], (onset, tick, run.summary["overruns"])
    assert "supervisor.fault" in run.host_err and f"tick={tick}" in run.host_err
    assert "Traceback" not in run.host_err


def log_of(run):
    path = Path(run.summary["log_path"])
    return assert_complete_log(str(path if path.is_absolute() else run.workdir / path), run.summary)
