"""`platformd board-check --config rig.toml [--board N]`: one board's firmware against docs/protocol.md section 5."""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

from controller.commands.common import add_config_argument, config_from_args, whole_number
from hal.transports import WIRE_TRANSPORTS
from rig.errors import UserError

FIRST_FAILING_EXIT = 1


def add_arguments(parser) -> None:
    add_config_argument(parser)
    parser.add_argument("--board", type=int, metavar="N", help="board id to check (default: the first [[boards.board]])")
    parser.add_argument("--port", metavar="DEVICE", help="serial: check the board on this device (default: its port, or boards.ports_file)")
    parser.add_argument("--ticks", type=_count, default=100, metavar="N", help="COMMAND round trips for clauses 4 and 10 (default 100, at controller.rate_hz)")
    parser.add_argument("--estop-wait", type=_seconds, default=0.0, metavar="S",
                        help="ask for the e-stop to be pressed (and released) and wait up to S s each; 0 (default): clause 6 only if seen")
    parser.add_argument("--latency-allowance-ms", type=_seconds, default=1.5, metavar="MS",
                        help="adapter and host latency allowed on top of the 0.2 ms turnaround (default 1.5, docs/protocol.md section 6)")
    parser.add_argument("--slack-ms", type=_seconds, default=5.0, metavar="MS", help="host-side timing slack on the watchdog trip window (default 5)")
    parser.add_argument("--json", metavar="FILE", help="also write the table as JSON (checked before anything is sent)")


def run(args) -> int:
    cfg = config_from_args(args)
    entry = _board_entry(cfg, args.board)
    if cfg.boards.transport not in WIRE_TRANSPORTS:
        names = " or ".join(repr(name) for name in WIRE_TRANSPORTS)
        raise UserError(f"{cfg.source}: boards.transport = {cfg.boards.transport!r}: board-check speaks to {names} boards")
    if args.port and cfg.boards.transport != "serial":
        raise UserError("--port: only for boards.transport = 'serial' (CAN uses boards.can)")
    json_path = _checked_output(args.json, args.config) if args.json else None
    from hal.conformance import check_board

    link = _open_link(cfg, entry, args.port)
    try:
        clauses = [c.as_dict() for c in check_board(link, entry.id, _options(cfg, entry.id, args), prompt=_prompt, note=_prompt)]
    finally:
        link.close()
    _print_table(entry.id, link.name, clauses)
    if json_path is not None:
        _write_json(json_path, {"board": entry.id, "link": link.name, "clauses": clauses})
    return FIRST_FAILING_EXIT if any(c["result"] == "FAIL" for c in clauses) else 0


_count = whole_number(10, 100_000)


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value) or not 0 <= value <= 3600:
        raise argparse.ArgumentTypeError(f"expected a finite number 0..3600, got {text!r}")
    return value


def _board_entry(cfg, board_id):
    boards = cfg.boards.board
    if board_id is None:
        return boards[0]
    for entry in boards:
        if entry.id == board_id:
            return entry
    raise UserError(f"--board {board_id}: {cfg.source} has boards {', '.join(str(b.id) for b in boards)} in [[boards.board]]")


def _checked_output(path_text: str, config_path: str) -> Path:
    path = Path(path_text)
    if path.exists() and path.resolve() == Path(config_path).resolve():
        raise UserError(f"--json {path_text}: that is the config file; name another file")
    if path.is_dir():
        raise UserError(f"--json {path_text}: is a directory; name a file")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir() or not os.access(parent, os.W_OK):
        raise UserError(f"--json {path_text}: directory {str(parent)!r} does not exist or is not writable")
    return path


def _options(cfg, board_id: int, args):
    from rig.calibration import Calibration
    from hal.conformance import CheckOptions

    used = {b.id for b in cfg.boards.board}
    return CheckOptions(
        watchdog_ms=max(1, min(65535, round(cfg.safety.watchdog_timeout_s * 1000))),
        period_s=cfg.period_s,
        ack_timeout_s=cfg.boards.config_reply_timeout_s,
        retries=cfg.boards.config_retries,
        identify_attempts=max(cfg.boards.config_retries, int(cfg.boards.open_timeout_s / cfg.boards.config_reply_timeout_s)),
        reply_timeout_s=cfg.boards.reply_timeout_s,
        adc_bits=cfg.cylinders.adc_bits,
        dac_bits=cfg.cylinders.dac_bits,
        zero_counts=Calibration(cfg.cylinders).zero_volt_counts,
        command_ticks=args.ticks,
        latency_allowance_s=args.latency_allowance_ms / 1000,
        slack_s=args.slack_ms / 1000,
        estop_wait_s=args.estop_wait,
        other_board_id=max(set(range(1, 16)) - used - {board_id}),
    )


def _open_link(cfg, entry, port: str | None):
    from hal.conformance import CanLink, SerialLink
    from hal.ports_file import wait_for_ports_file

    boards = cfg.boards
    if boards.transport == "serial":
        name = port or entry.port
        if not port and boards.ports_file:
            name = wait_for_ports_file(boards.ports_file, "serial", boards.open_timeout_s).get("ports", {}).get(str(entry.id), "")
        if not name:
            raise UserError(f"{cfg.source}: board {entry.id} has no port (set [[boards.board]] port, boards.ports_file or --port)")
        return SerialLink(name, entry.id, boards.baud)
    interface, channel = boards.can.interface, boards.can.channel
    if boards.ports_file:
        found = wait_for_ports_file(boards.ports_file, "can", boards.open_timeout_s)
        interface, channel = found.get("interface", interface), found.get("channel", channel)
    return CanLink(interface, channel, boards.can.bitrate, dict(boards.can.options), entry.id)


def _prompt(text: str) -> None:
    print(f"board-check: {text}", file=sys.stderr, flush=True)


def _print_table(board_id: int, where: str, clauses: list[dict]) -> None:
    print(f"board-check: board {board_id} on {where} against docs/protocol.md section 5 (all COMMANDs 0 V, enables off)")
    print(f"{'clause':<7}{'name':<26}{'result':<13}measured")
    for c in clauses:
        print(f"5.{c['clause']:<5}{c['name']:<26}{c['result']:<13}{c['measured']}")
        for problem in c["problems"]:
            print(f"{'':<7}  - {problem}")
        if c["reason"]:
            print(f"{'':<7}  - {c['reason']}")
    counts = {r: sum(c["result"] == r for c in clauses) for r in ("pass", "FAIL", "not checked")}
    verdict = "FAIL" if counts["FAIL"] else "pass"
    print(f"board-check: {verdict}: {counts['pass']} passed, {counts['FAIL']} failed, {counts['not checked']} not checked (not counted as passed)")


def _write_json(path: Path, table: dict) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(json.dumps(table, indent=1) + "\n", encoding="utf-8")
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise UserError(f"--json {path}: cannot write: {exc}") from None
