"""`platformd diagnose`: locate and explain the sim-to-real gap from recorded logs (issue #8)."""
from __future__ import annotations

import sys
import time

from dataclasses import replace
from pathlib import Path

from identification.diagnosis import nominal_rows as nominal_source
from identification.diagnosis.structure import (ident_timing_search, resolve_structure, timing_and_structure, undecided,
                                                 with_inferred_kp, with_timing)
from identification.diagnosis.data import read_arrays
from identification.diagnosis.engine import Settings, diagnose
from identification.diagnosis.report import write_outputs
from controller.commands.common import check_output_dir, delay_ticks
from controller.outputs import staged_directory
from rig.errors import UserError


def add_arguments(parser) -> None:
    parser.add_argument("--ident", required=True, metavar="IDENT_LOG", help="identification run (SCM signal under P control)")
    parser.add_argument("--real", required=True, metavar="RUN_LOG", help="run on another trajectory, recorded on the rig")
    parser.add_argument("--holdout", metavar="HOLDOUT_LOG", help="run never fitted, for the before/after check "
                        "(default: the last 30%% of RUN_LOG)")
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--model", metavar="identification.json", help="nominal model from an identification result")
    source.add_argument("--config", metavar="SIM_CONFIG", help="nominal model of a sim config (also scales sim_patch.toml)")
    parser.add_argument("--out", required=True, metavar="DIR", help="output directory (diagnosis.json, report.html, sim_patch.toml)")
    parser.add_argument("--command-delay-ticks", type=delay_ticks, metavar="N",
                        help="the logging loop's command timing (0 same sample, 1 next), used as given; default: the "
                             "ident log's, checked against its data, or inferred when it states none")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")
    parser.add_argument("--force", action="store_true", help="write into a non-empty --out, replacing the files of an "
                        "earlier diagnosis together (without it a non-empty --out is refused)")


def run(args) -> int:
    started = time.perf_counter()
    ident, real = read_arrays(args.ident), read_arrays(args.real)
    holdout = read_arrays(args.holdout) if args.holdout else None
    check_compatible([ident, real] + ([holdout] if holdout else []))
    check_identification_run(ident, args.ident)
    inputs = [args.ident, args.real, args.holdout, args.model, args.config]
    check_output_dir(args.out, inputs=inputs, force=args.force)
    say = (lambda line: None) if args.quiet else (lambda line: print(f"diagnose: {line}", file=sys.stderr, flush=True))
    ident, kp_note = with_inferred_kp(ident)
    if kp_note:
        say(kp_note)
    say("checking the command timing against the ident log (nominal fits with the command 0-3 ticks late)")
    search = ident_timing_search(ident, args.command_delay_ticks)
    quick = search.whole_ticks() if search is not None else None
    ident, real, holdout = with_timing([ident, real, holdout], quick)
    k_ksv = (878.8, 630.3)
    cfg = None
    if args.model:
        rows, note = nominal_source.from_identification_json(args.model, ident.cylinders), f"nominal from {args.model}"
    elif args.config:
        from rig.config import load_config

        cfg = load_config(args.config)
        k_ksv = (cfg.cylinders.k_ksv_expansion_n_per_v, cfg.cylinders.k_ksv_retraction_n_per_v)
        rows, note = nominal_source.from_config(cfg, ident.cylinders), f"nominal of sim config {args.config}"
    elif isinstance(ident.metadata.get("config"), dict):  # a rig of known geometry: its nominal times the coupled refit
        rows, note = nominal_source.from_ident_log(ident)
    else:
        rows, note = None, ""
    if undecided(quick):
        say("the uncoupled fits cannot tell the timing: refitting the coupled model with the command 0 and 1 tick late")
    timing, coupling, coupling_report, by_coupling = timing_and_structure(ident, real, search, rows, cfg, args.config or "")
    ident, real, holdout = with_timing([ident, real, holdout], timing)
    report_timing(timing, by_coupling, say)
    if not note and coupling.estimated:
        note = (f"nominal: the coupled model refit on the fit data (a per-cylinder identification of {ident.name} "
                "has no platform in it)")
    rows_from_ident = not note and not coupling.estimated
    if rows_from_ident:  # an unknown rig of independent legs: the nominal is identified under the timing found
        rows, note = nominal_source.from_ident_log(ident)
    if not args.quiet:
        print(f"diagnose: {note}", file=sys.stderr)
    say(f"platform coupling: {coupling_report['source']}, scale {coupling_report['scale']:g} ({coupling_report['note']}; "
        f"measured scale {coupling_report['measured_scale']})")
    diag = diagnose(ident, [real], holdout, nominal=rows, settings=Settings(progress=not args.quiet), coupling=coupling)
    diag.notes += [note, f"platform coupling: {coupling_report['note']}"]
    if timing is not None:
        diag.notes.append(f"command timing: {timing.describe()}")
    diag.summary["timing"] = timing.as_dict() if timing is not None else {
        "command_delay_ticks": ident.command_delay_ticks, "source": "stated", "fit_rms_m_by_delay": {}, "excess_delay_s": 0.0}
    diag.summary["coupling"] = coupling_report
    runner_up = runner_up_timing([ident, real, holdout], timing, rows, rows_from_ident, cfg, args.config or "", say)
    if runner_up is not None:
        diag.summary["runner_up_structure"] = runner_up
        diag.notes.append(runner_up["note"])
        print(f"diagnose: {runner_up['note']}", file=sys.stderr, flush=True)
    with staged_directory(args.out, "diagnosis.json") as stage:  # all files of this run land together, or none
        write_outputs(diag, stage, k_ksv)
    out = Path(args.out)
    paths = {"json": out / "diagnosis.json", "html": out / "report.html", "patch": out / "sim_patch.toml"}
    s = diag.summary
    print(f"effect {s['effect']} on cylinders {s['location']['cylinders']} ({s['location']['direction']}, "
          f"{s['location']['regime']}); held-out gap {1e6 * s['gap_before_rms_m']:.0f} -> {1e6 * s['gap_after_rms_m']:.0f} um "
          f"({s['shrink_pct']:.0f}% shrink, floor {1e6 * s['noise_floor_rms_m']:.0f} um) in {time.perf_counter() - started:.1f} s")
    print(f"wrote {paths['json']}, {paths['html']}, {paths['patch']}")
    return 0


def report_timing(timing, decided_by_coupling: bool, say) -> None:
    """The timing line: a WARNING when the data contradict the ident log, else progress."""
    if timing is None:
        return
    if timing.contradicted:
        print(f"diagnose: WARNING: {timing.describe()}", file=sys.stderr, flush=True)
    else:
        say(("with the platform's coupling: " if decided_by_coupling else "") + timing.describe())


def runner_up_timing(logs, timing, rows, rows_from_ident: bool, cfg, cfg_name: str, say) -> dict | None:
    """The verdict with the other timing convention when the data can hardly tell the two apart (issue 15: the report
    shows what the verdict would be under the runner-up structure when it is close); None otherwise."""
    if timing is None or timing.insisted or timing.source != "inferred" or not timing.barely_apart:
        return None
    other = replace(timing, command_delay_ticks=1 - timing.command_delay_ticks, insisted=True)
    say(f"the two timing conventions are a near tie: diagnosing again with the command {other.command_delay_ticks} "
        "tick(s) late")
    ident, real, holdout = with_timing(list(logs), other)
    if rows_from_ident:
        rows, _ = nominal_source.from_ident_log(ident)
    _, coupling, _ = resolve_structure(ident, [ident, real], other, rows, cfg, cfg_name)
    # each candidate at its first fit: the close ones' polish to convergence is most of a diagnosis's time on a
    # platform, and this second diagnosis only shows whether the other timing would change the verdict
    s = diagnose(ident, [real], holdout, nominal=rows, settings=Settings(progress=False, polish=False, own_rows=False),
                 coupling=coupling).summary
    verdict = {"timing": {"command_delay_ticks": other.command_delay_ticks}, "effect": s["effect"],
               "cylinders": s["location"]["cylinders"], "shrink_pct": s["shrink_pct"]}
    located = s["effect"] not in ("none", "unexplained")
    verdict["note"] = (f"with the runner-up timing (the command {other.command_delay_ticks} tick(s) late) the verdict "
                       f"would be {s['effect']}" + (f" on cylinders {s['location']['cylinders']} ({s['shrink_pct']:.0f} % "
                                                    "held-out shrink)" if located else "")
                       + " (each candidate at its first fit, none fitted on to convergence, beside coupling rows of "
                         "its own or with rebuilt rods)")
    return verdict


def check_identification_run(ident, path: str) -> None:
    """--ident must be the SCM/TSP test signal under P control (a CSV that states no controller is taken as one)."""
    if ident.controller not in ("p", "unknown"):
        signal = ident.metadata.get("signal")
        raise UserError(f"--ident {path}: recorded under the {ident.controller!r} controller"
                        f"{'' if signal else ' with no test signal'}, not an identification run; record one with "
                        "`platformd identify --config C` (the test signal under P control) and give its log")


def check_compatible(logs) -> None:
    first = logs[0]
    for log in logs[1:]:
        if abs(log.rate_hz - first.rate_hz) > 1e-6:
            raise UserError(f"{log.name}: rate {log.rate_hz} Hz differs from {first.name} ({first.rate_hz} Hz)")
        if log.cylinders != first.cylinders:
            raise UserError(f"{log.name}: cylinders {list(log.cylinders)} differ from {first.name} ({list(first.cylinders)})")
