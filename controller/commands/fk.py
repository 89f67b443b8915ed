"""`platformd fk`: platform pose from six leg lengths (Newton-Raphson)."""
from __future__ import annotations

import numpy as np

from controller.commands.common import accept_negative_number_lists, add_config_argument, config_from_args, number_list, print_json
from rig import kinematics


def add_arguments(parser) -> None:
    accept_negative_number_lists(parser)  # --pose -0.05,0,... is a value, not an option
    add_config_argument(parser)
    parser.add_argument("--lengths", required=True, help="l1,...,l6 joint-to-joint leg lengths, m")
    parser.add_argument("--guess", help="starting pose u,v,w,alpha,beta,gamma (default home)")


def run(args) -> int:
    cfg = config_from_args(args)
    lengths = np.array(number_list(args.lengths, 6, "--lengths"))
    guess = np.array(number_list(args.guess, 6, "--guess")) if args.guess else None
    geom = kinematics.Geometry.from_config(cfg)
    result = kinematics.forward(geom, lengths, guess)
    out = {"pose": result.pose.round(12).tolist(), "iterations": result.iterations, "residual_m": result.residual_m,
           "jacobian_condition": round(result.condition, 3)}
    if result.condition > kinematics.SINGULAR_CONDITION:
        out["warning"] = "near-singular pose"
    out["violations"] = kinematics.check_lengths(geom, lengths, cfg.safety.stroke_margin_m)
    out["reachable"] = not out["violations"]
    print_json(out)
    return 0
