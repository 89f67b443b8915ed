"""Identify-as-a-job: play the configured test signal under P control through the normal loop, then estimate from its run log."""
from __future__ import annotations

import sys
import time
from pathlib import Path

from controller.job import RunResult, run_offline
from identification.from_log import identify_from_log, progress
from identification.rig_signal import build_reference
from rig.config import RigConfig
from rig.errors import RuntimeFault


class IdentifyInterrupted(Exception):
    """The test signal was stopped by a signal (SIGINT/SIGTERM) before it was played out: nothing was estimated."""

    exit_code = 130


def run_identify(cfg: RigConfig, cylinders: tuple[int, ...], out: Path, method: str, results_dir: Path | None = None) -> dict:
    """Play the test signal under P control on the configured backend (run log in out/log), then estimate from
    the run log into results_dir (default out; the command stages the results there and moves them in whole)."""
    reference = build_reference(cfg, cylinders)
    warn_fewer_than_six(cylinders)
    realtime = cfg.boards.transport != "sim"
    seconds = len(reference.stroke_m) / cfg.controller.rate_hz
    progress(f"playing the test signal on cylinders {','.join(map(str, cylinders))}: {reference.periods} periods of "
             f"{reference.period_samples} samples, {seconds:.0f} s of reference ({'real time' if realtime else 'as fast as the sim runs'})")
    metadata = {"signal": cfg.identification.signal, "scm_period_samples": reference.period_samples,
                "scm_main_lead_in_samples": reference.lead_in_samples, "identify_cylinders": list(cylinders)}
    started = time.perf_counter()
    result = run_offline(cfg, stroke_reference=reference.stroke_m, law="p", log_dir=str(out / "log"), metadata=metadata,
                         realtime=realtime, status=realtime)
    progress(f"run finished in {time.perf_counter() - started:.1f} s, log {result.log_path}")
    check_played_out(result, cfg.controller.rate_hz, seconds, out)
    return identify_from_log(result.log_path, results_dir or out, cfg, method, cylinders)


def fewer_than_six_warning(cylinders: tuple[int, ...]) -> str:
    """The warning for a run that moves some legs while the others hold ("" with all six: the heave the SMC design wants)."""
    if len(set(cylinders)) >= 6:
        return ""
    legs = ",".join(map(str, cylinders))
    return (f"identify: WARNING: cylinders {legs} move while the other {6 - len(set(cylinders))} hold. A leg moved alone also "
            "feels the platform's other modes through the top plate (on the paper's rig wn came out about 9.3 rad/s for "
            "one leg alone against 15 rad/s measured in heave with all six). The wn and zeta identified here describe "
            "each leg with the others holding, its test-stand behaviour, not the per-leg model of the SMC design "
            "(Eqs. 21, 25, `platformd gains`): for the SMC gains identify all six in heave (--cylinders 1,2,3,4,5,6, the "
            "default); use this result only for that leg's test-stand behaviour.")


def warn_fewer_than_six(cylinders: tuple[int, ...]) -> None:
    """Print fewer_than_six_warning once on stderr (before any motion), nothing with all six."""
    message = fewer_than_six_warning(cylinders)
    if message:
        print(message, file=sys.stderr, flush=True)


def check_played_out(result: RunResult, rate_hz: float, seconds: float, out: Path) -> None:
    """Raise IdentifyInterrupted when a signal stopped the run, RuntimeFault when it faulted; nothing is estimated then."""
    stopped = [t for t in result.summary.get("transitions", []) if t["cause"] == "signal"]
    if stopped:
        played = stopped[0]["tick"] / rate_hz
        raise IdentifyInterrupted(f"identify interrupted by a signal after {played:.1f} s of the run (test signal "
                                  f"{seconds:.0f} s): nothing estimated, no identification.json written to {out}; "
                                  f"the interrupted run's log is kept: {result.log_path}")
    if result.exit_code != 0:
        faults = "; ".join(str(f) for f in result.summary.get("faults", [])) or result.summary.get("final_state", "?")
        raise RuntimeFault(f"identify run ended in FAULT ({faults}); log: {result.log_path}")
