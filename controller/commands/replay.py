"""`platformd replay LOG [--json]`: re-run the controller on a log's recorded feedback and compare its commands bit for bit."""
from __future__ import annotations

import copy
import sys
from dataclasses import dataclass, field

import numpy as np
import structlog

from controller.commands.common import print_json
from controller.replay_run import config_of, main_reference
from runlog.raw_traffic import sibling_raw_traffic
from runlog.reader import LogError, RunLog, read_log

SHOWN_MISMATCHES = 10
P_LAW_TOLERANCE_V = 1e-9
VALVE_LIMIT_V = 10.0  # the schema's largest valve_limit_v


def add_arguments(parser) -> None:
    parser.add_argument("log", metavar="LOG", help="run log file or directory (its newest log)")
    parser.add_argument("--json", action="store_true", help='print {"ticks": .., "mismatches": ..} as one JSON line')
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config value before replaying (e.g. controller.kp_v_per_m=30); repeatable")
    parser.add_argument("--raw", metavar="FILE", help="also check the run's raw traffic (serial capture or CAN "
                        ".blf/.asc; default: the one recorded beside the log, if any): the log against the decoded "
                        "replies, and the loop with its HAL re-run on the recording, every frame compared byte for byte")


@dataclass
class ReplayResult:
    ticks: int
    mismatches: int  # (tick, cylinder) pairs whose command differs from the recorded one
    first: list[dict] = field(default_factory=list)  # the first mismatches: tick, cylinder, expected, got
    first_state_difference: dict | None = None
    reference: str = ""  # how the main reference was rebuilt
    stop_requested_at: int | None = None  # tick at which the run was stopped by a signal, if it was

    def as_dict(self) -> dict:
        return {"ticks": self.ticks, "mismatches": self.mismatches, "first": self.first,
                "first_state_difference": self.first_state_difference, "reference": self.reference}


def run(args) -> int:
    from controller.job import configure_logging

    configure_logging("warning")  # the re-run's supervisor events repeat the original run's; stdout stays for results
    structlog.configure(logger_factory=lambda *_: structlog.PrintLogger(sys.stderr))  # whatever sys.stderr is then
    log = read_log(args.log)
    result = replay(log, parse_overrides(args.set))
    raw = wire = None
    if args.raw is None:
        args.raw = sibling_raw_traffic(log)
    if args.raw:
        from controller.replay_run import replay_on_wire
        from runlog.raw_traffic import check_raw_traffic

        raw = check_raw_traffic(log, args.raw)
        wire = replay_on_wire(log, args.raw, parse_overrides(args.set), result.stop_requested_at)
    if args.json:
        summary = {"ticks": result.ticks, "mismatches": result.mismatches}
        if raw is not None:
            summary.update(raw_frames=raw.frames, raw_mismatches=raw.mismatches,
                           wire_frames=wire.frames_written, wire_mismatches=wire.mismatches)
        if result.mismatches or (raw is not None and (raw.mismatches or wire.mismatches)):
            print_report(log, result, sys.stderr)  # stdout stays one JSON line; the details go to stderr
            if raw is not None:
                print_raw_report(args.raw, raw, wire, sys.stderr)
        print_json(summary)
    else:
        print_report(log, result)
        if raw is not None:
            print_raw_report(args.raw, raw, wire)
    failed = result.mismatches or (raw is not None and (raw.mismatches or wire.mismatches))
    return 1 if failed else 0


def print_raw_report(path: str, raw, wire, stream=sys.stdout) -> None:
    stream.write(f"raw traffic {path}: {raw.frames} feedback frames, {raw.compared} logged replies compared, "
                 f"{raw.mismatches} mismatches\n")
    for m in raw.first:
        stream.write(f"  {m}\n")
    stream.write(f"loop + HAL re-run on the recording: {wire.frames_written} frames sent ({wire.frames_recorded} "
                 f"recorded), {wire.frame_mismatches} frame and {wire.command_mismatches} command mismatches\n")
    for m in wire.first:
        stream.write(f"  {m}\n")


def print_report(log: RunLog, result: ReplayResult, stream=sys.stdout) -> None:
    stream.write(f"replay {log.path}: {result.ticks} ticks, law {log.controller}, reference {result.reference}\n")
    for m in result.first:
        stream.write(f"  mismatch tick {m['tick']} cylinder {m['cylinder']}: expected {m['expected']!r} got {m['got']!r}\n")
    if result.first_state_difference:
        d = result.first_state_difference
        stream.write(f"  state differs first at tick {d['tick']}: expected {d['expected']} got {d['got']}\n")
    verdict = "identical commands" if not result.mismatches else f"{result.mismatches} mismatching commands"
    stream.write(f"{verdict}\n")


def parse_overrides(items: list[str]) -> dict:
    from controller.commands.common import parse_set_overrides

    return parse_set_overrides(items, "controller.kp_v_per_m=30")


# --- the replay ----------------------------------------------------------------------------------

def replay(log: RunLog, overrides: dict | None = None) -> ReplayResult:
    """Feed every recorded row's feedback to a fresh ControlCore and compare its valve commands with the log's."""
    from controller.tick import ControlCore
    from controller.safety import State

    if log.source_format != "arrow":
        return replay_p_law(log)
    cfg = config_of(log, overrides)
    reference, how = main_reference(cfg, log)
    core = ControlCore(cfg, reference, log.controller)
    rows = np.column_stack([log.column(name) for name in log.columns]) if log.n_ticks else np.zeros((0, 0))
    index = {name: i for i, name in enumerate(log.columns)}
    result = ReplayResult(ticks=log.n_ticks, mismatches=0, reference=how)
    u_cols = [index[f"u_{c}"] for c in range(1, 7)]
    previous_state = None
    for k in range(log.n_ticks):
        row = rows[k]
        tick = int(row[index["tick"]])
        fb = feedback_of(row, index, rows[k - 1] if k else None)
        recorded_state = int(row[index["state"]])
        if recorded_state == State.STOPPING and previous_state == State.RUNNING and _stop_was_requested(core, tick, fb):
            core.request_stop(tick, "signal (replayed)")
            result.stop_requested_at = tick
        command = core.step(tick, fb)
        _compare(result, tick, row[u_cols], command.valve_v)
        if result.first_state_difference is None and int(core.state) != recorded_state:
            result.first_state_difference = {"tick": tick, "expected": State(recorded_state).name, "got": core.state.name}
        previous_state = recorded_state
    return result


def replay_p_law(log: RunLog) -> ReplayResult:
    """A CSV has no board feedback to re-run the supervisor on: check u_k = Kp (ref_k - pos_k) (Eq. 19) where u_k != 0.

    Rows with u = 0 are where the loop was not driving (before start, after stop); the command is compared
    to P_LAW_TOLERANCE_V because another tool may round differently.
    """
    if log.controller != "p" or log.kp_v_per_m is None:
        raise LogError(log.path, f"a CSV can only be replayed for the P controller (controller: p, kp_v_per_m); "
                       f"this one says controller: {log.controller}. Replay the .arrows run log instead")
    result = ReplayResult(ticks=log.n_ticks, mismatches=0, reference="the CSV rows (P law check, Eq. 19)")
    for c in log.cylinders:
        expected = log.u(c)
        got = np.clip(-log.kp_v_per_m * (log.pos(c) - log.ref(c)), -VALVE_LIMIT_V, VALVE_LIMIT_V)
        bad = np.flatnonzero((expected != 0) & (np.abs(expected - got) > P_LAW_TOLERANCE_V))
        result.mismatches += len(bad)
        for k in bad[: max(0, SHOWN_MISMATCHES - len(result.first))]:
            result.first.append({"tick": int(k), "cylinder": c, "expected": float(expected[k]), "got": float(got[k])})
    return result


def _compare(result: ReplayResult, tick: int, expected: np.ndarray, got: np.ndarray) -> None:
    differ = np.flatnonzero(expected != got)
    result.mismatches += len(differ)
    for i in differ[: max(0, SHOWN_MISMATCHES - len(result.first))]:
        result.first.append({"tick": tick, "cylinder": int(i) + 1, "expected": float(expected[i]), "got": float(got[i])})


def _stop_was_requested(core, tick: int, fb) -> bool:
    """The log starts STOPPING here: by the trajectory's end (the core gets there alone) or by a signal?"""
    from controller.safety import State

    probe = copy.deepcopy(core)
    probe.step(tick, fb)
    return probe.state != State.STOPPING


def feedback_of(row: np.ndarray, index: dict, previous: np.ndarray | None):
    """The Feedback the loop received in this tick, rebuilt from the logged row (dac counts: the previous command)."""
    from hal.backend import Feedback

    def span(prefix: str, n: int, dtype=np.float64):
        start = index[f"{prefix}_1"]
        return row[start: start + n].astype(dtype)

    dac_start = index["dac_1"]
    dac = previous[dac_start: dac_start + 6].astype(np.int64) if previous is not None else np.zeros(6, np.int64)
    return Feedback(
        position_m=span("pos", 6), adc_counts=span("adc", 6, np.int64), dac_counts=dac,
        dio_in=span("dio_in", 3, np.int64), status=span("status", 3, np.int64),
        seq_echo=np.zeros(3, np.int64), board_time_us=np.zeros(3, np.int64), link=span("link", 3, np.int64),
    )
