"""Shared assertions of the fault tests: the safe envelope, valves at zero after a fault, a complete run log."""
from __future__ import annotations

import json
import re

import numpy as np

from hal.backend import LinkError
from runlog.reader import RunLog, read_log

CYLINDERS = range(1, 7)


def columns(log: RunLog, prefix: str, count: int = 6) -> np.ndarray:
    """(ticks, count) array of prefix_1 .. prefix_count."""
    return np.column_stack([log.column(f"{prefix}_{i}") for i in range(1, count + 1)])


def soft_limits(cfg) -> tuple[float, float]:
    return cfg.safety.stroke_margin_m, cfg.cylinders.stroke_m - cfg.safety.stroke_margin_m


def assert_envelope(log: RunLog, cfg) -> None:
    """No command beyond the valve limit; no plausible position reading beyond a soft stroke limit.

    A reading at an ADC rail (a broken wire) says nothing about where the rod is, so it is left out;
    rows of a board whose reply was missed hold the last reading and are checked like the others.
    """
    u = columns(log, "u")
    assert np.all(np.isfinite(u)), "a non-finite command was logged"
    assert np.max(np.abs(u)) <= cfg.cylinders.valve_limit_v + 1e-9, f"command {np.max(np.abs(u)):.3f} V beyond the valve limit"
    lo, hi = soft_limits(cfg)
    adc = columns(log, "adc")
    plausible = (adc > 0) & (adc < (1 << cfg.cylinders.adc_bits) - 1)
    pos = columns(log, "pos")[plausible]
    assert pos.size and pos.min() >= lo and pos.max() <= hi, f"position reading {pos.min():.4f}..{pos.max():.4f} m outside the soft limits {lo}..{hi}"


def assert_valves_zero_from(log: RunLog, tick: int) -> None:
    """Every row from `tick` on commands 0 V on all six valves."""
    rows = log.column("tick") >= tick
    assert rows.any(), f"no log row at or after tick {tick}"
    u = columns(log, "u")[rows]
    assert np.all(u == 0.0), f"non-zero command after tick {tick}: {u[np.any(u != 0, axis=1)][:3]}"


def assert_complete_log(log_path: str, summary: dict) -> RunLog:
    """The run log is readable, closed properly, and holds every tick the loop ran, up to the last."""
    log = read_log(log_path)
    assert not log.truncated, "run log not closed (no end-of-stream marker)"
    assert log.n_ticks == summary["ticks"], (log.n_ticks, summary["ticks"])
    if summary["faults"]:
        assert int(log.column("tick")[-1]) == summary["faults"][0]["tick"], "the fault tick is not the last logged row"
    return log


def first_tick_where(log: RunLog, mask: np.ndarray) -> int:
    assert mask.any(), "the injected fault never shows in the log"
    return int(log.column("tick")[int(np.argmax(mask))])


def first_link_loss_tick(log: RunLog, board: int, after_tick: int = -1) -> int:
    """First tick of the final run of not-OK replies from `board` (1-based) that ends in the fault."""
    link = log.column(f"link_{board}")
    ticks = log.column("tick")
    ok = (link == LinkError.OK) | (ticks <= after_tick)
    last_ok = np.flatnonzero(ok)
    start = 0 if last_ok.size == 0 else int(last_ok[-1]) + 1
    assert start < len(ticks), f"board {board} answered to the end"
    return int(ticks[start])


def link_totals(summary: dict, key: str) -> int:
    return sum(int(board.get(key, 0)) for board in summary["link"].values())


def toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    return repr(value)


def with_settings(text: str, settings: dict[str, dict]) -> str:
    """A config text with `settings` ({"section.sub": {key: value}}) set: replaced in place, inserted or appended."""
    lines = text.splitlines()
    for section, values in settings.items():
        header = f"[{section}]"
        for key, value in values.items():
            line = f"{key} = {toml_value(value)}"
            if header not in (ln.strip() for ln in lines):
                lines += ["", header]
            start = next(i for i, ln in enumerate(lines) if ln.strip() == header)
            end = next((i for i in range(start + 1, len(lines)) if lines[i].lstrip().startswith("[")), len(lines))
            existing = [i for i in range(start + 1, end) if re.match(rf"\s*{re.escape(key)}\s*=", lines[i])]
            if existing:
                lines[existing[0]] = line
            else:
                lines.insert(start + 1, line)
    return "\n".join(lines) + "\n"


def longest_loss_runs(log: RunLog) -> list[int]:
    """Per board, the longest run of consecutive ticks without a valid reply in the log."""
    out = []
    for board in (1, 2, 3):
        bad = log.column(f"link_{board}") != LinkError.OK
        longest = run = 0
        for b in bad:
            run = run + 1 if b else 0
            longest = max(longest, run)
        out.append(longest)
    return out


def loss_ticks(log: RunLog, board: int) -> int:
    return int(np.sum(log.column(f"link_{board}") != LinkError.OK))
