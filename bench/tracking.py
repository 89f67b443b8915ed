"""Benchmark: demo-trajectory tracking on the full simulated platform (250 kg, config/sim.toml effects), SMC vs P and PID baselines."""
import json
import sys
import tempfile

import numpy as np

from controller.job import configure_logging, execute
from controller.trajectory import configured_reference
from rig.config import load_config, merge_tables, config_from_dict


def run(cfg, law: str) -> dict:
    result = execute(cfg, configured_reference(cfg), law=law, realtime=False, status=False, write_log=False)
    s = result.summary
    return {"rms_mm": s["tracking_error_mm"]["rms"], "max_mm": s["tracking_error_mm"]["max"], "final_state": s["final_state"],
            "faults": s["faults"]}


def main() -> None:
    configure_logging("warning")
    path = sys.argv[1] if len(sys.argv) > 1 else "config/sim.toml"
    base = load_config(path)
    overlay = {"payload": {"mass_kg": 250.0}}
    friction = base.raw.get("sim", {}).get("effects", {}).get("friction", {})
    if not friction.get("cylinders"):
        # the bench always runs with seal friction: the mild default of docs/sim.md if the config has none
        overlay["sim"] = {"effects": {"friction": {"cylinders": [1, 2, 3, 4, 5, 6], "coulomb_n": 60.0, "static_n": 90.0,
                                                   "stribeck_velocity_m_per_s": 0.01}}}
    cfg = config_from_dict(merge_tables(base.raw, overlay), base.source)
    effects = sorted(k for k, v in cfg.raw.get("sim", {}).get("effects", {}).items() if isinstance(v, dict) and v.get("cylinders"))
    print(f"effects on: {', '.join(effects) or 'none'}", file=sys.stderr)
    results = {}
    for law in ("smc", "p", "pid"):
        print(f"running {law} ...", file=sys.stderr)
        results[law] = run(cfg, law)
    print(f"{'law':<5}{'':>6}" + "".join(f"{'c' + str(i + 1):>8}" for i in range(6)))
    for law, r in results.items():
        print(f"{law:<5}{'rms':>6}" + "".join(f"{x:8.3f}" for x in r["rms_mm"]))
        print(f"{'':<5}{'max':>6}" + "".join(f"{x:8.3f}" for x in r["max_mm"]))
    smc = results["smc"]
    worst_rms, worst_max = max(smc["rms_mm"]), max(smc["max_mm"])
    ratio_p = max(results["p"]["rms_mm"]) / worst_rms
    ratio_pid = max(results["pid"]["rms_mm"]) / worst_rms
    print(f"SMC worst rms {worst_rms:.3f} mm (goal <= 0.5), worst max {worst_max:.3f} mm (goal <= 1.5); "
          f"P/SMC rms ratio {ratio_p:.2f}, PID/SMC {ratio_pid:.2f}")
    print(json.dumps({"config": path, "payload_kg": 250.0, "effects": effects, "smc_rms_mm": smc["rms_mm"], "smc_max_mm": smc["max_mm"],
                      "smc_worst_rms_mm": worst_rms, "smc_worst_max_mm": worst_max,
                      "p_worst_rms_mm": max(results["p"]["rms_mm"]), "pid_worst_rms_mm": max(results["pid"]["rms_mm"]),
                      "p_over_smc_rms": round(ratio_p, 3), "pid_over_smc_rms": round(ratio_pid, 3),
                      "goal_met": worst_rms <= 0.5 and worst_max <= 1.5,
                      "final_states": {k: v["final_state"] for k, v in results.items()}}))


if __name__ == "__main__":
    main()
