"""`platformd identify`: play the SCM test signal under P control and identify each cylinder, or estimate from a recorded log."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from controller.commands.common import check_output_dir, config_from_args, delay_ticks
from controller.outputs import staged_directory
from rig.errors import UserError


def add_arguments(parser) -> None:
    parser.add_argument("--config", metavar="FILE", help="rig.toml (required unless --from-log; with --from-log it supplies K Ksv and a fallback Kp)")
    parser.add_argument("--from-log", metavar="LOG", help="estimate from a recorded run log or CSV log instead of running")
    parser.add_argument("--cylinders", metavar="LIST", help="comma-separated cylinders, e.g. 1,3 (default: all six, or every excited one of the log)")
    parser.add_argument("--out", metavar="DIR", help="output directory (default: ident-<timestamp>)")
    parser.add_argument("--method", choices=("oe", "paper", "scm"), help="estimator (default: identification.method of the config, 'oe')")
    parser.add_argument("--command-delay-ticks", type=delay_ticks, metavar="N",
                        help="with --from-log: the loop's command timing (0 same sample, 1 next), used as given; "
                             "default: the log's, checked against the data, or inferred when the log states none")
    parser.add_argument("--force", action="store_true", help="write into a non-empty --out, replacing its identification.json, "
                        "report.html and figures together (without it a non-empty --out is refused)")


def parse_cylinders(text: str | None) -> tuple[int, ...] | None:
    if not text:
        return None
    try:
        values = tuple(int(part) for part in text.split(","))
    except ValueError:
        raise UserError(f"--cylinders: expected comma-separated cylinder numbers 1-6, got {text!r}") from None
    if not values or any(c < 1 or c > 6 for c in values) or len(set(values)) != len(values):
        raise UserError(f"--cylinders: each of 1-6 at most once, got {text!r}")
    return values


def default_out() -> Path:
    import time

    return Path(time.strftime("ident-%Y%m%d-%H%M%S"))


def run(args) -> int:
    from controller.identify_job import IdentifyInterrupted

    try:
        return identify(args)
    except IdentifyInterrupted as exc:
        print(f"platformd: interrupted: {exc}", file=sys.stderr)
        return exc.exit_code


def platform_structure(arrays, timing):
    """A log of an unknown rig: the coupling its six legs show, and when they are coupled through a platform, the
    coupled model decides the timing (the uncoupled fits see the platform's pull as a lag). (timing, note, coupling)."""
    from identification.diagnosis.data import LogArrays
    from identification.diagnosis.structure import platform_structure as structure_of

    if arrays.u is None or arrays.valid is not None:
        return timing, "", None
    rate = 1.0 / float(np.median(np.diff(arrays.t)))
    log = LogArrays(arrays.source, rate, arrays.ref.T, arrays.pos.T, arrays.u.T, timing.command_delay_ticks, "p",
                    arrays.kp, tuple(arrays.cylinders))
    return structure_of(log, timing)


def identify(args) -> int:
    from controller.identify_job import run_identify
    from identification.from_log import RESULT_FILE, identify_from_log

    cylinders = parse_cylinders(args.cylinders)
    out = Path(args.out) if args.out else default_out()
    if args.from_log:
        cfg = config_from_args(args) if args.config else None
        method = args.method or (cfg.identification.method if cfg else "oe")
        check_output_dir(out, inputs=[args.from_log, args.config], force=args.force)
        with staged_directory(out, RESULT_FILE) as stage:  # the result and its report land together, or not at all
            identify_from_log(args.from_log, stage, cfg, method, cylinders, args.command_delay_ticks,
                              None if cfg else platform_structure)
    else:
        if not args.config:
            raise UserError("give --config FILE to run the identification, or --from-log LOG to estimate from a recorded log")
        if args.command_delay_ticks is not None:
            raise UserError("--command-delay-ticks goes with --from-log (a run of this loop has the timing it records)")
        cfg = config_from_args(args)
        check_output_dir(out, inputs=[args.config], force=args.force)
        with staged_directory(out, RESULT_FILE) as stage:
            run_identify(cfg, cylinders or (1, 2, 3, 4, 5, 6), out, args.method or cfg.identification.method, stage)
    print(f"identify: wrote {out / RESULT_FILE} and {out / 'report.html'}", file=sys.stderr)
    return 0
