"""`platformd gains`: check the configured SMC switching gains against an identification result (Eqs. 21, 25)."""
from __future__ import annotations

from controller.commands.common import add_config_argument, config_from_args, print_json
from controller.gains import MARGIN, design, read_identification

DIRECTIONS = ("expansion", "retraction")


def add_arguments(parser) -> None:
    parser.add_argument("--ident", required=True, metavar="RESULT.json", help="identification.json (wn, zeta per cylinder and direction)")
    add_config_argument(parser)
    parser.add_argument("--json", action="store_true", help="machine-readable output")


def run(args) -> int:
    """Exit 0 when every configured gain passes Eq. (25), 1 when one violates it (a passing set is printed)."""
    cfg = config_from_args(args)
    result = design(read_identification(args.ident), cfg, args.ident)
    if args.json:
        print_json(result)
    else:
        print_table(result)
        if not result["pass"]:
            print_suggestions(result, cfg)
    return 0 if result["pass"] else 1


def print_table(result: dict) -> None:
    print(f"{'cyl':>3} {'direction':<10} {'M_TL kg':>9} {'C_TL kg/s':>10} {'c_max':>7} {'alpha lim':>10} {'beta lim':>9} {'gamma lim':>9}  check")
    for row in result["cylinders"]:
        for direction in DIRECTIONS:
            d = row[direction]
            verdict = "PASS" if d["pass"] else "FAIL: " + "; ".join(d["violations"])
            print(f"{row['cylinder']:>3} {direction:<10} {d['M_TL']:>9.2f} {d['C_TL']:>10.1f} {d['c_max']:>7.2f} "
                  f"{d['alpha_limit']:>10.4f} {d['beta_limit']:>9.4f} {d['gamma_limit']:>9.4f}  {verdict}")


def print_suggestions(result: dict, cfg) -> None:
    """One line per changed gain (old -> new and why), then the TOML lines to replace in each cylinder's table."""
    print(f"\ngains that pass Eq. (25): each violated value moved {MARGIN:.0%} of its bound's size beyond the bound "
          f"(c: {MARGIN:.0%} below the smaller c_max of its two directions)")
    blocks = []
    for row in result["cylinders"]:
        number, smc = row["cylinder"], cfg.controller.smc.cylinder[row["cylinder"] - 1]
        lines = []
        new_c = row["expansion"]["suggested"]["c_per_s"]
        if new_c != smc.c_per_s:
            print(f"  cylinder {number} c_per_s: {float(smc.c_per_s)!r} -> {new_c!r} (must be < c_max "
                  f"{min(row[d]['c_max'] for d in DIRECTIONS):.4g}: c_max less {MARGIN:.0%})")
            lines.append(f"c_per_s = {new_c!r}")
        for direction in DIRECTIONS:
            changed = changed_gains(row[direction], getattr(smc, direction))
            for name, old, new, bound in changed:
                side, sign = ("<", "less") if name.endswith("_1") else (">", "plus")
                print(f"  cylinder {number} {direction} {name}: {old!r} -> {new!r} (must be {side} {bound:.5g}: "
                      f"the bound {sign} {MARGIN:.0%} of its size)")
            if changed:
                lines.append(toml_gain_line(direction, row[direction]["suggested"]))
        if lines:
            blocks.append((number, lines))
    print("\nTOML: replace these entries in the named [[controller.smc.cylinder]] tables under [controller.smc] "
          "(the Nth such table is cylinder N; a config without them takes all six, e.g. from config/paper.toml)")
    for number, lines in blocks:
        print(f"# [[controller.smc.cylinder]] number {number} (cylinder {number})")
        for line in lines:
            print(line)


def changed_gains(direction: dict, gains) -> list[tuple[str, float, float, float]]:
    """(name_1 or name_2, configured, suggested, bound) for every value the suggestion changes."""
    out = []
    for name in ("alpha", "beta", "gamma"):
        for slot, (old, new) in enumerate(zip(getattr(gains, name), direction["suggested"][name]), start=1):
            if new != old:
                out.append((f"{name}_{slot}", float(old), new, direction[f"{name}_limit"]))
    return out


def toml_gain_line(direction: str, suggested: dict) -> str:
    pairs = ", ".join(f"{name} = [{suggested[name][0]!r}, {suggested[name][1]!r}]" for name in ("alpha", "beta", "gamma"))
    return f"{direction} = {{ {pairs} }}"
