"""The main job: `platformd --config FILE` runs the configured trajectory on the configured backend."""
from __future__ import annotations

from controller.commands.common import config_from_args


def add_arguments(parser) -> None:
    parser.add_argument("--config", required=True, metavar="FILE", help="rig.toml")
    parser.add_argument("--duration", type=float, metavar="S", help="after S seconds move home and stop (SAFE)")
    parser.add_argument("--summary-json", metavar="PATH", help="write the run summary as JSON")


def run(args) -> int:
    from controller.job import run_main_job

    cfg = config_from_args(args)
    return run_main_job(cfg, duration_s=args.duration, summary_path=args.summary_json)
