"""Benchmark: one tick's exchange with three emulated boards, over pseudo-terminals and over CAN (slcan on a pty).

Starts `platformd sim-boards` as its own process (as in a HIL run), then times backend.exchange()
at the control rate. Goal: serial-over-pty p99 <= 2 ms. A third run holds each reply back by the
wire time of a real 115200-baud line (boards.emulator.line_baud), what a rig on USB-serial would see at
best. Prints a table; the last line is one JSON object.

    python bench/hal_exchange.py [--ticks 500] [--plant sim|integrator]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from controller.realtime import enter_realtime, leave_realtime
from hal.backend import Command, DioOut, LinkError
from controller.backends import make_backend
from hal.protocol import MsgType, frame_length
from rig.config import load_config

GOAL_P99_US = 2000.0
FIGURE = ROOT / "out" / "hal_exchange.png"
# name -> (config, extra sim-boards arguments)
RUNS = {
    "serial_pty": (ROOT / "config" / "hil-serial.toml", ()),
    "can_slcan": (ROOT / "config" / "hil-can.toml", ()),
    "serial_115200": (ROOT / "config" / "hil-serial.toml", ("--set", "boards.emulator.line_baud=115200")),
}


def start_boards(config: Path, workdir: Path, plant: str, extra: tuple) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [sys.executable, "-m", "controller.cli", "sim-boards", "--config", str(config), "--plant", plant, "--duration", "300", *extra],
        cwd=workdir, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )
    ports_file = workdir / load_config(config).boards.ports_file
    deadline = time.monotonic() + 60
    while not ports_file.exists():
        if proc.poll() is not None or time.monotonic() > deadline:
            raise SystemExit(f"sim-boards did not start: {proc.communicate()[1]}")
        time.sleep(0.05)
    return proc


def measure(config: Path, ticks: int, workdir: Path) -> tuple[np.ndarray, dict]:
    cfg = load_config(config)
    os.chdir(workdir)
    backend = make_backend(cfg)
    backend.open()
    cmd = Command(valve_v=np.zeros(6), dio_out=np.full(3, int(DioOut.VALVE_ENABLE), dtype=np.uint8))
    durations = np.zeros(ticks)
    not_ok = 0
    achieved = enter_realtime(cfg.controller.cpu)
    try:
        t0 = time.perf_counter()
        for k in range(ticks):
            start = time.perf_counter()
            fb = backend.exchange(cmd)
            durations[k] = time.perf_counter() - start
            not_ok += int(np.any(fb.link != LinkError.OK))
            if k % 100 == 0:
                print(f"  {config.stem}: tick {k}/{ticks}", file=sys.stderr)
            time.sleep(max(0.0, t0 + (k + 1) * cfg.period_s - time.perf_counter()))
    finally:
        leave_realtime()
        stats = backend.link_stats()
        backend.close()
    us = durations * 1e6
    return us, {
        "ticks": ticks,
        "p50_us": round(float(np.percentile(us, 50)), 1),
        "p99_us": round(float(np.percentile(us, 99)), 1),
        "max_us": round(float(us.max()), 1),
        "ticks_not_all_ok": not_ok,
        "misses": sum(s["misses"] for s in stats.values()),
        "late_replies": sum(s["late_replies"] for s in stats.values()),
        "crc_errors": sum(s["crc_errors"] for s in stats.values()),
        "sched_fifo": bool(achieved.get("sched_fifo")),
    }


def wire_budget_us(baud: int) -> dict:
    """Time on a real 8N1 line (ptys do not emulate the baud rate): 10 bit times per byte."""
    byte_us = 10 / baud * 1e6
    cmd, fb = frame_length(MsgType.COMMAND), frame_length(MsgType.FEEDBACK)
    return {"command_bytes": cmd, "feedback_bytes": fb, "round_trip_wire_us": round((cmd + fb) * byte_us, 1)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=500, help="exchanges per transport (at the control rate)")
    parser.add_argument("--plant", choices=("sim", "integrator"), default="sim", help="plant behind the emulated boards")
    args = parser.parse_args()
    results, samples = {}, {}
    for name, (config, extra) in RUNS.items():
        with tempfile.TemporaryDirectory() as tmp:
            here = os.getcwd()
            proc = start_boards(config, Path(tmp), args.plant, extra)
            try:
                samples[name], results[name] = measure(config, args.ticks, Path(tmp))
            finally:
                os.chdir(here)
                proc.terminate()
                emulator_said = proc.communicate(timeout=10)[1].strip().splitlines()
                results.setdefault(name, {})["emulator"] = emulator_said[-1] if emulator_said else ""
    budget = wire_budget_us(load_config(RUNS["serial_pty"][0]).boards.baud)
    print_table(results, budget)
    plot(samples, FIGURE)
    print(f"figure: {FIGURE}")
    out = {
        "bench": "hal_exchange",
        "plant": args.plant,
        **results,
        "wire_115200": budget,
        "goal_p99_us": GOAL_P99_US,
        "serial_goal_met": results["serial_pty"]["p99_us"] <= GOAL_P99_US,
    }
    print(json.dumps(out))
    return 0


def print_table(results: dict, budget: dict) -> None:
    print(f"\none tick's exchange with three emulated boards (sim-boards in its own process), goal p99 <= {GOAL_P99_US:.0f} us")
    print(f"{'transport':<13} {'ticks':>6} {'p50 us':>9} {'p99 us':>9} {'max us':>9} {'not ok':>7} {'misses':>7} {'late':>5} {'crc':>4} {'fifo':>5}")
    for name, r in results.items():
        print(f"{name:<13} {r['ticks']:>6} {r['p50_us']:>9.1f} {r['p99_us']:>9.1f} {r['max_us']:>9.1f} {r['ticks_not_all_ok']:>7} "
              f"{r['misses']:>7} {r['late_replies']:>5} {r['crc_errors']:>4} {str(r['sched_fifo']):>5}")
    print(f"real line at 115200 8N1: command {budget['command_bytes']} B + feedback {budget['feedback_bytes']} B "
          f"= {budget['round_trip_wire_us']:.0f} us of wire time per board (boards on separate ports run in parallel)")
    for name, r in results.items():
        print(f"{name} emulator: {r['emulator']}")
    print()


def plot(samples: dict[str, np.ndarray], path: Path) -> None:
    """Distribution of the exchange time per run, with the goal and the reply deadline marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for name, us in samples.items():
        ordered = np.sort(us)
        ax.plot(ordered, np.arange(1, len(ordered) + 1) / len(ordered), label=name)
    ax.axvline(GOAL_P99_US, color="k", linestyle="--", linewidth=1, label="goal p99 (2 ms)")
    ax.axhline(0.99, color="grey", linestyle=":", linewidth=1)
    ax.set_xscale("log")
    ax.set_xlabel("exchange time of one tick, three boards (us)")
    ax.set_ylabel("fraction of ticks")
    ax.set_title("backend.exchange() against sim-boards in its own process")
    ax.legend(loc="lower right")
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
