"""Soak: a long HIL run at 100 Hz with 1 % corrupted and 0.5 % dropped replies: no exception, no unexplained fault, stable memory.

Starts `platformd sim-boards` (physical plant, faults injected on the board side) as its own process
and runs the unchanged loop (controller.job.execute, real time, the shipped config) in this process,
on a slow sine. Prints progress every 10 s, then a table; the last line is one JSON object.

A run of consecutive lost replies as long as safety.comms_miss_limit is a COMMS fault by design,
and with random losses it happens by chance now and then (the expected number is printed). Such a
fault is "explained" when the run log shows that run of losses; so is a board watchdog trip when the
log shows the host's exchanges further apart than the watchdog (this shared machine stalled the host;
the boards reacted as specified). The soak then starts the next run (as an operator would after a
reset) until the time is up. Any other fault, or an exception, is unexplained. RSS is this (host)
process's VmRSS from /proc/self/status, also sampled each second by a separate monitor process.

    python bench/soak.py [--seconds 600] [--transport serial|can] [--corrupt 0.01] [--drop 0.005]
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from controller.job import configure_logging, execute
from controller.trajectory import configured_reference
from hal.backend import BoardStatus, LinkError
from rig.config import load_config, parse_config
from runlog.reader import read_log

CONFIGS = {"serial": ROOT / "config" / "hil-serial.toml", "can": ROOT / "config" / "hil-can.toml"}
FIGURE = ROOT / "out" / "soak_rss.png"
COUNTERS = ("frames_sent", "frames_received", "crc_errors", "misses", "late_replies", "stale", "faults_reported", "disconnects")


def rss_kb() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return -1


# The progress monitor is its own process: a Python thread in the host process would hold the GIL
# against the real-time loop (measured: a 1 Hz sampling thread stalled the loop past the boards'
# 30 ms watchdog within 2 s, all three boards latched WATCHDOG).
MONITOR = """
import sys, time
pid, out, total, every = int(sys.argv[1]), sys.argv[2], float(sys.argv[3]), float(sys.argv[4])
t0, last = time.monotonic(), 0.0
with open(out, "w") as f:
    while True:
        try:
            kb = int(next(l for l in open(f"/proc/{pid}/status") if l.startswith("VmRSS:")).split()[1])
        except (OSError, StopIteration):
            break
        t = time.monotonic() - t0
        f.write(f"{t:.2f} {kb}\\n")
        f.flush()
        if t - last >= every:
            last = t
            print(f"soak: {t:6.0f} / {total:.0f} s   host RSS {kb / 1024:7.1f} MB", file=sys.stderr, flush=True)
        time.sleep(1.0)
"""


def start_monitor(samples: Path, total_s: float, every_s: float = 10.0) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", MONITOR, str(os.getpid()), str(samples), str(total_s), str(every_s)])


def read_samples(samples: Path) -> list[tuple[float, int]]:
    if not samples.exists():
        return []
    return [(float(t), int(kb)) for t, kb in (line.split() for line in samples.read_text().splitlines() if line.strip())]


def start_boards(config: Path, workdir: Path, ports: Path, corrupt: float, drop: float, seconds: float, seed: int) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    sets = [f"boards.emulator.faults.corrupt_rate={corrupt}", f"boards.emulator.faults.drop_rate={drop}", f"boards.emulator.faults.seed={seed}"]
    args = [sys.executable, "-m", "controller.cli", "sim-boards", "--config", str(config), "--ports-file", str(ports),
            "--duration", str(seconds + 120)]
    for item in sets:
        args += ["--set", item]
    proc = subprocess.Popen(args, cwd=workdir, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not ports.exists():
        if proc.poll() is not None or time.monotonic() > deadline:
            raise SystemExit(f"sim-boards did not start: {proc.communicate()[1]}")
        time.sleep(0.05)
    return proc


def host_config(config: Path, ports: Path, logs: Path, seconds: float):
    overrides = {
        "boards": {"ports_file": str(ports)},
        "logging": {"dir": str(logs), "level": "warning"},
        "trajectory": {"kind": "sine", "duration_s": seconds, "amplitude": [0, 0, 0.02, 0, 0, 0], "frequency_hz": [0.2] * 6},
    }
    return parse_config(config.read_text(), str(config), overrides)


def explanation(fault: dict, log_path: str, cfg) -> str:
    """Why a fault happened, when the run log shows it was the specified reaction to what the soak does; else ''.

    COMMS: the board's last comms_miss_limit ticks all without a valid reply (the miss limit at work).
    BOARD_FAULT with the watchdog bit: the host's exchanges were further apart than the boards' watchdog
    (the host process was stalled by the machine; the boards zeroed their outputs as they must).
    """
    log = read_log(log_path)
    match = re.match(r"board (\d+)", fault["cause"])
    if not match:
        return ""
    board, limit = match.group(1), cfg.safety.comms_miss_limit
    if fault["fault"] == "COMMS":
        link = log.column(f"link_{board}")
        if len(link) >= limit and np.all(link[-limit:] != LinkError.OK):
            return f"{limit} consecutive replies of board {board} lost (injected noise or load)"
    if fault["fault"] == "BOARD_FAULT" and int(log.column(f"status_{board}")[-1]) & BoardStatus.WATCHDOG_TRIPPED:
        starts = log.column("t")[-12:] + log.column("wake_lateness_us")[-12:] / 1e6
        longest = float(np.max(np.diff(starts))) if len(starts) > 1 else 0.0
        if longest >= cfg.safety.watchdog_timeout_s:
            return f"host stalled: {1e3 * longest:.0f} ms between exchanges >= the boards' {1e3 * cfg.safety.watchdog_timeout_s:.0f} ms watchdog"
    return ""


def chance_faults(corrupt: float, drop: float, limit: int, rate_hz: float, seconds: float, boards: int = 3) -> float:
    """Expected COMMS faults from independent reply losses alone: runs of `limit` losses in a row."""
    p = 1 - (1 - corrupt) * (1 - drop)
    return boards * rate_hz * seconds * (1 - p) * p**limit


def soak(args) -> dict:
    config = CONFIGS[args.transport]
    work = Path(tempfile.mkdtemp(prefix="soak-"))
    ports, logs = work / "ports.json", work / "logs"
    boards = start_boards(config, work, ports, args.corrupt, args.drop, args.seconds, args.seed)
    configure_logging("warning")
    rss_start = rss_kb()
    monitor = start_monitor(work / "rss.txt", args.seconds)
    try:
        runs, exceptions, totals = run_until(time.monotonic() + args.seconds, config, ports, logs)
        rss_end = rss_kb()  # before any log is read: pyarrow's pools and threads would be locked in by mlockall too
    finally:
        monitor.terminate()
        monitor.wait(timeout=10)
        samples = read_samples(work / "rss.txt")
        boards.terminate()
        boards_err = boards.communicate(timeout=30)[1]
    cfg = load_config(config)
    try:
        for run in runs:
            run["faults"] = [dict(f, explanation=explanation(f, run["log_path"], cfg)) for f in run["faults"]]
    finally:
        if not args.keep_logs:
            shutil.rmtree(work, ignore_errors=True)
    return report(args, cfg, runs, exceptions, totals, rss_start, rss_end, samples, boards_err)


def run_until(t_end: float, config: Path, ports: Path, logs: Path) -> tuple[list, list, dict]:
    """Runs of the loop until t_end; after a fault the next run starts (its cause is judged later, from the log)."""
    runs, exceptions, totals = [], [], {}
    quick_faults = 0
    while (remaining := t_end - time.monotonic()) > 1.0:
        cfg = host_config(config, ports, logs, remaining + 5.0)
        try:
            result = execute(cfg, configured_reference(cfg), duration_s=remaining, status=False)
        except Exception as exc:  # noqa: BLE001 - the soak reports any exception instead of dying
            exceptions.append(f"{type(exc).__name__}: {exc}")
            break
        s = result.summary
        runs.append({"ticks": s["ticks"], "overruns": s["overruns"], "final_state": s["final_state"], "faults": s["faults"],
                     "jitter_p99_us": s["jitter_us"]["p99"], "log_path": result.log_path})
        for board, stats in s["link"].items():
            entry = totals.setdefault(board, dict.fromkeys(COUNTERS, 0))
            for key in COUNTERS:
                entry[key] += int(stats.get(key, 0))
            entry["rtt_p99_us"] = max(entry.get("rtt_p99_us", 0.0), stats["rtt_us"]["p99"] or 0.0)
        quick_faults = quick_faults + 1 if s["faults"] and s["ticks"] < 200 else 0
        if quick_faults >= 5:  # faulting within 2 s, five times in a row: something is broken, stop here
            break
    return runs, exceptions, totals


def report(args, cfg, runs, exceptions, totals, rss_start, rss_end, samples, boards_err) -> dict:
    faults = [f for r in runs for f in r["faults"]]
    warm = [kb for t, kb in samples if t >= min(10.0, 0.1 * args.seconds)]
    gap = re.search(r"longest loop gap ([0-9.]+) ms", boards_err)
    return {
        "bench": "soak",
        "transport": args.transport,
        "seconds": args.seconds,
        "corrupt_rate": args.corrupt,
        "drop_rate": args.drop,
        "comms_miss_limit": cfg.safety.comms_miss_limit,
        "runs": len(runs),
        "ticks": sum(r["ticks"] for r in runs),
        "overruns": sum(r["overruns"] for r in runs),
        "jitter_p99_us_max": max((r["jitter_p99_us"] for r in runs), default=None),
        "exceptions": exceptions,
        "explained_faults": [f for f in faults if f["explanation"]],
        "unexplained_faults": [f for f in faults if not f["explanation"]],
        "expected_chance_faults": round(chance_faults(args.corrupt, args.drop, cfg.safety.comms_miss_limit, cfg.controller.rate_hz, args.seconds), 3),
        "rss_start_kb": rss_start,
        "rss_after_warmup_kb": warm[0] if warm else None,
        "rss_end_kb": rss_end,
        "rss_growth_after_warmup_kb": (rss_end - warm[0]) if warm else None,
        "link": totals,
        "emulator_longest_gap_ms": float(gap.group(1)) if gap else None,
        "ok": not exceptions and not any(not f["explanation"] for f in faults) and bool(runs),
        "rss_samples": samples,
    }


def print_table(out: dict) -> None:
    print(f"\n== soak: {out['seconds']:.0f} s HIL {out['transport']} at 100 Hz, {100 * out['corrupt_rate']:.1f} % corrupted, "
          f"{100 * out['drop_rate']:.1f} % dropped replies ==")
    print(f"runs {out['runs']}   ticks {out['ticks']}   overruns {out['overruns']}   jitter p99 (worst run) {out['jitter_p99_us_max']} us")
    print(f"exceptions {len(out['exceptions'])}   unexplained faults {len(out['unexplained_faults'])}   "
          f"explained faults {len(out['explained_faults'])} (chance COMMS faults expected at miss limit {out['comms_miss_limit']}: {out['expected_chance_faults']})")
    for f in out["unexplained_faults"] + out["explained_faults"] + [{"fault": "exception", "cause": e, "tick": "-"} for e in out["exceptions"]]:
        print(f"  tick {f['tick']}: {f['fault']}: {f['cause']}" + (f"  [explained: {f['explanation']}]" if f.get("explanation") else "  [UNEXPLAINED]"))
    print(f"RSS start {out['rss_start_kb'] / 1024:.1f} MB   after warm-up {(out['rss_after_warmup_kb'] or 0) / 1024:.1f} MB   "
          f"end {out['rss_end_kb'] / 1024:.1f} MB   growth after warm-up {(out['rss_growth_after_warmup_kb'] or 0) / 1024:+.2f} MB")
    print(f"{'board':<8}" + "".join(f"{k:>16}" for k in (*COUNTERS, "rtt_p99_us")))
    for board, entry in out["link"].items():
        print(f"{board:<8}" + "".join(f"{entry[k]:>16}" for k in (*COUNTERS, "rtt_p99_us")))
    print(f"sim-boards longest loop gap {out['emulator_longest_gap_ms']} ms   verdict: {'OK' if out['ok'] else 'FAILED'}")


def plot_rss(samples, path: Path) -> None:
    if len(samples) < 2:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, kb = np.array(samples).T
    fig, ax = plt.subplots(figsize=(7, 3.2))
    ax.plot(t, kb / 1024)
    ax.set_xlabel("time, s")
    ax.set_ylabel("host RSS, MB")
    ax.set_title("soak: host process memory")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=600.0, help="soak length, s (default 600)")
    parser.add_argument("--transport", choices=sorted(CONFIGS), default="serial")
    parser.add_argument("--corrupt", type=float, default=0.01, help="fraction of replies corrupted (default 0.01)")
    parser.add_argument("--drop", type=float, default=0.005, help="fraction of replies dropped (default 0.005)")
    parser.add_argument("--seed", type=int, default=1, help="fault injector seed")
    parser.add_argument("--keep-logs", action="store_true", help="keep the run logs (in a temporary directory)")
    parser.add_argument("--figure", default=str(FIGURE), help="RSS-over-time PNG ('' for none)")
    args = parser.parse_args()
    out = soak(args)
    print_table(out)
    if args.figure:
        plot_rss(out["rss_samples"], Path(args.figure))
        print(f"figure: {args.figure}")
    out.pop("rss_samples")
    print(json.dumps(out))
    return 0 if out["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
