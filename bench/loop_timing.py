"""Benchmark: tick compute time (core step + IK + frame encode/decode) and wake-up jitter of the live loop with the log writer on,
without and with the console's telemetry attached (a receiver in another process reading every row)."""
import gc
import json
import multiprocessing
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from controller.tick import ControlCore
from controller.job import configure_logging, execute
from controller.trajectory import configured_reference
from hal import protocol
from hal.backend import Feedback
from rig.calibration import Calibration
from rig import kinematics as kin
from rig.config import load_config, parse_config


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


def _summary_figures(s: dict) -> dict:
    return {"ticks": s["ticks"], "overruns": s["overruns"], "jitter_us": s["jitter_us"], "tick_compute_us": s["tick_compute_us"],
            "exchange_us": s["exchange_us"], "control_us": s["control_us"], "final_state": s["final_state"]}


def _config_text(rate_hz: float, seconds: float, log_dir: str) -> str:
    return f"[controller]\nrate_hz = {rate_hz}\n[trajectory]\nduration_s = {seconds}\n[logging]\ndir = '{log_dir}'\nlevel = 'warning'\n"


def live_run(rate_hz: float, seconds: float) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        cfg = parse_config(_config_text(rate_hz, seconds, tmp))
        result = execute(cfg, configured_reference(cfg), realtime=True, status=False)
    return _summary_figures(result.summary)


def _receiver(config_path: str, ready, done, out) -> None:
    """The console's side in its own process: bind console.sock before the job starts, attach once its job.json is
    there, then read every 5 ms (the rows from the job's shared ring, the status datagrams from console.sock)."""
    from controller.telemetry import ConsoleLink

    link = ConsoleLink(config_path)
    link.bind()
    ready.set()
    rows = statuses = 0
    last_tick = -1.0
    while not done.is_set():
        time.sleep(0.005)
        if link.job is None:  # the job's rows are read from its shared ring once its job.json is there
            link.job = link.read_job()
        for kind, payload in link.receive():
            if kind == "R":
                rows += 1
                last_tick = float(payload[1])
            else:
                statuses += 1
    link.close()
    out.put({"rows": rows, "statuses": statuses, "last_tick": last_tick, "missed": link.missed_rows})


def attached_run(rate_hz: float, seconds: float) -> dict:
    """The same live run published through controller.telemetry, with a receiver process reading the rows."""
    previous = os.environ.get("XDG_RUNTIME_DIR")
    with tempfile.TemporaryDirectory(prefix="lt", dir="/tmp") as tmp:
        os.environ["XDG_RUNTIME_DIR"] = tmp  # the endpoint goes away with the run (the receiver inherits it)
        try:
            result, received = _published_run(Path(tmp), rate_hz, seconds)
        finally:
            if previous is None:
                os.environ.pop("XDG_RUNTIME_DIR", None)
            else:
                os.environ["XDG_RUNTIME_DIR"] = previous
    figures = _summary_figures(result.summary)
    tele = result.summary.get("telemetry", {})
    figures.update(sent_rows=tele.get("sent_rows"), dropped_rows=received["missed"], received_rows=received["rows"],
                   received_status=received["statuses"])
    return figures


def _published_run(tmp: Path, rate_hz: float, seconds: float):
    path = tmp / "rig.toml"
    path.write_text(_config_text(rate_hz, seconds, str(tmp)))
    ctx = multiprocessing.get_context("spawn")
    ready, done, out = ctx.Event(), ctx.Event(), ctx.Queue()
    receiver = ctx.Process(target=_receiver, args=(str(path), ready, done, out), daemon=True)
    receiver.start()
    if not ready.wait(60):
        raise RuntimeError("the telemetry receiver did not start")
    cfg = load_config(path)
    try:
        result = execute(cfg, configured_reference(cfg), realtime=True, status=False, publish=True)
    finally:
        time.sleep(0.2)  # the last datagrams in flight
        done.set()
        received = out.get(timeout=30)
        receiver.join(10)
    return result, received


ROUNDS = 3  # detached and attached runs alternate, so a change of the machine's load hits both cases alike
COMPARED = (("control_us", "p50"), ("control_us", "p99"), ("exchange_us", "p50"), ("exchange_us", "p99"),
            ("jitter_us", "p50"), ("jitter_us", "p99"))


def console_comparison(seconds: float, rounds: int = ROUNDS) -> dict:
    """The 100 Hz sim job detached and attached, alternating, `rounds` times: per figure the median over the
    rounds and the spread (max - min) of the detached runs, the noise a difference has to stand out of."""
    runs = {"detached": [], "attached": []}
    for k in range(rounds):
        print(f"console comparison, round {k + 1} of {rounds}: {seconds:.0f} s detached, {seconds:.0f} s attached ...", file=sys.stderr)
        runs["detached"].append(live_run(100, seconds))
        runs["attached"].append(attached_run(100, seconds))
    out = {}
    for case, figures in runs.items():
        out[case] = {f"{key}_{p}": round(float(np.median([f[key][p] for f in figures])), 1) for key, p in COMPARED}
        out[case]["overruns"] = sum(f["overruns"] for f in figures)
        out[case]["ticks"] = sum(f["ticks"] for f in figures)
    out["detached_spread"] = {f"{key}_{p}": round(float(np.ptp([f[key][p] for f in runs["detached"]])), 1) for key, p in COMPARED}
    for key in ("sent_rows", "dropped_rows", "received_rows"):
        out["attached"][key] = sum(f[key] for f in runs["attached"])
    out["rounds"], out["seconds_per_run"] = rounds, seconds
    return out


def print_console_comparison(c: dict) -> None:
    print(f"100 Hz sim job, {c['rounds']} x {c['seconds_per_run']:.0f} s each   {'detached':>10}{'attached':>10}{'noise':>10}  goal")
    for key, p in COMPARED:
        name = f"{key}_{p}"
        goal = "  p99 <= 300 (attached)" if name == "control_us_p99" else ""
        print(f"{name + ' (median of rounds)':<40}{c['detached'][name]:>10}{c['attached'][name]:>10}{c['detached_spread'][name]:>10}{goal}")
    d, a = c["detached"], c["attached"]
    print(f"{'overruns / ticks':<40}{d['overruns']}/{d['ticks']:<6}  {a['overruns']}/{a['ticks']}")
    print(f"{'rows sent / dropped / received':<40}{'-':>10}  {a['sent_rows']}/{a['dropped_rows']}/{a['received_rows']}")
    print("(noise: max - min of the detached runs; telemetry does not touch exchange_us, so its difference is noise too)")


def main() -> None:
    configure_logging("warning")
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 10.0
    print("tick compute (no I/O) ...", file=sys.stderr)
    compute = tick_compute()
    print(f"live 100 Hz sim run, {seconds:.0f} s, log writer on ...", file=sys.stderr)
    live100 = live_run(100, seconds)
    console = console_comparison(seconds)
    print("live 1 kHz sim run, 5 s ...", file=sys.stderr)
    live1k = live_run(1000, 5.0)
    print(f"{'figure':<44}{'p50':>9}{'p99':>9}{'max':>9}  goal")
    print(f"{'tick compute, us (decode+SMC+IK+encode)':<44}{compute['p50']:>9}{compute['p99']:>9}{compute['max']:>9}  p99 <= 300")
    print(f"{'100 Hz wake lateness, us':<44}{live100['jitter_us']['p50']:>9}{live100['jitter_us']['p99']:>9}{live100['jitter_us']['max']:>9}  p99 <= 1000")
    print(f"{'100 Hz tick incl. sim plant step, us':<44}{live100['tick_compute_us']['p50']:>9}{live100['tick_compute_us']['p99']:>9}{live100['tick_compute_us']['max']:>9}")
    print(f"100 Hz overruns {live100['overruns']} of {live100['ticks']} ticks; 1 kHz overruns {live1k['overruns']} of {live1k['ticks']} ticks")
    print()
    print_console_comparison(console)
    print(json.dumps({"tick_compute_us": compute, "jitter_100hz_us": live100["jitter_us"], "overruns_100hz": live100["overruns"],
                      "ticks_100hz": live100["ticks"], "overruns_1khz": live1k["overruns"], "ticks_1khz": live1k["ticks"],
                      "jitter_1khz_us": live1k["jitter_us"], "compute_goal_met": compute["p99"] <= 300,
                      "jitter_goal_met": live100["jitter_us"]["p99"] <= 1000, "console": console,
                      "console_control_goal_met": console["attached"]["control_us_p99"] <= 300}))


if __name__ == "__main__":
    main()
