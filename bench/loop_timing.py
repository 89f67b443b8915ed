"""Benchmark: tick compute time (core step + IK + frame encode/decode) and wake-up jitter of the live loop with the log writer on."""
import gc
import json
import statistics
import sys
import tempfile
import time

import numpy as np

from controller.tick import ControlCore
from controller.job import configure_logging, execute
from controller.trajectory import configured_reference
from hal import protocol
from hal.backend import Feedback
from rig.calibration import Calibration
from rig import kinematics as kin
from rig.config import parse_config


def tick_compute(samples: int = 20000) -> dict:
    """One tick's host work without I/O: decode 3 replies, supervisor + SMC, one-pose IK, encode 3 commands."""
    cfg = parse_config("")
    ref = configured_reference(cfg)
    core = ControlCore(cfg, ref, "smc")
    cal = Calibration(cfg.cylinders)
    geom = kin.Geometry.from_config(cfg)
    decoder = protocol.FrameDecoder()
    replies = b"".join(protocol.encode_frame(b, protocol.MsgType.FEEDBACK, {"seq": 1, "adc0": 2100, "adc1": 2101, "dio_in": 4,
                                                                             "status": 0, "time_100us": 7}) for b in (1, 2, 3))
    times = np.empty(samples)
    n_ref = ref.n_ticks
    gc.collect()
    gc.freeze()
    gc.disable()  # as in the live loop (controller.realtime.FrozenGc)
    for k in range(samples):
        start = time.perf_counter_ns()
        msgs = decoder.feed(replies)
        adc = np.array([m.values[key] for m in msgs for key in ("adc0", "adc1")])
        fb = Feedback(cal.counts_to_m(adc), adc, np.zeros(6, dtype=np.int64), np.full(3, 4, dtype=np.uint8), np.zeros(3, dtype=np.int64),
                      np.ones(3, dtype=np.int64), np.zeros(3, dtype=np.int64), np.zeros(3, dtype=np.int64))
        cmd = core.step(k % n_ref + (1 if k >= n_ref else 0), fb)
        kin.inverse(geom, ref.pose[k % n_ref])
        counts = cal.volts_to_counts(cmd.valve_v)
        for b in range(3):
            protocol.encode_frame(b + 1, protocol.MsgType.COMMAND, {"seq": k & 255, "dac0": int(counts[2 * b]),
                                                                   "dac1": int(counts[2 * b + 1]), "dio_out": int(cmd.dio_out[b])})
        times[k] = (time.perf_counter_ns() - start) / 1000
        if core.state.name in ("SAFE", "FAULT"):
            core = ControlCore(cfg, ref, "smc")
    gc.enable()
    gc.unfreeze()
    p50, p99 = np.percentile(times, [50, 99])
    return {"p50": round(float(p50), 1), "p99": round(float(p99), 1), "max": round(float(times.max()), 1)}


def live_run(rate_hz: float, seconds: float) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        cfg = parse_config(f"[controller]\nrate_hz = {rate_hz}\n[trajectory]\nduration_s = {seconds}\n[logging]\ndir = '{tmp}'\nlevel = 'warning'\n")
        result = execute(cfg, configured_reference(cfg), realtime=True, status=False)
    s = result.summary
    return {"ticks": s["ticks"], "overruns": s["overruns"], "jitter_us": s["jitter_us"], "tick_compute_us": s["tick_compute_us"],
            "final_state": s["final_state"]}


def main() -> None:
    configure_logging("warning")
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 10.0
    print("tick compute (no I/O) ...", file=sys.stderr)
    compute = tick_compute()
    print(f"live 100 Hz sim run, {seconds:.0f} s, log writer on ...", file=sys.stderr)
    live100 = live_run(100, seconds)
    print("live 1 kHz sim run, 5 s ...", file=sys.stderr)
    live1k = live_run(1000, 5.0)
    print(f"{'figure':<44}{'p50':>9}{'p99':>9}{'max':>9}  goal")
    print(f"{'tick compute, us (decode+SMC+IK+encode)':<44}{compute['p50']:>9}{compute['p99']:>9}{compute['max']:>9}  p99 <= 300")
    print(f"{'100 Hz wake lateness, us':<44}{live100['jitter_us']['p50']:>9}{live100['jitter_us']['p99']:>9}{live100['jitter_us']['max']:>9}  p99 <= 1000")
    print(f"{'100 Hz tick incl. sim plant step, us':<44}{live100['tick_compute_us']['p50']:>9}{live100['tick_compute_us']['p99']:>9}{live100['tick_compute_us']['max']:>9}")
    print(f"100 Hz overruns {live100['overruns']} of {live100['ticks']} ticks; 1 kHz overruns {live1k['overruns']} of {live1k['ticks']} ticks")
    print(json.dumps({"tick_compute_us": compute, "jitter_100hz_us": live100["jitter_us"], "overruns_100hz": live100["overruns"],
                      "ticks_100hz": live100["ticks"], "overruns_1khz": live1k["overruns"], "ticks_1khz": live1k["ticks"],
                      "jitter_1khz_us": live1k["jitter_us"], "compute_goal_met": compute["p99"] <= 300,
                      "jitter_goal_met": live100["jitter_us"]["p99"] <= 1000}))


if __name__ == "__main__":
    main()
