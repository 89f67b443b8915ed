"""Where the coupled model's limit lies: the nominal refit's window error on clean rig stand-ins, against an oracle pull.

On a clean coupled platform the diagnosis' refit leaves more than the noise floor on every leg (issue 15: the coupled
median shrink stays short of 70 % because small one-leg effects sit on that excess). This bench splits it: per leg, the
window noise floor, the engine's refit error (fit and held-out windows) with the pull it estimates from the logs, and the
same refit with an oracle pull: what makes each leg's own refit law exact on its measured (smoothed) motion, so the
windows then carry only the integration's and the start states' error. Cases: the coupled stand-in with exact sensors
(no noise, 24 bits), once with each leg's retraction law equal to its expansion law, and with its own sensors (20 um,
12 bits); independent legs with its own sensors for reference. The gap between the refit and the oracle is what a
better pull estimate could win. The oracle holds each tick's direction as the measured velocity gives it, so where a
leg switches between its two laws inside a tick the oracle itself is off: on equal laws its excess over the floor is
the windows' own. Medians over the legs, um. The last line is one JSON object.

    python bench/coupled_limit.py [--seed 3008] [--convention 0]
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
sys.path[0:0] = [str(ROOT), str(ROOT / "tests" / "standin")]

import foreign_rig as fr  # noqa: E402
import controller.commands.diagnose as diagnose_command  # noqa: E402
from controller.cli import main as platformd  # noqa: E402
from identification.diagnosis.coupling import mean_tick_acceleration, mean_tick_velocity  # noqa: E402
from identification.diagnosis.engine import rms as window_rms  # noqa: E402
from identification.diagnosis.model import MID_STROKE_M  # noqa: E402

EXACT = dict(noise_m=0.0, adc_bits=24)
# the same platform with each leg's retraction law made its expansion law: no switch between two laws at reversals
EQUAL_LAWS = tuple((expanding, expanding) for expanding, _ in fr.TABLE3)
CASES = {"coupled_equal_laws_exact_sensors": dict(coupled=True, laws=EQUAL_LAWS, **EXACT),
         "coupled_exact_sensors": dict(coupled=True, **EXACT),
         "coupled": dict(coupled=True),
         "independent": dict(coupled=False)}


def diagnosis_of(rig: fr.StandIn, seed: int):
    """diagnose on the stand-in's bare CSVs, as a user runs it; the engine's Diagnosis object is kept."""
    kept = []
    engine_diagnose = diagnose_command.diagnose

    def keeping(*args, **kwargs):
        diag = engine_diagnose(*args, **kwargs)
        kept.append(diag)
        return diag

    diagnose_command.diagnose = keeping
    try:
        with tempfile.TemporaryDirectory() as tmp, contextlib.redirect_stderr(io.StringIO()), \
                contextlib.redirect_stdout(io.StringIO()):
            tmp = Path(tmp)
            for name, run in fr.diagnosis_logs(rig, seed).items():
                fr.write_csv(tmp / f"{name}.csv", run)
            code = platformd(["diagnose", "--ident", str(tmp / "ident.csv"), "--real", str(tmp / "real.csv"),
                              "--holdout", str(tmp / "hold.csv"), "--out", str(tmp / "diag"), "--quiet"])
    finally:
        diagnose_command.diagnose = engine_diagnose
    if code != 0 or not kept:
        raise SystemExit(f"coupled_limit: diagnose failed (exit {code})")
    return kept[0]


def oracle_pull(logs, theta: np.ndarray) -> np.ndarray:
    """(C, Ntot) the pull that makes every leg's own refit law reproduce its measured mean-tick acceleration."""
    out = []
    for log in logs:
        acc, vel, u = mean_tick_acceleration(log.pos, log.dt), mean_tick_velocity(log.pos, log.dt), log.applied_u()
        expanding = (vel > 1e-3) | ((np.abs(vel) <= 1e-3) & (u >= 0))
        gain = np.where(expanding, theta[:, 0:1], theta[:, 1:2])
        damping = np.where(expanding, theta[:, 2:3], theta[:, 3:4])
        null_gain = 0.5 * (theta[:, 0:1] + theta[:, 1:2])
        own = gain * u - damping * vel + null_gain * (theta[:, 4:5] + theta[:, 5:6] * (log.pos - MID_STROKE_M))
        out.append(own - acc)
    return np.concatenate(out, axis=1)


def measure(name: str, seed: int, convention: int) -> dict:
    spec = dict(CASES[name])
    rig = fr.StandIn(convention=convention, seed=seed, **spec)
    started = time.perf_counter()
    diag = diagnosis_of(rig, seed)
    theta = diag.refit.theta.copy()
    coupled = bool(np.any(diag.coupling.rho))
    figures = {"floor": diag.noise_floor if diag.noise_floor is not None else diag.floor,
               "refit_fit": diag.refit.rms, "refit_held": diag.holdout["refit"]}
    if coupled:
        theta[:, 6] = 1.0  # the oracle is the whole pull, at its own scale
        for part, ws, logs in (("fit", diag.windows_fit, diag.fit_logs), ("held", diag.windows_holdout, diag.holdout_logs)):
            figures[f"oracle_{part}"] = window_rms(dataclasses.replace(ws, pull=oracle_pull(logs, theta)), theta, None)
    row = {key: round(1e6 * float(np.median(value)), 1) for key, value in figures.items()}
    row["per_leg_um"] = {key: [round(1e6 * float(v)) for v in value] for key, value in figures.items()}
    row["effect"] = diag.effect
    row["seconds"] = round(time.perf_counter() - started, 1)
    return row


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=3008)
    parser.add_argument("--convention", type=int, choices=(0, 1), default=0)
    args = parser.parse_args()
    out = {"bench": "coupled_limit", "seed": args.seed, "convention": args.convention}
    for i, name in enumerate(CASES):
        print(f"[{i + 1}/{len(CASES)}] {name}: diagnosing the clean stand-in ...", file=sys.stderr, flush=True)
        row = measure(name, args.seed, args.convention)
        out[name] = row
        legs = row.pop("per_leg_um")
        print(f"    {name:<22} floor {row['floor']:6.1f}  refit fit {row['refit_fit']:6.1f} held {row['refit_held']:6.1f}"
              + (f"  oracle pull fit {row['oracle_fit']:6.1f} held {row['oracle_held']:6.1f}" if "oracle_fit" in row else "")
              + f"  um (medians; answered {row['effect']}, {row['seconds']} s)", file=sys.stderr, flush=True)
        for key, values in legs.items():
            print(f"      {key:<11} per leg {values}", file=sys.stderr, flush=True)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
