"""Benchmark of identify and diagnose on bare CSVs of a rig stand-in written apart from the project (issue 15).

Conventions 0 and 1 (the command in the same sample or the next), independent legs or a coupled platform
with its own layout and an off-centre payload, each clean or with one hidden effect; nothing is stated in
the files. Per convention and coupling: the inferred timing right, identification error (independent legs:
Table 3 is the truth), diagnosis effect and exact cylinders, median held-out shrink, `none` on clean rigs,
time per diagnosis. Goals (issue 15): 0.5 % wn, 1 % zeta, >= 90 %, >= 90 %, >= 70 %, every clean rig
`none`, the delay right on every case, <= 30 s. Each case is scored against what its logs show: a drawn effect
that moves no reading by more than 2x the sensor noise (against the same rig without it) expects `none` there
(effect_pct_as_drawn and cylinders_pct_as_drawn score against the drawn effect and legs). The last line is one JSON object.

    python bench/foreign_rigs.py [--effects friction,delay,...] [--seeds 3,4] [--coupling both|independent|coupled]
                                [--conventions 0,1] [--cases-out cases.jsonl]
"""
from __future__ import annotations

import argparse
import contextlib
import dataclasses
import io
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
# the packages before bench/ (bench/identification.py would shadow one), and the stand-in, which lives with its tests
sys.path[0:0] = [str(ROOT), str(ROOT / "tests" / "standin")]

import foreign_rig as fr  # noqa: E402
from controller.cli import main as platformd  # noqa: E402

# a hidden effect is shown by the logs on a leg when it moves that leg's reading by more than this many times the
# sensor noise (RMS, against the same rig without it: same references, same noise) in one log at least
SHOWN_FACTOR = 2.0
ALL = ("none", "friction", "deadband", "valve_dynamics", "delay", "compressibility", "saturation", "backlash", "load_bias")


def quiet_platformd(args: list[str], said: io.StringIO | None = None) -> int:
    with contextlib.redirect_stderr(said or io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
        return platformd(args)


def run_case(convention: int, coupled: bool, effect: str, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    effects, legs = fr.hidden_effect(effect, rng)
    rig = fr.StandIn(convention=convention, coupled=coupled, effects=effects, seed=seed)
    runs = fr.diagnosis_logs(rig, seed)
    shown, footprint = shown_legs(rig, runs, seed, legs)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for name, run in runs.items():
            fr.write_csv(tmp / f"{name}.csv", run)
        assert quiet_platformd(["identify", "--from-log", str(tmp / "ident.csv"), "--out", str(tmp / "ident")]) == 0
        ident = json.loads((tmp / "ident" / "identification.json").read_text())
        started, said = time.perf_counter(), io.StringIO()
        code = quiet_platformd(["diagnose", "--ident", str(tmp / "ident.csv"), "--real", str(tmp / "real.csv"),
                                "--holdout", str(tmp / "hold.csv"), "--out", str(tmp / "diag"), "--quiet"], said)
        seconds = time.perf_counter() - started
        case = {"convention": convention, "coupled": coupled, "hidden": effect, "legs": legs,
                "expected": effect if shown else "none", "expected_legs": shown, "footprint_um": footprint,
                "ident_delay": ident["timing"]["command_delay_ticks"], "seconds": seconds,
                "ident_err": ident_error(ident) if not coupled and effect == "none" else None}
        if code == 2:  # refused (e.g. a rig that ran to its end stops): scored as a miss
            return {**case, "found": "refused", "cylinders": [], "shrink_pct": 0.0, "diag_delay": None,
                    "coupling": None, "runner_up": None, "candidates": {},
                    "refused": said.getvalue().strip().splitlines()[-1]}
        assert code == 0, said.getvalue()
        diag = json.loads((tmp / "diag" / "diagnosis.json").read_text())
        scores = json.loads((tmp / "diag" / "diagnosis_details.json").read_text())["scores"]
    return {**case, "found": diag["effect"], "cylinders": diag["location"]["cylinders"], "shrink_pct": diag["shrink_pct"],
            "diag_delay": diag["timing"]["command_delay_ticks"], "coupling": diag["coupling"]["scale"],
            "runner_up": diag.get("runner_up_structure"), "candidates": candidate_rows(diag, scores)}


def candidate_rows(diag: dict, scores: dict) -> dict:
    """Per candidate: its fit-data score (the engine's choice) and its held-out gap on the located cylinders, um (what
    --cases-out keeps, to study the choice between near-equivalents)."""
    return {row["effect"]: {"score": round(scores[row["effect"]], 1),
                            "holdout_after_um": round(1e6 * row["holdout_gap_after_rms_m"], 1)}
            for row in diag["ranking"] if row["effect"] in scores}


def shown_legs(rig, runs: dict, seed: int, legs: list[int]) -> tuple[list[int], list[float]]:
    """The hidden legs whose effect the logs show (SHOWN_FACTOR), and each hidden leg's largest footprint over the
    logs (um RMS): a saturation limit the commands never reach, say, leaves the readings as they were."""
    if not legs:
        return [], []
    twin = fr.diagnosis_logs(dataclasses.replace(rig, effects=fr.Effects()), seed)
    footprint = [max(float(np.sqrt(np.mean((runs[name]["pos"][:, leg - 1] - twin[name]["pos"][:, leg - 1]) ** 2)))
                     for name in runs) for leg in legs]
    return [leg for leg, f in zip(legs, footprint) if f > SHOWN_FACTOR * rig.noise_m], [round(1e6 * f, 1) for f in footprint]


def identify_case(convention: int, coupled: bool, seed: int) -> dict:
    """identify --from-log alone on the stand-in's 80 s ident CSV: the inferred timing and, for independent legs
    (whose truth is Table 3), the worst (wn, zeta) error."""
    rig = fr.StandIn(convention=convention, coupled=coupled, seed=seed)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        fr.write_csv(tmp / "ident.csv", fr.diagnosis_logs(rig, seed, only="ident")["ident"])
        assert quiet_platformd(["identify", "--from-log", str(tmp / "ident.csv"), "--out", str(tmp / "ident")]) == 0
        ident = json.loads((tmp / "ident" / "identification.json").read_text())
    return {"convention": convention, "coupled": coupled, "delay": ident["timing"]["command_delay_ticks"],
            "fit_rms_m_by_delay": ident["timing"]["fit_rms_m_by_delay"],
            "ident_err": None if coupled else ident_error(ident)}


def identification_split(seeds: list[int], couplings=(False, True)) -> dict:
    """Identification figures per convention and coupling over the seeds (the JSON of bench/identification.py)."""
    cases = [identify_case(conv, coupled, seed * 1000 + 100 + conv) for seed in seeds for coupled in couplings
             for conv in (0, 1)]
    out = {}
    for coupled in couplings:
        for conv in (0, 1):
            mine = [c for c in cases if c["convention"] == conv and c["coupled"] == coupled]
            errors = [c["ident_err"] for c in mine if c["ident_err"]]
            out[f"convention_{conv}_{'coupled' if coupled else 'independent'}"] = {
                "cases": len(mine), "delay_right": f"{sum(c['delay'] == conv for c in mine)}/{len(mine)}",
                "ident_worst_err_pct": {k: round(max(e[k] for e in errors), 3) for k in ("wn", "zeta")} if errors else None}
    return out


def ident_error(doc: dict) -> dict:
    """Worst relative error (%) against Table 3 over the cylinders and directions."""
    wn, zeta = [], []
    for entry in doc["cylinders"]:
        for d, (w, z, _) in zip(("expansion", "retraction"), fr.TABLE3[entry["cylinder"] - 1]):
            wn.append(abs(entry[d]["wn"] / w - 1) * 100)
            zeta.append(abs(entry[d]["zeta"] / z - 1) * 100)
    return {"wn": max(wn), "zeta": max(zeta)}


def figures(cases: list[dict]) -> dict:
    """The issue's figures, each case scored against what its logs show (an effect they do not show: `none`); the
    effect scored against the drawn one beside them."""
    drawn = [c for c in cases if c["hidden"] != "none"]
    effect = [c for c in drawn if c["expected"] != "none"]
    not_shown = [c for c in drawn if c["expected"] == "none"]
    clean = [c for c in cases if c["hidden"] == "none"]
    right = [c for c in effect if c["found"] == c["expected"]]
    errors = [c["ident_err"] for c in cases if c["ident_err"]]
    return {"cases": len(cases),
            "delay_right": f"{sum(c['ident_delay'] == c['convention'] and c['diag_delay'] == c['convention'] for c in cases)}/{len(cases)}",
            "effect_pct": 100 * len(right) / max(1, len(effect)),
            "cylinders_pct": 100 * sum(sorted(c["cylinders"]) == c["expected_legs"] for c in effect) / max(1, len(effect)),
            "median_shrink_pct": float(np.median([c["shrink_pct"] for c in right])) if right else None,
            "clean_none": f"{sum(c['found'] == 'none' for c in clean)}/{len(clean)}",
            "not_shown_none": f"{sum(c['found'] == 'none' for c in not_shown)}/{len(not_shown)}",
            "effect_pct_as_drawn": 100 * sum(c["found"] == c["hidden"] for c in drawn) / max(1, len(drawn)),
            "cylinders_pct_as_drawn": 100 * sum(sorted(c["cylinders"]) == c["legs"] for c in drawn) / max(1, len(drawn)),
            "ident_worst_err_pct": {k: max(e[k] for e in errors) for k in ("wn", "zeta")} if errors else None,
            "median_diagnosis_s": float(np.median([c["seconds"] for c in cases])),
            "refused": sum(c["found"] == "refused" for c in cases)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--effects", default=",".join(ALL), help="comma-separated: none and effect names")
    parser.add_argument("--seeds", default="3,4", help="comma-separated seeds: each runs the whole plan")
    parser.add_argument("--coupling", choices=("both", "independent", "coupled"), default="both")
    parser.add_argument("--conventions", default="0,1", help="comma-separated timing conventions to run")
    parser.add_argument("--cases-out", metavar="JSONL", help="also write each case's record, one JSON line each")
    args = parser.parse_args()
    if args.cases_out and not Path(args.cases_out).resolve().parent.is_dir():
        parser.error(f"--cases-out {args.cases_out}: no such directory for it")
    effects = [e for e in args.effects.split(",") if e]
    seeds = [int(s) for s in args.seeds.split(",") if s]
    cases = run_plan(effects, seeds, args.coupling, tuple(int(c) for c in args.conventions.split(",") if c))
    if args.cases_out:
        Path(args.cases_out).write_text("".join(json.dumps(c) + "\n" for c in cases))
    split = {f"convention_{conv}_{'coupled' if coupled else 'independent'}":
             figures([c for c in cases if c["convention"] == conv and c["coupled"] == coupled])
             for coupled in (False, True) for conv in (0, 1)
             if any(c["coupled"] == coupled and c["convention"] == conv for c in cases)}
    for name, f in split.items():
        print(f"{name:<28} delay right {f['delay_right']:<6} effect {f['effect_pct']:5.1f} %  cylinders "
              f"{f['cylinders_pct']:5.1f} %  shrink {f['median_shrink_pct']}  clean {f['clean_none']}  not shown -> none "
              f"{f['not_shown_none']}  ident {f['ident_worst_err_pct']}")
    print(json.dumps({"bench": "foreign_rigs", "seeds": seeds, "effects": effects, "all": figures(cases), **split}))
    return 0


def run_plan(effects: list[str], seeds: list[int], coupling: str = "both", conventions=(0, 1)) -> list[dict]:
    """Every (seed, coupling, convention, effect) case, one progress line each on stderr."""
    couplings = {"both": (False, True), "independent": (False,), "coupled": (True,)}[coupling]
    plan = [(seed, conv, coupled, e) for seed in seeds for coupled in couplings for conv in conventions for e in effects]
    cases = []
    for i, (seed, conv, coupled, effect) in enumerate(plan):
        case = run_case(conv, coupled, effect, seed * 1000 + i)
        cases.append(case)
        ok = case["found"] == case["expected"] and sorted(case["cylinders"]) == case["expected_legs"]
        unseen = [leg for leg in case["legs"] if leg not in case["expected_legs"]]
        coupling = "-" if case["coupling"] is None else f"{case['coupling']:.2f}"
        print(f"[{i + 1}/{len(plan)}] convention {conv} {'coupled' if coupled else 'independent':<11} {effect:<16} on "
              f"{case['legs']} -> {case['found']:<16} on {case['cylinders']} shrink {case['shrink_pct']:6.1f}% delay "
              f"{case['ident_delay']}/{case['diag_delay']} coupling {coupling} {'ok' if ok else 'MISS'} "
              f"({case['seconds']:.1f} s)" + (f"; timing near tie: {case['runner_up']['note']}" if case["runner_up"] else "")
              + (f"; not shown by the logs on legs {unseen} (footprint {case['footprint_um']} um)" if unseen else "")
              + (f"; {case['refused']}" if case.get("refused") else ""),
              file=sys.stderr, flush=True)
    return cases


if __name__ == "__main__":
    sys.exit(main())
