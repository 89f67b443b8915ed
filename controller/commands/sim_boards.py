"""`platformd sim-boards --config C`: run the three emulated boards (ptys or CAN) for hardware-in-the-loop runs."""
from __future__ import annotations

import gc
import os
import signal
import sys
import threading
import time

from controller.commands.common import DURATION_HELP, add_config_argument, duration_seconds, parse_set_overrides
from rig.config import RigConfig, load_config, merge_tables, parse_config
from rig.errors import RuntimeFault, UserError

EMULATOR_PRIORITY = 40  # the host loop uses 50
READY_SECONDS = 0.5  # in-time probe ticks in a row before the ports are announced, in seconds at the loop rate
READY_TIMEOUT_S = 10.0  # well inside the hil configs' open_timeout_s (30 s), which the host waits for the ports file


def add_arguments(parser) -> None:
    add_config_argument(parser)
    parser.add_argument("--duration", type=duration_seconds, metavar="S",
                        help=f"stop after S seconds ({DURATION_HELP}; default: until Ctrl-C / SIGTERM)")
    parser.add_argument("--ports-file", metavar="PATH", help="write the device paths here (default: boards.ports_file)")
    parser.add_argument("--plant", choices=("sim", "integrator"), help="override boards.emulator.plant")
    parser.add_argument(
        "--no-realtime", action="store_true",
        help="do not try SCHED_FIFO (by default tried, best effort: the boards are real-time hardware)",
    )
    parser.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE",
        help="config override in TOML syntax, e.g. boards.emulator.faults.drop_rate=0.01 (repeatable)",
    )


def run(args) -> int:
    cfg = _config(args)
    ports_file = args.ports_file or cfg.boards.ports_file
    from sim_backend.emulator import BoardEmulator, make_plant

    transport = _make_transport(cfg)
    emulator = BoardEmulator(cfg, _plant(cfg, make_plant), transport)
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        _serve(emulator, transport, ports_file, stop, args)
    finally:
        transport.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0


def _serve(emulator, transport, ports_file: str, stop: threading.Event, args) -> None:
    """Prepare (priority, JIT warm-up, frozen GC, the self-check at the loop rate), announce the ports, run until
    stopped, clean up."""
    from hal.ports_file import remove_ports_file, write_ports_file

    achieved = _enter_realtime() if not args.no_realtime else {}
    try:
        emulator.warm_up()
        gc.collect()
        gc.freeze()  # numba & co. leave ~10^5 objects: a full collection of them stalls the boards for tens of ms
        _check_ready(emulator)
        entry = transport.ports_entry()
        if ports_file:  # only now: the boards answer at the loop rate from the moment the host can find them
            write_ports_file(ports_file, entry)
        _announce(entry, ports_file)
        started = time.monotonic()
        emulator.run(stop, args.duration)
    finally:
        gc.unfreeze()
        if achieved:
            _leave_realtime()
        if ports_file:
            remove_ports_file(ports_file)
    print(
        f"sim-boards: stopped after {time.monotonic() - started:.1f} s, {emulator.commands_received} commands, "
        f"longest loop gap {emulator.max_loop_gap_s * 1e3:.1f} ms (beyond its planned wait), {emulator.stalls} stalls > 5 ms, "
        f"longest plant advance {emulator.rig.max_advance_s * 1e3:.1f} ms",
        file=sys.stderr,
    )


def _check_ready(emulator) -> None:
    """Every board answers internal probes at the loop rate, READY_SECONDS in a row within half the host's reply
    timeout, before anything is announced; RuntimeFault (exit 1, nothing announced) when that fails."""
    cfg = emulator.cfg
    budget_s = 0.5 * cfg.boards.reply_timeout_s
    needed = max(10, round(READY_SECONDS * cfg.controller.rate_hz))
    check = emulator.self_check(cfg.controller.rate_hz, budget_s, needed, READY_TIMEOUT_S)
    if not check.ready:
        raise RuntimeFault(f"sim-boards: not ready after {READY_TIMEOUT_S:g} s: the boards could not answer "
                           f"{needed} probe ticks in a row at {cfg.controller.rate_hz:g} Hz within {budget_s * 1e3:.1f} ms "
                           f"(a streak of {check.streak} at the end, {check.probes} probes); the machine is too busy for this "
                           "loop rate, so no ports were announced")
    print(f"sim-boards: self-check passed: {check.describe(budget_s)}", file=sys.stderr, flush=True)


def _enter_realtime() -> dict:
    """SCHED_FIFO below the host loop's priority, best effort, on no fixed CPU.

    Not pinned: the kernel then moves the emulator to whichever CPU runs no real-time task, which
    keeps its loop gaps short even when other real-time processes share a CPU (measured here: idle
    loop gaps up to 69 ms under SCHED_OTHER on a loaded machine, 8 ms under SCHED_FIFO).
    """
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(EMULATOR_PRIORITY))
        return {"sched_fifo": True}
    except (PermissionError, OSError, AttributeError) as exc:
        print(f"sim-boards: SCHED_FIFO not permitted ({exc}); running at normal priority", file=sys.stderr)
        return {}


def _leave_realtime() -> None:
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (PermissionError, OSError, AttributeError):
        pass


def _config(args) -> RigConfig:
    overrides = parse_set_overrides(args.set, "boards.emulator.faults.drop_rate=0.01")
    if args.plant:
        overrides = merge_tables(overrides, {"boards": {"emulator": {"plant": args.plant}}})
    if not overrides:
        return load_config(args.config)
    base = load_config(args.config)  # reports file errors with the file's own lines first
    return parse_config(open(args.config, encoding="utf-8").read(), base.source, overrides)


def _make_transport(cfg: RigConfig):
    from hal.transports import WIRE_TRANSPORTS

    wire = WIRE_TRANSPORTS.get(cfg.boards.transport)
    if wire is None:
        names = " or ".join(repr(name) for name in WIRE_TRANSPORTS)
        raise UserError(f"{cfg.source}: boards.transport = {cfg.boards.transport!r}: sim-boards emulates {names} boards")
    return wire.emulator_factory()(cfg)


def _plant(cfg: RigConfig, make_plant):
    try:
        return make_plant(cfg)
    except ImportError as exc:
        raise UserError(
            f"{cfg.source}: boards.emulator.plant = {cfg.boards.emulator.plant!r}: plant unavailable ({exc}); "
            "use --plant integrator for the simple test plant"
        ) from None


def _announce(entry: dict, ports_file: str) -> None:
    if entry["transport"] == "serial":
        for board, path in entry["ports"].items():
            print(f"sim-boards: board {board} on {path}")
    else:
        print(f"sim-boards: CAN boards on {entry['interface']} channel {entry['channel']}")
    if ports_file:
        print(f"sim-boards: device paths written to {ports_file}")
    sys.stdout.flush()
