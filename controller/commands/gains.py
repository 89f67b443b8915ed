"""`platformd gains`: check the configured SMC switching gains against an identification result (Eqs. 21, 25)."""
from __future__ import annotations

from controller.commands.common import add_config_argument, config_from_args, print_json
from controller.gains import design, read_identification


def add_arguments(parser) -> None:
    parser.add_argument("--ident", required=True, metavar="RESULT.json", help="identification.json (wn, zeta per cylinder and direction)")
    add_config_argument(parser)
    parser.add_argument("--json", action="store_true", help="machine-readable output")


def run(args) -> int:
    cfg = config_from_args(args)
    result = design(read_identification(args.ident), cfg, args.ident)
    if args.json:
        print_json(result)
        return 0
    print(f"{'cyl':>3} {'direction':<10} {'M_TL kg':>9} {'C_TL kg/s':>10} {'c_max':>7} {'alpha lim':>10} {'beta lim':>9} {'gamma lim':>9}  check")
    for row in result["cylinders"]:
        for direction in ("expansion", "retraction"):
            d = row[direction]
            verdict = "ok" if not d["violations"] else "; ".join(d["violations"])
            print(f"{row['cylinder']:>3} {direction:<10} {d['M_TL']:>9.2f} {d['C_TL']:>10.1f} {d['c_max']:>7.2f} "
                  f"{d['alpha_limit']:>10.4f} {d['beta_limit']:>9.4f} {d['gamma_limit']:>9.4f}  {verdict}")
    return 0
