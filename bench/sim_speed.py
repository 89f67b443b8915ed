"""Speed of the simulated plants: real-time factor of the full plant (all effects, 1 kHz step) and the nominal model.

Each plant runs the delayed P loop of docs/timing.md through the Plant interface (set_dac_counts /
advance(1/rate) / adc_counts) on a multisine reference; the real-time factor is simulated seconds per
wall second. Also timed: simulate_nominal (the vectorised helper identification and diagnosis call).
Goals (issue 3): full plant >= 100x, nominal >= 2000x. Last line: one JSON object.
"""
from __future__ import annotations

import json
import os
import sys
import time

import numpy as np

from rig.config import RigConfig
from sim_backend.effects import NAMES
from sim_backend.jit import njit
from sim_backend.nominal_plant import NominalPlant, simulate_nominal
from sim_backend.plant import Plant

SIM_SECONDS = 10.0
REPEATS = 3  # the machine is shared: the best of a few runs is the plant, the rest is other load
RATE_HZ = 100.0


def all_effects_config() -> RigConfig:
    effects = {name: {"cylinders": [1, 2, 3, 4, 5, 6]} for name in NAMES}
    return RigConfig.model_validate({"sim": {"dt_s": 0.001, "seed": 1, "effects": effects, "sensor": {"noise_std_m": 5e-5}}})


def reference(n: int) -> np.ndarray:
    t = np.arange(n) / RATE_HZ
    phases = np.arange(6)[:, None] * 0.7
    return (0.15 + 0.01 * np.sin(2 * np.pi * 0.4 * t + phases) + 0.004 * np.sin(2 * np.pi * 1.7 * t + 2 * phases)).T


@njit
def p_command(ref, counts, m_at_zero, m_per_count, kp, v_at_zero, v_per_count, dac_full, out):
    """The harness's controller: DAC counts of u = Kp (ref - pos), kept cheap so the plant dominates."""
    for i in range(6):
        volts = kp * (ref[i] - (m_at_zero + counts[i] * m_per_count))
        out[i] = int(min(max(np.rint((volts - v_at_zero) / v_per_count), 0.0), float(dac_full)))


def run_loop(plant, seconds: float, kp: float = 25.0) -> tuple[float, float, np.ndarray]:
    """Wall and CPU time of `seconds` of the P loop, and the ADC counts it produced."""
    n = int(round(seconds * RATE_HZ))
    ref = reference(n)
    cal = plant.cal
    counts = np.empty((n, 6), dtype=np.int64)
    u_prev = cal.volts_to_counts(np.zeros(6))
    u_next = u_prev.copy()
    args = (cal.m_at_zero, cal.m_per_count, kp, cal.v_at_zero, cal.v_per_count, cal.dac_full_scale)
    p_command(ref[0], u_prev, *args, u_next)
    plant.warm_up()
    cpu0 = time.process_time()
    start = time.perf_counter()
    for k in range(n):
        counts[k] = plant.adc_counts()
        plant.set_dac_counts(u_prev)
        p_command(ref[k], counts[k], *args, u_next)
        u_prev, u_next = u_next, u_prev
        plant.advance(1.0 / RATE_HZ)
    return time.perf_counter() - start, time.process_time() - cpu0, counts


def time_simulate_nominal(samples: int = 200_000) -> float:
    u = np.sin(np.arange(samples) * 0.05)
    simulate_nominal(15.4, 0.7, 13.2, 0.8, 25.0, u[:10], 0.01)
    start = time.perf_counter()
    simulate_nominal(15.4, 0.7, 13.2, 0.8, 25.0, u, 0.01)
    return samples / RATE_HZ / (time.perf_counter() - start)


def main() -> int:
    rows = []
    cfg_all = all_effects_config()
    cases = [("full plant, all effects", lambda: Plant(cfg_all), 100.0),
             ("full plant, no effects", lambda: Plant(RigConfig()), None),
             ("nominal model", lambda: NominalPlant.from_config(RigConfig(), seed=1), 2000.0)]
    results = {}
    for name, factory, goal in cases:
        print(f"timing {name} ({REPEATS} x {SIM_SECONDS:.0f} s simulated)...", file=sys.stderr)
        walls, cpus = [], []
        for _ in range(REPEATS):
            wall, cpu, counts = run_loop(factory(), SIM_SECONDS)
            walls.append(wall)
            cpus.append(cpu)
        wall, cpu = min(walls), min(cpus)
        _, _, again = run_loop(factory(), 2.0)
        deterministic = bool(np.array_equal(counts[: len(again)], again))
        rtf = SIM_SECONDS / wall
        rows.append((name, wall, rtf, SIM_SECONDS / cpu, goal, deterministic))
        results[name] = rtf
        results[name + " cpu"] = SIM_SECONDS / cpu
        results[name + " deterministic"] = deterministic
    helper_rtf = time_simulate_nominal()
    substeps = Plant(cfg_all).substeps
    print(f"\nfull plant: RK4 step {1e3 * cfg_all.sim.dt_s / substeps:.3f} ms; P loop at {RATE_HZ:.0f} Hz through the Plant interface\n")
    load = os.getloadavg()[0]
    print(f"best of {REPEATS} runs of {SIM_SECONDS:.0f} s simulated each; load average {load:.1f} on {os.cpu_count()} CPUs")
    print("(realtime x = simulated s per wall s; 'cpu' = per CPU second of this process, what an idle machine gives)\n")
    print(f"{'plant':28s} {'wall s':>8s} {'realtime x':>11s} {'cpu x':>7s} {'goal':>6s} {'met':>4s} {'same seed, same counts':>23s}")
    for name, wall, rtf, cpu_rtf, goal, det in rows:
        met = "-" if goal is None else ("yes" if rtf >= goal else "NO")
        print(f"{name:28s} {wall:8.3f} {rtf:11.0f} {cpu_rtf:7.0f} {'' if goal is None else f'{goal:.0f}':>6s} {met:>4s} {str(det):>23s}")
    print(f"{'simulate_nominal (1 cyl)':28s} {'':8s} {helper_rtf:11.0f}")
    summary = {
        "realtime_factor": round(results["full plant, all effects"], 1),
        "realtime_factor_full_no_effects": round(results["full plant, no effects"], 1),
        "realtime_factor_nominal": round(results["nominal model"], 1),
        "realtime_factor_cpu": round(results["full plant, all effects cpu"], 1),
        "realtime_factor_nominal_cpu": round(results["nominal model cpu"], 1),
        "load_average": round(load, 2),
        "realtime_factor_simulate_nominal_one_cylinder": round(helper_rtf, 1),
        "internal_step_s": cfg_all.sim.dt_s / substeps,
        "goal_full": 100, "goal_nominal": 2000,
        "deterministic": all(r[5] for r in rows),
        "sim_seconds": SIM_SECONDS, "repeats": REPEATS,
    }
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
