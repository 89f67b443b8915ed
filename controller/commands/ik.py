"""`platformd ik`: leg lengths, strokes and reachability of one pose."""
from __future__ import annotations

import math

import numpy as np

from controller.commands.common import accept_negative_number_lists, add_config_argument, config_from_args, number_list, print_json
from rig import kinematics


def add_arguments(parser) -> None:
    accept_negative_number_lists(parser)  # --pose -0.05,0,... is a value, not an option
    add_config_argument(parser)
    parser.add_argument("--pose", required=True, help="u,v,w,alpha,beta,gamma (m, rad; from home)")
    parser.add_argument("--deg", action="store_true", help="angles in degrees")


def run(args) -> int:
    cfg = config_from_args(args)
    pose = number_list(args.pose, 6, "--pose")
    if args.deg:
        pose[3:] = [math.radians(a) for a in pose[3:]]
    geom = kinematics.Geometry.from_config(cfg)
    lengths = kinematics.inverse(geom, np.array(pose))
    violations = kinematics.check_lengths(geom, lengths, cfg.safety.stroke_margin_m)
    cond = float(np.linalg.cond(kinematics.jacobian(geom, np.array(pose))))
    if cond > kinematics.SINGULAR_CONDITION:
        violations.append(f"pose is near a singularity (Jacobian condition {cond:.3g})")
    print_json({
        "lengths_m": lengths.round(9).tolist(),
        "stroke_m": (lengths - geom.min_length_m).round(9).tolist(),
        "reachable": not violations,
        "violations": violations,
        "jacobian_condition": round(cond, 3),
    })
    return 0
