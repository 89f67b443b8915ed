"""Benchmark of the sim-to-real diagnosis on randomised hidden effects in the full simulation.

Prints the confusion matrix (hidden effect x diagnosed effect), attribution rate (correct effect), location
rate (exact cylinder set), median held-out shrink, `none` on clean cases, and the time of one six-cylinder
diagnosis of 80 s + 60 s + 60 s logs. Goals (issue #8): >= 90 %, >= 90 %, >= 70 %, every clean case `none`,
<= 30 s. Then issue 15's figures on bare CSVs of the foreign stand-in (bench/foreign_rigs.py: timing and
coupling not stated, conventions 0/1, independent legs and a coupled platform of its own layout), split by
convention and coupling. The last line is one JSON object.

    python bench/diagnosis.py [--per-effect N] [--clean N] [--short] [--seed S] [--foreign-seeds 3,4]
                              [--foreign-effects none,friction,...]
"""
from __future__ import annotations

import argparse
import json
import sys
import time

from pathlib import Path

import numpy as np

sys.path[0:0] = [str(Path(__file__).resolve().parents[1])]  # bench/identification.py must not shadow the package

from identification.diagnosis.coupling import for_logs
from identification.diagnosis.engine import Settings, diagnose
from identification.diagnosis.report import ambiguity
from identification.diagnosis.nominal_rows import from_ident_log
from controller.scenarios import EFFECTS, generate, random_scenario
import foreign_rigs  # bench/, after the packages

LABELS = EFFECTS + ("none", "unexplained")


def run_case(effect: str, rng, seed: int, short: bool) -> dict:
    scenario = random_scenario(effect, rng, seed)
    lengths = (2048, 30.0, 30.0) if short else (4096, 60.0, 60.0)
    started = time.perf_counter()
    ident, run, hold, _ = generate(scenario, *lengths)
    generated = time.perf_counter() - started
    started = time.perf_counter()
    diag = diagnose(ident, [run], hold, nominal=from_ident_log(ident)[0], settings=Settings(progress=False),
                     coupling=for_logs(ident))
    seconds = time.perf_counter() - started
    s = diag.summary
    return {"hidden": effect, "hidden_cylinders": list(scenario.cylinders), "params": scenario.params,
            "found": s["effect"], "cylinders": s["location"]["cylinders"], "shrink_pct": s["shrink_pct"],
            "ambiguous_with": (ambiguity(diag) or {}).get("with"),
            "direction": s["location"]["direction"], "regime": s["location"]["regime"],
            "seconds": seconds, "generate_s": generated, "log_s": [ident.duration_s, run.duration_s, hold.duration_s]}


def confusion(cases: list[dict]) -> dict:
    table = {h: {f: 0 for f in LABELS} for h in EFFECTS + ("none",)}
    for c in cases:
        table[c["hidden"]][c["found"]] += 1
    return table


def print_table(table: dict) -> None:
    short = {name: name[:6] for name in LABELS}
    print("\nconfusion matrix (rows: hidden effect, columns: diagnosis)")
    print(f"{'':<16}" + "".join(f"{short[f]:>8}" for f in LABELS))
    for hidden, row in table.items():
        print(f"{hidden:<16}" + "".join(f"{row[f]:>8}" for f in LABELS))


def foreign_split(effects: list[str], seeds: list[int]) -> dict:
    """Issue 15's figures on bare CSVs of the foreign stand-in, per convention and coupling, printed and returned."""
    cases = foreign_rigs.run_plan([e for e in effects if e], seeds)
    split = {f"convention_{conv}_{'coupled' if coupled else 'independent'}":
             foreign_rigs.figures([c for c in cases if c["convention"] == conv and c["coupled"] == coupled])
             for coupled in (False, True) for conv in (0, 1)}
    print("\nforeign rig stand-in (bare CSVs, timing and coupling not stated; tests/standin/foreign_rig.py):")
    for name, f in split.items():
        print(f"  {name:<28} delay right {f['delay_right']:<6} effect {f['effect_pct']:5.1f} %  cylinders "
              f"{f['cylinders_pct']:5.1f} %  shrink {f['median_shrink_pct']}  clean {f['clean_none']}  not shown -> none "
              f"{f['not_shown_none']}  {f['median_diagnosis_s']:.1f} s")
    return {"all": foreign_rigs.figures(cases), **split}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--per-effect", type=int, default=3, help="random cases per effect")
    parser.add_argument("--clean", type=int, default=4, help="clean cases (no hidden effect)")
    parser.add_argument("--short", action="store_true", help="short logs (20+30+30 s) for a quick look")
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--foreign-seeds", default="3,4", help="seeds of the foreign-rig cases ('' skips them)")
    parser.add_argument("--foreign-effects", default=",".join(foreign_rigs.ALL), help="effects of the foreign-rig cases")
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    plan = [e for e in EFFECTS for _ in range(args.per_effect)] + ["none"] * args.clean
    cases = []
    for i, effect in enumerate(plan):
        case = run_case(effect, rng, args.seed * 1000 + i, args.short)
        cases.append(case)
        ok = case["found"] == effect and sorted(case["cylinders"]) == sorted(case["hidden_cylinders"])
        print(f"[{i + 1}/{len(plan)}] {effect:<16} on {case['hidden_cylinders']} -> {case['found']:<16} on "
              f"{case['cylinders']} shrink {case['shrink_pct']:5.1f}% {'ok' if ok else 'MISS'} "
              f"({case['seconds']:.1f} s)", file=sys.stderr, flush=True)
    effect_cases = [c for c in cases if c["hidden"] != "none"]
    attributed = [c for c in effect_cases if c["found"] == c["hidden"]]
    located = [c for c in effect_cases if sorted(c["cylinders"]) == sorted(c["hidden_cylinders"])]
    # wrong effect, but the report names the hidden one as the near-equivalent alternative (e.g. delay vs spool lag)
    flagged = [c for c in effect_cases if c["found"] != c["hidden"] and c["ambiguous_with"] == c["hidden"]]
    clean = [c for c in cases if c["hidden"] == "none"]
    shrinks = [c["shrink_pct"] for c in attributed]
    full = [c for c in cases if not args.short]
    six_cyl_s = float(np.median([c["seconds"] for c in full])) if full else None
    print_table(confusion(cases))
    print(f"\nattribution rate   {len(attributed)}/{len(effect_cases)} = {100 * len(attributed) / max(1, len(effect_cases)):.0f} %   (goal >= 90 %)")
    print(f"  + flagged as the ambiguous alternative: {len(flagged)} more")
    print(f"location rate      {len(located)}/{len(effect_cases)} = {100 * len(located) / max(1, len(effect_cases)):.0f} %   (goal >= 90 %)")
    print(f"median shrink      {np.median(shrinks) if shrinks else float('nan'):.1f} % on correctly attributed cases (goal >= 70 %)")
    print(f"clean -> none      {sum(c['found'] == 'none' for c in clean)}/{len(clean)}   (goal: all)")
    if six_cyl_s is not None:
        print(f"diagnosis time     median {six_cyl_s:.1f} s per six-cylinder diagnosis of "
              f"{cases[0]['log_s'][0]:.0f} + {cases[0]['log_s'][1]:.0f} + {cases[0]['log_s'][2]:.0f} s logs (goal <= 30 s)")
    print("\nper case:")
    for c in cases:
        print(f"  {c['hidden']:<16}{str(c['hidden_cylinders']):<20}{c['found']:<16}{str(c['cylinders']):<20}"
              f"{c['shrink_pct']:6.1f}%  {c['direction']:<10} {c['regime']}")
    result = {"bench": "diagnosis", "cases": len(cases), "short_logs": args.short,
              "attribution_rate_pct": 100 * len(attributed) / max(1, len(effect_cases)),
              "attribution_or_flagged_pct": 100 * (len(attributed) + len(flagged)) / max(1, len(effect_cases)),
              "location_rate_pct": 100 * len(located) / max(1, len(effect_cases)),
              "median_holdout_shrink_pct": float(np.median(shrinks)) if shrinks else None,
              "clean_none": f"{sum(c['found'] == 'none' for c in clean)}/{len(clean)}",
              "six_cylinder_diagnosis_s": six_cyl_s,
              "confusion": confusion(cases)}
    seeds = [int(x) for x in args.foreign_seeds.split(",") if x]
    if seeds:
        result["foreign_rigs_by_convention"] = foreign_split(args.foreign_effects.split(","), seeds)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
