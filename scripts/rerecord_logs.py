"""Re-record the small run logs in tests/logs/ that CI replays; run it when a behaviour change is intended.

    .venv/bin/python scripts/rerecord_logs.py [--out tests/logs] [--only sim,identify,hil-serial,hil-can]

Records, each with its run log (.arrows) and for the HIL runs the raw traffic:
  sim-demo         the demo trajectory on the in-process simulation, SMC (2 s of trajectory)
  identify-tsp     `platformd identify` on the sim: P control on a short TSP test signal (signal metadata)
  hil-serial       the demo on the three emulated boards over ptys (real time), serial capture
  hil-can          the same over the emulated slcan CAN adapter (real time), CAN trace (.blf)
Then replays every log once and prints a JSON line with the files, sizes and replay results.
Commit the new logs together with the behaviour change that made them necessary.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from rig.config import load_config, merge_tables, parse_config  # noqa: E402

SHORT = {"trajectory": {"duration_s": 2.0, "ramp_s": 0.5}}


def config(name: str, overrides: dict):
    path = ROOT / "config" / name
    base = load_config(path)
    return parse_config(path.read_text(encoding="utf-8"), base.source, merge_tables(SHORT, overrides))


def keep(result, out: Path, name: str) -> Path:
    if result.exit_code != 0 or not result.log_path:
        raise SystemExit(f"rerecord: the {name} run ended with exit code {result.exit_code}: {result.summary.get('faults')}")
    target = out / f"{name}.arrows"
    shutil.move(result.log_path, target)
    print(f"rerecord: {name}: {result.summary['ticks']} ticks -> {target}", file=sys.stderr)
    return target


def record_sim(out: Path, scratch: Path) -> list[Path]:
    from controller.job import run_offline

    cfg = config("sim.toml", {})
    return [keep(run_offline(cfg, log_dir=str(scratch)), out, "sim-demo")]


def record_identify(out: Path, scratch: Path) -> list[Path]:
    """`platformd identify` on the sim with a short TSP (two periods of 256 samples); keeps its run log."""
    from controller.identify_job import run_identify

    short_signal = {"identification": {"length_samples": 256, "periods": 2, "lead_in_s": 0.3, "amplitude_m": 0.01,
                                       "band_hz": [0.5, 8.0]}}
    cfg = config("sim.toml", short_signal)
    run_identify(cfg, (1, 2, 3, 4, 5, 6), scratch / "identify", "oe")
    logs = sorted((scratch / "identify" / "log").glob("*.arrows"))
    if not logs:
        raise SystemExit("rerecord: the identify run left no run log")
    target = out / "identify-tsp.arrows"
    shutil.move(logs[-1], target)
    print(f"rerecord: identify-tsp -> {target}", file=sys.stderr)
    return [target]


def record_hil(out: Path, scratch: Path, transport: str) -> list[Path]:
    """Start `platformd sim-boards`, run the demo against it in real time with [logging] raw_traffic = true."""
    from controller.job import execute
    from controller.trajectory import configured_reference
    from runlog.writer import raw_traffic_path

    name = f"hil-{transport}"
    ports = scratch / f"{name}.ports.json"
    cfg = config(f"{name}.toml", {"boards": {"ports_file": str(ports)}, "logging": {"dir": str(scratch), "raw_traffic": True}})
    boards = subprocess.Popen([sys.executable, "-m", "controller.cli", "sim-boards", "--config", str(ROOT / "config" / f"{name}.toml"),
                               "--ports-file", str(ports), "--duration", "60"], cwd=ROOT,
                              env=dict(os.environ, PYTHONPATH=str(ROOT)))
    try:
        deadline = time.monotonic() + 20
        while not ports.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        result = execute(cfg, configured_reference(cfg), status=False)
    finally:
        boards.terminate()
        boards.wait(timeout=10)
    kept = keep(result, out, name)
    raw = raw_traffic_path(Path(result.log_path), transport)
    target_raw = out / f"{name}{raw.suffix}"
    shutil.move(raw, target_raw)
    return [kept, target_raw]


def replay_all(paths: list[Path]) -> dict:
    from controller.commands.replay import replay
    from runlog.reader import read_log

    return {p.name: replay(read_log(p)).mismatches for p in paths if p.suffix == ".arrows"}


RECORDERS = {
    "sim": record_sim,
    "identify": record_identify,
    "hil-serial": lambda out, scratch: record_hil(out, scratch, "serial"),
    "hil-can": lambda out, scratch: record_hil(out, scratch, "can"),
}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default=str(ROOT / "tests" / "logs"), help="directory of the committed logs")
    parser.add_argument("--only", default=",".join(RECORDERS), help=f"comma-separated subset of {', '.join(RECORDERS)}")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    wanted = [name.strip() for name in args.only.split(",") if name.strip()]
    unknown = [name for name in wanted if name not in RECORDERS]
    if unknown:
        parser.error(f"unknown recording(s): {', '.join(unknown)}")
    from controller.job import configure_logging

    configure_logging("warning")
    files: list[Path] = []
    with tempfile.TemporaryDirectory(prefix="rerecord-") as scratch:
        for name in wanted:
            print(f"rerecord: recording {name} ...", file=sys.stderr)
            files += RECORDERS[name](out, Path(scratch))
    mismatches = replay_all(files)
    sizes = {p.name: p.stat().st_size for p in files}
    print(json.dumps({"files": sizes, "total_bytes": sum(sizes.values()), "replay_mismatches": mismatches}))
    return 1 if any(mismatches.values()) else 0


if __name__ == "__main__":
    sys.exit(main())
