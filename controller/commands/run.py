"""The main job: `platformd --config FILE` runs the configured trajectory on the configured backend."""
from __future__ import annotations

from controller.commands.common import DURATION_HELP, check_output_file, config_from_args, duration_seconds


def add_arguments(parser) -> None:
    parser.add_argument("--config", required=True, metavar="FILE", help="rig.toml")
    parser.add_argument("--duration", type=duration_seconds, metavar="S",
                        help=f"after S seconds move home and stop (SAFE); {DURATION_HELP}")
    parser.add_argument("--summary-json", metavar="PATH", help="write the run summary as JSON (checked before the run starts)")
    parser.add_argument("--force", action="store_true", help="overwrite an existing --summary-json file")


def run(args) -> int:
    from controller.job import run_main_job

    cfg = config_from_args(args)
    if args.summary_json:
        check_output_file(args.summary_json, "--summary-json", inputs=[args.config], force=args.force)
    return run_main_job(cfg, duration_s=args.duration, summary_path=args.summary_json)
