"""Run-log metadata: what every log carries (config, versions, start time, units, value tables, timing) and its JSON."""
from __future__ import annotations

import json
import math
import subprocess
from datetime import datetime, timezone
from functools import lru_cache
from importlib import metadata as package_metadata
from pathlib import Path

import numpy as np

from rig.errors import UserError
from runlog.codes import value_tables
from runlog.schema import TICK_COLUMNS, UNITS

FORMAT = "platformd-runlog/1"
COMMAND_DELAY_TICKS = 1  # docs/timing.md: u_k takes effect over [t_{k+1}, t_{k+2})
CONTROLLERS = ("p", "smc", "pid", "unknown")


def from_config(cfg, **extra) -> dict:
    """The metadata of a run of `cfg`: the config as loaded, rate, control law and P gain; `extra` adds or overrides."""
    meta = {
        "config": cfg.raw,
        "config_source": cfg.source,
        "rig_name": cfg.name,
        "rate_hz": float(cfg.controller.rate_hz),
        "controller": cfg.controller.law,
        "kp_v_per_m": float(cfg.controller.kp_v_per_m),
    }
    meta.update(extra)
    return meta


def complete(meta: dict) -> dict:
    """The caller's metadata plus what the writer knows (format, versions, start time, units, columns, delay, and
    the value tables of the coded columns: state, segment, fault flags, link, dio_in, status)."""
    full = {
        "format": FORMAT,
        "software_version": software_version(),
        "git_commit": git_commit(),
        "start_time_utc": datetime.now(timezone.utc).isoformat(timespec="microseconds"),
        "rate_hz": 100.0,
        "controller": "unknown",
        "command_delay_ticks": COMMAND_DELAY_TICKS,
        "columns": list(TICK_COLUMNS),
        "units": dict(UNITS),
        "value_tables": value_tables(),
    }
    full.update(meta)
    _check(full)
    return full


def _check(meta: dict) -> None:
    rate = meta["rate_hz"]
    if not isinstance(rate, (int, float)) or not math.isfinite(rate) or rate <= 0:
        raise UserError(f"run log metadata: rate_hz must be a positive number, got {rate!r}")
    if meta["controller"] not in CONTROLLERS:
        raise UserError(f"run log metadata: controller must be one of {', '.join(CONTROLLERS)}, got {meta['controller']!r}")


def to_json(meta: dict) -> str:
    """JSON text of the metadata; numpy values, paths and tuples become plain JSON."""
    try:
        return json.dumps(meta, default=_plain, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise UserError(f"run log metadata cannot be stored as JSON: {exc}") from None


def _plain(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (Path, datetime)):
        return str(value)
    if isinstance(value, (set, frozenset)):
        return sorted(value)
    raise TypeError(f"{type(value).__name__} value {value!r} is not JSON serialisable")


@lru_cache(maxsize=1)
def software_version() -> str:
    try:
        return package_metadata.version("platformd")
    except package_metadata.PackageNotFoundError:
        return "unknown"


@lru_cache(maxsize=1)
def git_commit() -> str:
    """HEAD of the source tree this code runs from, '+dirty' if tracked files changed; 'unknown' outside git."""
    root = Path(__file__).resolve().parent.parent
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5)
        if head.returncode != 0:
            return "unknown"
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5)
        return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"
