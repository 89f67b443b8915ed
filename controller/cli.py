"""`platformd` command line: the main job (run the configured trajectory) and its subcommands."""
from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys

from controller.commands.common import add_log_format_argument
from rig.errors import RuntimeFault, UserError

# name -> (module implementing add_arguments(parser) and run(args) -> int, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "ik": ("controller.commands.ik", "inverse kinematics of one pose -> leg lengths and stroke (JSON)"),
    "fk": ("controller.commands.fk", "forward kinematics of six leg lengths -> pose (JSON)"),
    "identify": ("controller.commands.identify", "play the SCM test signal and identify each cylinder (or --from-log)"),
    "gains": ("controller.commands.gains", "check SMC switching gains against an identification result (Eq. 25)"),
    "diagnose": ("controller.commands.diagnose", "locate and explain the sim-to-real gap from recorded logs"),
    "replay": ("controller.commands.replay", "re-run the controller on a recorded log and compare its commands"),
    "export": ("controller.commands.export", "export a run log to CSV, Parquet, MCAP (Foxglove) or MATLAB"),
    "plot": ("controller.commands.plot", "plot references, positions and tracking errors of a log"),
    "sim-boards": ("controller.commands.sim_boards", "run the three emulated boards (pty or CAN) for HIL tests"),
    "board-check": ("controller.commands.board_check", "check one board's firmware against docs/protocol.md (pass/fail per clause)"),
    "console": ("controller.commands.console", "serve the live console page of a config's job (browser, 127.0.0.1:8600)"),
}
MAIN_MODULE = "controller.commands.run"


def available() -> dict[str, tuple[str, str]]:
    return {name: spec for name, spec in SUBCOMMANDS.items() if importlib.util.find_spec(spec[0]) is not None}


def build_parser(commands: dict[str, tuple[str, str]]) -> argparse.ArgumentParser:
    listing = "\n".join(f"  {name:<11} {help_line}" for name, (_, help_line) in commands.items())
    parser = argparse.ArgumentParser(
        prog="platformd",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Host for the hydraulic 6-DOF Stewart platform: runs the job in the config (default: the demo trajectory).",
        epilog=f"subcommands (platformd SUBCOMMAND --help):\n{listing}\n\nexit codes: 0 ok, 1 runtime fault, 2 bad usage / config / input",
    )
    importlib.import_module(MAIN_MODULE).add_arguments(parser)
    add_log_format_argument(parser)
    return parser


def _configure_logging(args) -> None:
    """--log-format given: structlog on stderr in that format before the verb runs (the main job then sets the
    config's level). Not given: each verb logs as it always did (the main job and replay in console format)."""
    if args.log_format is None:
        return
    from controller.job import configure_logging

    configure_logging("info", args.log_format)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    commands = available()
    try:
        if argv and argv[0] in SUBCOMMANDS:
            name = argv[0]
            if name not in commands:
                print(f"platformd: '{name}' is not available in this build", file=sys.stderr)
                return 2
            module = importlib.import_module(commands[name][0])
            parser = argparse.ArgumentParser(prog=f"platformd {name}", description=commands[name][1])
            module.add_arguments(parser)
            add_log_format_argument(parser)
            args = parser.parse_args(argv[1:])
            _configure_logging(args)
            return int(module.run(args) or 0)
        args = build_parser(commands).parse_args(argv)
        _configure_logging(args)
        return int(importlib.import_module(MAIN_MODULE).run(args) or 0)
    except UserError as exc:
        print(f"platformd: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except RuntimeFault as exc:
        print(f"platformd: fault: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("platformd: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
