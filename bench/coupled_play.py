"""How close the rebuilt rods come to the true ones when sensor play sits on a coupled platform (issue 15).

Sensor play is in the reading, not in the rod the platform moves with; the regression that estimates the coupling
and the windows' pull of the other legs read the played strokes. Before played_rods, the coupled stand-ins of
bench/foreign_rigs.py with play on one or two legs answered `unexplained`: the refit left 0.4-1.5 mm on every leg.
Per case this bench prints the diagnosis' verdict (with its rebuilt rods) and, for the fit windows, the nominal
refit error per leg and the backlash candidate's fit (error and widths) with the coupling re-estimated and the
pull taken from:
  - sensed: the logs as read (what diagnose did before played_rods);
  - rods_rebuilt: the played legs' rods rebuilt from their readings at the true widths (forms.backlash.rebuilt_rods);
  - rods_true: the stand-in's own rod strokes (the limit a rebuilding could reach).
The windows' targets stay the readings. What rods_rebuilt leaves above rods_true is mostly the rod's hidden motion
inside the play (turning back before it reaches the other side leaves the reading still, and the rebuilt
parabola is only a guess at its shape). The last line is one JSON object.

    python bench/coupled_play.py [--cases 4007,4016]
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[0:0] = [str(ROOT), str(ROOT / "tests" / "standin")]
sys.path.append(str(ROOT / "bench"))  # after the packages: bench/identification.py would shadow one

import foreign_rig as fr  # noqa: E402
from coupled_limit import diagnosis_of  # noqa: E402
from identification.diagnosis.coupling import for_logs  # noqa: E402
from identification.diagnosis.coupling_fit import coupling_estimate  # noqa: E402
from identification.diagnosis.engine import HELD_ALWAYS, Settings, structure_start  # noqa: E402
from identification.diagnosis.fit import fit  # noqa: E402
from identification.diagnosis.forms.backlash import rebuilt_rods  # noqa: E402
from identification.diagnosis.model import CANDIDATES, N_NOM  # noqa: E402
from identification.diagnosis.played_rods import cut, reading_steps  # noqa: E402

# bench/foreign_rigs.py's coupled backlash cases at --seeds 4: seed 4000 + 7 (convention 0), 4000 + 16 (convention 1)
CASES = (4007, 4016)
FIRST_OF_CONVENTION_1 = 9  # foreign_rigs' coupled plan: the nine effects under convention 0, then under 1


def aligned(log, strokes: np.ndarray, readings: np.ndarray) -> np.ndarray:
    """The part of a run's (N, C) strokes that lines up with a diagnosis log (its ticks may start later)."""
    n = log.pos.shape[1]
    for offset in range(readings.shape[0] - n + 1):
        if np.array_equal(readings[offset:offset + n].T, log.pos):
            return strokes[offset:offset + n].T
    raise SystemExit("coupled_play: a diagnosis log does not line up with the stand-in's run")


def refit_with_pull_from(diag, pull_logs, settings: Settings) -> dict:
    """The coupling re-estimated from pull_logs, the fit windows' pull from them (targets: the readings); the nominal
    refit and the backlash candidate in those windows."""
    pattern = for_logs(diag.fit_logs[0])
    coupling, _, _ = coupling_estimate(pull_logs, pattern, own_effects=True)
    windows = cut(diag.fit_logs, pull_logs, diag.windows_fit.horizon, diag_stride(diag), coupling,
                  diag.windows_fit.direction_rule)
    refit = fit(windows, structure_start(coupling, windows.n_cyl), None, settings.iterations, held=HELD_ALWAYS)
    play = fit(windows, refit.theta, CANDIDATES["backlash"], settings.iterations, held=HELD_ALWAYS)
    return figures(refit.rms, play.rms, play.theta[:, N_NOM])


def diag_stride(diag) -> int:
    return max(1, int(round(Settings().fit_stride_s / diag.fit_logs[0].dt)))


def figures(refit_rms, play_rms, widths) -> dict:
    return {"refit_um": [round(1e6 * float(v)) for v in refit_rms], "backlash_um": [round(1e6 * float(v)) for v in play_rms],
            "widths_mm": [round(1e3 * float(v), 3) for v in widths]}


def measure(seed: int) -> dict:
    convention = 0 if seed % 1000 < FIRST_OF_CONVENTION_1 else 1
    effects, legs = fr.hidden_effect("backlash", np.random.default_rng(seed))
    rig = fr.StandIn(convention=convention, coupled=True, effects=effects, seed=seed)
    started, settings = time.perf_counter(), Settings()
    diag = diagnosis_of(rig, seed)
    runs = fr.diagnosis_logs(rig, seed)  # the same runs again (same seeds), with the rods
    by_name = {f"{name}.csv": run for name, run in runs.items()}
    steps = reading_steps(diag.fit_logs)
    played = [leg - 1 for leg in legs]
    true_logs, rebuilt_logs = [], []
    for log in diag.fit_logs:
        run = by_name[log.name]
        rods = aligned(log, run["rod"], run["pos"])
        true_pos, rebuilt_pos = log.pos.copy(), log.pos.copy()
        for leg in played:
            true_pos[leg] = rods[leg]
            rebuilt_pos[leg] = rebuilt_rods(log.pos[leg], effects.play_m[leg], float(steps[leg]))
        true_logs.append(dataclasses.replace(log, pos=true_pos))
        rebuilt_logs.append(dataclasses.replace(log, pos=rebuilt_pos))
    row = {"convention": convention, "legs": legs, "widths_mm": [round(1e3 * float(effects.play_m[leg]), 3) for leg in played],
           "answered": diag.effect, "answered_cylinders": diag.cylinders,
           "answered_widths_mm": [round(1e3 * float(v), 3) for v in diag.fits["backlash"].theta[:, N_NOM]],
           "sensed": refit_with_pull_from(diag, diag.fit_logs, settings),
           "rods_rebuilt": refit_with_pull_from(diag, rebuilt_logs, settings),
           "rods_true": refit_with_pull_from(diag, true_logs, settings)}
    row["seconds"] = round(time.perf_counter() - started, 1)
    return row


def clean_median(values: list[int], played: list[int]) -> float:
    return float(np.median([v for leg, v in enumerate(values, start=1) if leg not in played]))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", default=",".join(str(c) for c in CASES), help="stand-in seeds (foreign_rigs' case seeds)")
    args = parser.parse_args()
    seeds = [int(s) for s in args.cases.split(",")]
    out = {"bench": "coupled_play"}
    for i, seed in enumerate(seeds):
        print(f"[{i + 1}/{len(seeds)}] case {seed}: diagnosing, then refitting with the rods rebuilt and true ...",
              file=sys.stderr, flush=True)
        row = measure(seed)
        for view in ("sensed", "rods_rebuilt", "rods_true"):
            row[view]["clean_legs_median_um"] = clean_median(row[view]["refit_um"], row["legs"])
            print(f"    {view:<13} refit {row[view]['refit_um']}  backlash {row[view]['backlash_um']}  widths "
                  f"{row[view]['widths_mm']} mm (true {row['widths_mm']} on legs {row['legs']})", file=sys.stderr, flush=True)
        out[str(seed)] = row
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
