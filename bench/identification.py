"""Identification accuracy and speed: the paper's Table 1 experiment, then all six cylinders of the full simulated platform.

Table 1: models 1-3 (true (wn, zeta) per direction from tables.json) as sim_backend's NominalPlant
(six decoupled cylinders) played through the normal loop (run_offline, P law, Kp 25 V/m, one tick of
command delay) with LVDT noise and 12-bit ADC/DAC quantisation, excited by the configured TSP. Columns: true, the paper's published
estimates, this project's paper method, plain SCM, the default 'oe' estimator; and the paper method
in the paper's own setting (continuous P loop, no delay) to show the reproduction itself.
Platform: `platformd identify` on config/sim.toml (six cylinders, 250 kg), 'oe' estimates against
the sim's calibration [sim.nominal] (Table 3), and the estimation time for the 6 x 2 directions.
Foreign rigs (issue 15): `identify --from-log` on bare CSVs of tests/standin/foreign_rig.py, conventions 0 and
1, independent legs (truth: Table 3) and a coupled platform (timing only: its legs have no Table 3), split by
convention and coupling. Last line: one JSON object.

    python bench/identification.py [--foreign-seeds 3,4]
"""
from __future__ import annotations

import contextlib
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the packages before bench/ (this file would shadow `identification`)

import foreign_rigs  # noqa: E402  (bench/, after the packages)

from identification.estimate import identify_record  # noqa: E402
from identification.from_log import arrays_from_log  # noqa: E402
from identification.rig_signal import build_reference  # noqa: E402
from identification.synthetic import simulate_nominal_rig  # noqa: E402
from rig.config import load_config  # noqa: E402

TABLES = Path("/work/shared/paper/tables.json")
NOISE_M = 5e-5
GOAL_WN_PCT, GOAL_ZETA_PCT = 0.5, 1.0


def table1_models() -> dict:
    if TABLES.exists():
        return json.loads(TABLES.read_text())["table1_models"]
    # transcription of the paper's Table 1 when the shared file is not on this machine
    return {"1": {"true": {"expansion": [14.0, 0.60], "retraction": [14.0, 0.60]}, "paper": {"expansion": [15.0, 0.60], "retraction": [15.0, 0.60]}, "plain_scm": [13.8, 0.50]},
            "2": {"true": {"expansion": [15.0, 0.58], "retraction": [13.0, 0.66]}, "paper": {"expansion": [16.0, 0.60], "retraction": [13.5, 0.65]}, "plain_scm": [14.0, 0.55]},
            "3": {"true": {"expansion": [16.5, 0.65], "retraction": [14.0, 0.72]}, "paper": {"expansion": [16.5, 0.60], "retraction": [14.5, 0.70]}, "plain_scm": [14.6, 0.65]}}


def err_pct(value, true) -> float:
    return 100.0 * (value - true) / true


def run_table1(cfg) -> tuple[list[dict], dict]:
    """Each model on sim_backend.nominal_plant.NominalPlant through the normal loop (run_offline, P law), six cylinders each."""
    from controller.job import run_offline
    from sim_backend.nominal_plant import NominalPlant

    reference = build_reference(cfg, (1, 2, 3, 4, 5, 6))
    ref1 = reference.stroke_m[:, :1]
    t1 = np.arange(len(ref1)) / cfg.controller.rate_hz
    lsb = (cfg.cylinders.lvdt_m_at_full_scale - cfg.cylinders.lvdt_m_at_zero_counts) / 2**cfg.cylinders.adc_bits
    kp = cfg.controller.kp_v_per_m
    rows, worst = [], {}
    quiet_loop_events()
    for name, model in ((k, v) for k, v in table1_models().items() if k.isdigit()):
        true = model["true"]
        print(f"model {name}: identify run on the nominal plant through the loop ...", file=sys.stderr, flush=True)
        plant = NominalPlant(true["expansion"][0], true["expansion"][1], true["retraction"][0], true["retraction"][1],
                             kp, cfg, seed=int(name), noise_std_m=NOISE_M)
        with tempfile.TemporaryDirectory() as tmp, contextlib.redirect_stdout(sys.stderr):
            result = run_offline(cfg, stroke_reference=reference.stroke_m, law="p", log_dir=tmp,
                                 metadata={"signal": "tsp", "scm_period_samples": reference.period_samples,
                                           "scm_main_lead_in_samples": reference.lead_in_samples},
                                 backend_options={"plant": plant})
            arrays = arrays_from_log(result.log_path, cfg, None)
        by_method = {m: identify_record(arrays.t, arrays.ref, arrays.pos, arrays.u, arrays.kp, arrays.delay, m,
                                        arrays.cylinders, arrays.period, arrays.lead_in) for m in ("oe",)}
        # the paper's own setting: continuous P loop without delay (synthetic, identification.synthetic)
        cont, _ = simulate_nominal_rig(ref1, tuple(true["expansion"]), tuple(true["retraction"]), kp, cfg.controller.rate_hz,
                                       1, NOISE_M, lsb, seed=int(name), continuous=True)
        paper_cont = identify_record(t1, ref1, cont, None, kp, 1, "paper", [1], reference.period_samples)[0].paper
        for d in ("expansion", "retraction"):
            wn_t, z_t = true[d]
            per_cyl = {"paper": [(getattr(e.paper, d).wn, getattr(e.paper, d).zeta) for e in by_method["oe"]],
                       "scm": [(e.paper.whole.wn, e.paper.whole.zeta) for e in by_method["oe"]],
                       "oe": [(getattr(e, d).wn, getattr(e, d).zeta) for e in by_method["oe"]]}
            got = {"paper_published": tuple(model["paper"][d]), "scm_published": tuple(model["plain_scm"]),
                   **{k: tuple(np.mean(v, axis=0)) for k, v in per_cyl.items()},
                   "paper_continuous_loop": (getattr(paper_cont, d).wn, getattr(paper_cont, d).zeta)}
            row = {"model": int(name), "direction": d, "true": (wn_t, z_t),
                   "oe_std": (by_method["oe"][0].__getattribute__(d).wn_std, by_method["oe"][0].__getattribute__(d).zeta_std)}
            for key, (wn, z) in got.items():
                row[key] = (wn, z)
                samples = per_cyl.get(key, [(wn, z)])  # worst over the six cylinders, not their mean
                e_wn = max(abs(err_pct(a, wn_t)) for a, _ in samples)
                e_z = max(abs(err_pct(b, z_t)) for _, b in samples)
                w = worst.setdefault(key, [0.0, 0.0])
                w[0], w[1] = max(w[0], e_wn), max(w[1], e_z)
            rows.append(row)
    return rows, worst


def print_table1(rows, worst) -> None:
    keys = ("paper_published", "paper", "scm_published", "scm", "oe", "paper_continuous_loop")
    heads = ("paper (published)", "paper method", "SCM (published)", "plain SCM", "oe (default)", "paper method, cont. loop")
    print("Table 1 on sim_backend.nominal_plant.NominalPlant through the loop (100 Hz P loop, 1 tick delay, LVDT noise 50 um, 12-bit ADC/DAC)")
    print("cells: wn zeta (error % of wn / zeta); our methods: mean over the six cylinders (worst line: worst cylinder)")
    print(f"{'model':<6}{'dir':<11}{'true':>11}" + "".join(f"{h:>29}" for h in heads))
    for r in rows:
        cells = "".join(f"{r[k][0]:6.2f} {r[k][1]:5.3f} ({err_pct(r[k][0], r['true'][0]):+5.1f}/{err_pct(r[k][1], r['true'][1]):+5.1f})".rjust(29)
                        for k in keys)
        print(f"{r['model']:<6}{r['direction']:<11}{r['true'][0]:>6.2f} {r['true'][1]:.2f}" + cells)
    print("worst |error| % (wn, zeta): " + "; ".join(f"{h}: {worst[k][0]:.2f}, {worst[k][1]:.2f}" for k, h in zip(keys, heads)))
    print("oe std (wn, zeta): " + "; ".join(f"m{r['model']} {r['direction'][:3]} {r['oe_std'][0]:.4f}, {r['oe_std'][1]:.5f}" for r in rows))


def quiet_loop_events() -> None:
    """Keep the loop's once-a-second stats events out of the bench table (warnings still show)."""
    import logging

    import structlog

    structlog.configure(wrapper_class=structlog.make_filtering_bound_logger(logging.WARNING))


def run_platform(cfg_path: Path, friction: bool) -> dict:
    """`platformd identify` on the full simulated platform, with the shipped seal friction or without any effect."""
    from controller.identify_job import run_identify
    from rig.config import parse_config

    shipped = load_config(cfg_path)
    overrides = None if friction else {"sim": {"effects": {"friction": {"cylinders": []}}}}
    cfg = parse_config(cfg_path.read_text(), str(cfg_path), overrides)
    assert friction or not cfg.sim.effects.enabled(), "the clean run must have no effect on"
    quiet_loop_events()
    with tempfile.TemporaryDirectory() as tmp, contextlib.redirect_stdout(sys.stderr):
        out = Path(tmp)
        what = "as shipped (seal friction on)" if friction else "without effects"
        print(f"platform {what}: identify run on the full simulated platform (all six cylinders) ...", file=sys.stderr, flush=True)
        run_identify(cfg, (1, 2, 3, 4, 5, 6), out, "oe")
        log = next((out / "log").glob("*.arrows"))
        arrays = arrays_from_log(log, cfg, None)
        timings = []
        for _ in range(3):
            started = time.perf_counter()
            est = identify_record(arrays.t, arrays.ref, arrays.pos, arrays.u, arrays.kp, arrays.delay, "oe",
                                  arrays.cylinders, arrays.period, arrays.lead_in, valid=arrays.valid)
            timings.append(time.perf_counter() - started)
    nominal = shipped.sim.nominal
    per = []
    for e in est:
        i = e.cylinder - 1
        cal = {"expansion": (nominal.expansion_wn_rad_s[i], nominal.expansion_zeta[i]),
               "retraction": (nominal.retraction_wn_rad_s[i], nominal.retraction_zeta[i])}
        per.append({"cylinder": e.cylinder, "fit_rms_m": e.fit_rms_m,
                    **{d: {"wn": getattr(e, d).wn, "zeta": getattr(e, d).zeta, "cal_wn": cal[d][0], "cal_zeta": cal[d][1],
                           "wn_err_pct": err_pct(getattr(e, d).wn, cal[d][0]), "zeta_err_pct": err_pct(getattr(e, d).zeta, cal[d][1])}
                       for d in ("expansion", "retraction")}})
    return {"friction": friction, "cylinders": per, "log_seconds": float(arrays.t[-1] - arrays.t[0]),
            "estimate_s_first": timings[0], "estimate_s_best": min(timings)}


def print_platform(p: dict) -> None:
    what = "as shipped: seal friction on every rod, 20 um LVDT noise" if p["friction"] else "without effects (the calibration condition)"
    print(f"\nFull simulated platform, config/sim.toml {what}; 250 kg, all six cylinders excited together; oe vs [sim.nominal] (Table 3)")
    print(f"{'cyl':<5}{'dir':<11}{'wn':>8}{'cal':>7}{'err%':>8}{'zeta':>8}{'cal':>6}{'err%':>8}{'fit rms mm':>12}")
    for c in p["cylinders"]:
        for d in ("expansion", "retraction"):
            x = c[d]
            print(f"{c['cylinder']:<5}{d:<11}{x['wn']:>8.2f}{x['cal_wn']:>7.1f}{x['wn_err_pct']:>+8.1f}{x['zeta']:>8.3f}"
                  f"{x['cal_zeta']:>6.2f}{x['zeta_err_pct']:>+8.1f}{c['fit_rms_m'] * 1e3:>12.4f}")
    print(f"estimation of 6 cylinders x 2 directions from a {p['log_seconds']:.0f} s log: first of 3 calls {p['estimate_s_first']:.2f} s, "
          f"best of 3 {p['estimate_s_best']:.2f} s (goal < 2 s)")


def platform_summary(p: dict) -> dict:
    errs = [(abs(c[d]["wn_err_pct"]), abs(c[d]["zeta_err_pct"])) for c in p["cylinders"] for d in ("expansion", "retraction")]
    return {"max_abs_err_pct_vs_table3": {"wn": round(max(e[0] for e in errs), 2), "zeta": round(max(e[1] for e in errs), 2)},
            "fit_rms_mm_max": round(max(c["fit_rms_m"] for c in p["cylinders"]) * 1e3, 4)}


def print_foreign(split: dict) -> None:
    print("\nforeign rig stand-in (bare CSVs, timing and coupling not stated; tests/standin/foreign_rig.py):")
    for name, f in split.items():
        print(f"  {name:<28} delay right {f['delay_right']:<6} worst error vs Table 3 {f['ident_worst_err_pct']}")


def main() -> int:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--foreign-seeds", default="3,4", help="seeds of the foreign-rig cases ('' skips them)")
    args = parser.parse_args()
    cfg_path = ROOT / "config" / "sim.toml"
    cfg = load_config(cfg_path)
    rows, worst = run_table1(cfg)
    print_table1(rows, worst)
    clean = run_platform(cfg_path, friction=False)
    print_platform(clean)
    shipped = run_platform(cfg_path, friction=True)
    print_platform(shipped)
    seeds = [int(x) for x in args.foreign_seeds.split(",") if x]
    foreign = foreign_rigs.identification_split(seeds) if seeds else {}
    print_foreign(foreign)
    goal = worst["oe"][0] <= GOAL_WN_PCT and worst["oe"][1] <= GOAL_ZETA_PCT
    slowest = max(clean["estimate_s_first"], shipped["estimate_s_first"])
    summary = {
        "bench": "identification",
        "table1_worst_err_pct": {k: {"wn": round(v[0], 3), "zeta": round(v[1], 3)} for k, v in worst.items()},
        "oe_goal_met": bool(goal),
        "platform_no_effects": platform_summary(clean),
        "platform_shipped_friction": platform_summary(shipped),
        "estimate_6x2_s": round(min(clean["estimate_s_best"], shipped["estimate_s_best"]), 3),
        "estimate_6x2_first_call_s": round(slowest, 3),
        "speed_goal_met": slowest < 2.0,
        "foreign_rigs_by_convention": foreign,
    }
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
